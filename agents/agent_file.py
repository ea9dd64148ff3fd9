"""Pickle-free agent archives: ``NAME.agent.zip`` = ``metadata.json`` + ``policy.safetensors``.

An SB3 ``model.save`` zip unpickles objects on load (its ``data`` member holds cloudpickled
spaces and schedules), so opening one can run arbitrary code. An agent archive holds only JSON
and a `safetensors <https://huggingface.co/docs/safetensors>`_ tensor table (a JSON header plus raw
little-endian buffers; no code path), and :func:`load_agent` rebuilds the SB3 policy object from
the metadata (algorithm, policy class alias, spaces, JSON-only ``policy_kwargs``), then loads the
weights after checking every tensor's name, shape and dtype.

``metadata.json`` (``format_version`` 1) holds at least: ``format``, ``format_version``, ``algo``
(sac/td3/ppo), ``policy_class`` (an alias of the algorithm, e.g. ``MultiInputPolicy``),
``env_id``, ``residual``, ``scale``, ``observation_space`` / ``action_space`` (see
:func:`space_to_json`), ``policy_kwargs`` (JSON-only constructor keywords), ``feature_keys`` and
``tensors`` (name -> shape); the training metadata of :func:`agents.train.train` (command, wall
time, seeds, versions...) is kept alongside. ``policy_format`` (default ``"sb3"``) ``"mlp"``
marks an archive of a plain torch MLP instead (:mod:`agents.mlp_policy`, written by
:func:`save_mlp_agent`, e.g. by the RLlib engine); it loads to an
:class:`~agents.mlp_policy.MlpAgent`.
"""

from __future__ import annotations

import inspect
import json
import math
import platform
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from agents.errors import AgentError, AgentFileError, AgentMismatchError, PickleRefusedError
from agents.mlp_policy import POLICY_FORMATS, check_mlp_metadata, load_mlp_agent
from agents.space_json import same_layout, space_from_json, space_to_json
from octscan_env.envs.registration import ENV_IDS
from octscan_env.errors import ConfigError

FORMAT = "octscan-agent"
FORMAT_VERSION = 1
AGENT_SUFFIX = ".agent.zip"
METADATA = "metadata.json"
WEIGHTS = "policy.safetensors"
MEMBERS = frozenset({METADATA, WEIGHTS})
MAX_MEMBER_BYTES = 256 * 2**20  # [B] refuse larger members (zip bombs)
MAX_KWARG_SUM = 8192  # bound on the sum of policy_kwargs' integers (layer widths): memory guard
MAX_PARAMS = MAX_MEMBER_BYTES // 4  # a policy's float32 weights must fit a member: memory guard
ALGOS = ("sac", "td3", "ppo")
# metadata["algo"]: an SB3 algorithm, or "bc" (behaviour cloning: the weights are an SB3 policy
# of algorithm metadata["policy_algo"], trained by supervised learning, agents.bc)
TRAINERS = (*ALGOS, "bc")
# policy constructor keywords that take classes/callables: never read from a file
FORBIDDEN_KWARGS = frozenset(
    {
        "observation_space",
        "action_space",
        "lr_schedule",
        "activation_fn",
        "features_extractor_class",
        "optimizer_class",
    }
)


# ----------------------------------------------------------------------------- archive members
def _open_zip(path: Path) -> zipfile.ZipFile:
    if not path.is_file():
        raise FileNotFoundError(f"no model file {path}")
    try:
        return zipfile.ZipFile(path)
    except zipfile.BadZipFile as exc:
        raise AgentFileError(f"{path} is not a zip archive ({exc})") from exc


def zip_members(path: str | Path) -> list[str]:
    """Member names of a zip (``FileNotFoundError`` / :class:`AgentFileError` when not one)."""
    with _open_zip(Path(path)) as zf:
        return zf.namelist()


def is_agent_file(path: str | Path) -> bool:
    """A zip with a ``metadata.json`` member (validated fully only by :func:`read_metadata`)."""
    return METADATA in zip_members(path)


def _read_members(path: Path, which: frozenset[str] = MEMBERS) -> dict[str, bytes]:
    """Check the member list, then read the members in ``which``."""
    with _open_zip(path) as zf:
        infos = zf.infolist()
        names = [i.filename for i in infos]
        missing = sorted(MEMBERS - set(names))
        extra = sorted(set(names) - MEMBERS)
        if missing or extra or len(names) != len(set(names)):
            raise AgentFileError(
                f"{path}: an agent archive holds exactly {sorted(MEMBERS)}; "
                f"missing {missing}, unexpected {extra}"
                + (" (duplicate members)" if len(names) != len(set(names)) else "")
            )
        for info in infos:
            if info.file_size > MAX_MEMBER_BYTES:
                raise AgentFileError(f"{path}: member {info.filename} is too large")
        try:
            return {i.filename: zf.read(i) for i in infos if i.filename in which}
        except (zipfile.BadZipFile, OSError, RuntimeError) as exc:
            raise AgentFileError(f"{path}: cannot read the archive ({exc})") from exc


def _check_metadata(meta: Any, path: Path) -> dict[str, Any]:
    if not isinstance(meta, dict):
        raise AgentFileError(f"{path}: {METADATA} must be a JSON object")
    if meta.get("format") != FORMAT or meta.get("format_version") != FORMAT_VERSION:
        raise AgentFileError(
            f"{path}: not an {FORMAT} v{FORMAT_VERSION} archive "
            f"(format={meta.get('format')!r}, format_version={meta.get('format_version')!r})"
        )
    types: dict[str, type | tuple[type, ...]] = {
        "algo": str,
        "policy_class": str,
        "env_id": str,
        "residual": bool,
        "scale": (int, float),
        "observation_space": dict,
        "action_space": dict,
        "policy_kwargs": dict,
        "tensors": dict,
    }
    for key, typ in types.items():
        if key not in meta:
            raise AgentFileError(f"{path}: {METADATA} lacks {key!r}")
        if not isinstance(meta[key], typ) or (typ is not bool and isinstance(meta[key], bool)):
            raise AgentFileError(f"{path}: {METADATA}[{key!r}] has type {type(meta[key]).__name__}")
    if meta["algo"] not in TRAINERS:
        raise AgentFileError(f"{path}: algo must be one of {list(TRAINERS)}, got {meta['algo']!r}")
    if meta["algo"] == "bc" and meta.get("policy_algo") not in ALGOS:
        raise AgentFileError(f"{path}: a bc agent needs policy_algo in {list(ALGOS)}")
    if not (math.isfinite(meta["scale"]) and meta["scale"] > 0):
        raise AgentFileError(f"{path}: scale must be a finite number > 0, got {meta['scale']!r}")
    bad = sorted(FORBIDDEN_KWARGS & set(meta["policy_kwargs"]))
    if bad:
        raise AgentFileError(f"{path}: policy_kwargs may not set {bad} (classes are never loaded)")
    if meta["env_id"] not in ENV_IDS:
        raise AgentFileError(
            f"{path}: metadata env_id {meta['env_id']!r} is not an octscan id "
            f"({', '.join(ENV_IDS)}); an agent file is for an octscan env: set env_id in its "
            f"{METADATA} to the id it was trained on"
        )
    if _int_sum(meta["policy_kwargs"]) > MAX_KWARG_SUM:
        raise AgentFileError(f"{path}: policy_kwargs sizes (net_arch...) sum to > {MAX_KWARG_SUM}")
    if "net_arch" in meta["policy_kwargs"]:
        _check_net_arch(
            meta["policy_kwargs"]["net_arch"], meta.get("policy_algo", meta["algo"]), path
        )
    if not isinstance(meta.get("flat_features", False), bool):
        raise AgentFileError(
            f"{path}: {METADATA}['flat_features'] must be true or false, "
            f"got {meta['flat_features']!r}"
        )
    fmt = meta.get("policy_format", "sb3")  # "mlp": a plain torch MLP (agents.mlp_policy)
    if fmt not in POLICY_FORMATS:
        raise AgentFileError(f"{path}: policy_format must be one of {list(POLICY_FORMATS)}")
    if fmt == "mlp":
        check_mlp_metadata(meta, str(path))
    return meta


def _check_net_arch(arch: Any, algo: Any, path: Path) -> None:
    """``policy_kwargs["net_arch"]`` by the training config's rule
    (:func:`agents.config.check_net_arch`), as an :class:`AgentFileError` naming the file."""
    from agents.config import check_net_arch

    try:
        check_net_arch(arch, str(algo))
    except ConfigError as e:
        raise AgentFileError(f"{path}: {e}") from None


def _int_sum(x: Any) -> int:
    """Sum of |integers| anywhere in a JSON value (bounds the layer widths before building)."""
    if isinstance(x, dict):
        return sum(_int_sum(v) for v in x.values())
    if isinstance(x, list):
        return sum(_int_sum(v) for v in x)
    return abs(x) if isinstance(x, int) and not isinstance(x, bool) else 0


def _parse_metadata(raw: bytes, path: Path) -> dict[str, Any]:
    try:
        meta = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:  # JSONDecodeError: ValueError
        raise AgentFileError(f"{path}: {METADATA} is not valid UTF-8 JSON ({exc!r})") from exc
    return _check_metadata(meta, path)


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The validated ``metadata.json`` of an agent archive (no torch import)."""
    p = Path(path)
    return _parse_metadata(_read_members(p, frozenset({METADATA}))[METADATA], p)


# ----------------------------------------------------------------------------- save / load
def algo_name(model: Any) -> str:
    """``"sac"`` / ``"td3"`` / ``"ppo"`` of an SB3 model instance."""
    name = type(model).__name__.lower()
    if name not in ALGOS:
        raise AgentFileError(f"unsupported SB3 algorithm {type(model).__name__}")
    return name


def _policy_alias(model: Any) -> str:
    for alias, cls in type(model).policy_aliases.items():
        if type(model.policy) is cls:
            return alias
    raise AgentFileError(f"policy class {type(model.policy).__name__} is not an SB3 alias")


def _policy_kwargs(model: Any) -> dict[str, Any]:
    kwargs = dict(model.policy_kwargs)
    params = inspect.signature(type(model.policy)).parameters
    if "use_sde" in params and hasattr(model, "use_sde"):  # on-policy: passed beside the kwargs
        kwargs.setdefault("use_sde", bool(model.use_sde))
    bad = sorted(FORBIDDEN_KWARGS & set(kwargs))
    if bad:
        raise AgentFileError(f"policy_kwargs {bad} cannot be stored (only JSON values are)")
    try:
        return json.loads(json.dumps(kwargs, allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise AgentFileError(f"policy_kwargs must be JSON values: {exc}") from exc


def versions() -> dict[str, str]:
    """Library versions recorded in agent metadata and training runs."""
    import gymnasium
    import safetensors
    import stable_baselines3
    import torch

    return {
        "python": platform.python_version(),
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "gymnasium": gymnasium.__version__,
        "numpy": np.__version__,
        "safetensors": safetensors.__version__,
    }


def save_agent(model: Any, path: str | Path, metadata: dict[str, Any]) -> Path:
    """Write ``model``'s policy weights + ``metadata`` (needs ``env_id``, ``residual``, ``scale``).

    The structural keys (algo, policy class, spaces, policy_kwargs, tensors, format) are taken
    from the model and override any in ``metadata`` (except ``algo="bc"``, kept, with
    ``policy_algo`` the model's); ``training_command`` defaults to ``metadata["command"]``.
    Returns the path (``.agent.zip`` appended when missing).
    """
    p = _agent_path(path)
    state = {k: v.detach().cpu().contiguous().clone() for k, v in model.policy.state_dict().items()}
    meta = dict(metadata)
    meta.update(
        format=FORMAT,
        format_version=FORMAT_VERSION,
        name=p.name.removesuffix(AGENT_SUFFIX),
        algo="bc" if metadata.get("algo") == "bc" else algo_name(model),
        policy_algo=algo_name(model),
        policy_class=_policy_alias(model),
        observation_space=space_to_json(model.observation_space),
        action_space=space_to_json(model.action_space),
        policy_kwargs=_policy_kwargs(model),
        tensors={k: list(v.shape) for k, v in state.items()},
        saved_with=versions(),
    )
    if isinstance(model.observation_space, spaces.Dict):
        meta["feature_keys"] = list(model.observation_space.spaces)
    return _write_archive(p, meta, state)


def _agent_path(path: str | Path) -> Path:
    p = Path(path)
    if not p.name.endswith(AGENT_SUFFIX):
        p = p.with_name(p.name.removesuffix(".zip") + AGENT_SUFFIX)
    return p


def _write_archive(p: Path, meta: dict[str, Any], state: dict[str, Any]) -> Path:
    """Validate ``meta`` and write ``metadata.json`` + ``policy.safetensors`` to ``p``."""
    from safetensors.torch import save as st_save

    meta.setdefault("training_command", meta.get("command"))
    try:
        text = json.dumps(meta, indent=2, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise AgentFileError(f"metadata must be JSON values (no NaN): {exc}") from exc
    _check_metadata(json.loads(text), p)
    p.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(p, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr(METADATA, text)
        zf.writestr(WEIGHTS, st_save(state))
    return p


def save_mlp_agent(
    net: Any,
    mlp: dict[str, Any],
    observation_space: spaces.Dict,
    action_space: spaces.Box,
    path: str | Path,
    metadata: dict[str, Any],
) -> Path:
    """Write a ``policy_format: "mlp"`` archive (:mod:`agents.mlp_policy`) of ``net``
    (a ``torch.nn.Sequential``; ``mlp`` = sizes, activations, output); ``metadata`` needs
    ``algo``, ``env_id``, ``residual``, ``scale``."""
    p = _agent_path(path)
    state = {k: v.detach().cpu().contiguous().clone() for k, v in net.state_dict().items()}
    meta = dict(metadata)
    meta.update(
        format=FORMAT,
        format_version=FORMAT_VERSION,
        name=p.name.removesuffix(AGENT_SUFFIX),
        policy_format="mlp",
        policy_class="Sequential",
        mlp=mlp,
        observation_space=space_to_json(observation_space),
        action_space=space_to_json(action_space),
        policy_kwargs={},
        feature_keys=list(observation_space.spaces),
        tensors={k: list(v.shape) for k, v in state.items()},
        saved_with=versions(),
    )
    return _write_archive(p, meta, state)


def _load_tensors(raw: bytes, path: Path) -> dict[str, Any]:
    from safetensors.torch import load as st_load

    try:
        return st_load(raw)
    except Exception as exc:  # safetensors raises its own SafetensorError / OSError types
        raise AgentFileError(f"{path}: {WEIGHTS} is not a valid safetensors table ({exc})") from exc


def build_policy(meta: dict[str, Any]) -> Any:
    """A fresh (untrained) SB3 policy of the archive's class, spaces and ``policy_kwargs``."""
    from agents.residual import algo_class

    cls = algo_class(meta.get("policy_algo", meta["algo"]))
    if meta["policy_class"] not in cls.policy_aliases:
        raise AgentFileError(
            f"policy_class {meta['policy_class']!r} is not one of {sorted(cls.policy_aliases)}"
        )
    policy_cls = cls.policy_aliases[meta["policy_class"]]
    obs_space = space_from_json(meta["observation_space"], "observation_space")
    act_space = space_from_json(meta["action_space"], "action_space")
    least = _least_params(obs_space, meta["policy_kwargs"].get("net_arch"))
    if least > MAX_PARAMS:
        raise AgentFileError(
            f"the metadata's observation_space and net_arch give a policy of >= {least} "
            f"parameters, more than a {WEIGHTS} member can hold ({MAX_PARAMS} float32)"
        )
    try:
        policy = policy_cls(obs_space, act_space, lambda _: 0.0, **meta["policy_kwargs"])
    except (TypeError, ValueError, KeyError, RuntimeError, AssertionError) as exc:
        # SB3 and torch check some policy_kwargs by assert / RuntimeError (e.g. a bad log_std)
        raise AgentFileError(
            f"cannot build {policy_cls.__name__} from the metadata's policy_kwargs "
            f"{meta['policy_kwargs']}: {exc}"
        ) from exc
    return policy.to("cpu")


def _least_params(obs_space: spaces.Space, net_arch: Any) -> int:
    """A lower bound on a policy's parameter count: its first layer (or head) reads the whole
    flattened observation (SB3's smallest default width, 64, without ``net_arch``)."""
    nets = list(net_arch.values()) if isinstance(net_arch, dict) else [net_arch]
    firsts = [n[0] if isinstance(n, list) and n else 1 for n in nets]
    width = 64 if net_arch is None else min([w for w in firsts if isinstance(w, int)], default=1)
    return spaces.flatdim(obs_space) * max(width, 1)


def _check_state(state: dict[str, Any], expected: dict[str, Any], path: Path) -> None:
    missing = sorted(set(expected) - set(state))
    extra = sorted(set(state) - set(expected))
    if missing or extra:
        raise AgentFileError(f"{path}: tensor names differ: missing {missing}, unexpected {extra}")
    for k, ref in expected.items():
        t = state[k]
        if tuple(t.shape) != tuple(ref.shape) or t.dtype != ref.dtype:
            raise AgentFileError(
                f"{path}: tensor {k!r} is {t.dtype}{list(t.shape)}, "
                f"the policy needs {ref.dtype}{list(ref.shape)}"
            )


def load_agent(path: str | Path, env: Any = None) -> tuple[Any, dict[str, Any]]:
    """``(policy, metadata)`` from an agent archive, without pickle.

    ``policy`` is the SB3 policy module in eval mode (``policy.predict(obs, deterministic=True)``
    as ``model.predict``), or an :class:`~agents.mlp_policy.MlpAgent` (same ``predict``) for a
    ``policy_format: "mlp"`` archive. ``env``: when given, its observation and action spaces must equal the
    archive's (an env that yields the agent's own observations, e.g. a ``ResidualWrapper``).
    """
    p = Path(path)
    members = _read_members(p)
    meta = _parse_metadata(members[METADATA], p)
    state = _load_tensors(members[WEIGHTS], p)
    mlp = meta.get("policy_format", "sb3") == "mlp"
    try:
        policy: Any = load_mlp_agent(meta, state, str(p)) if mlp else build_policy(meta)
    except AgentFileError as exc:
        if str(exc).startswith(str(p)):
            raise
        raise AgentFileError(f"{p}: {exc}") from exc
    if not mlp:
        _check_state(state, policy.state_dict(), p)
    if {k: list(v.shape) for k, v in state.items()} != meta["tensors"]:
        raise AgentFileError(f"{p}: the tensor table does not match metadata['tensors']")
    if not mlp:
        policy.load_state_dict(state, strict=True)
        policy.set_training_mode(False)
    if env is not None:
        for which in ("observation_space", "action_space"):
            if not same_layout(getattr(env, which), getattr(policy, which)):
                raise AgentMismatchError(
                    f"{p}: the env's {which} differs from the agent's "
                    f"({getattr(env, which)} vs {getattr(policy, which)})"
                )
    return policy, meta


__all__ = [
    "AGENT_SUFFIX",
    "AgentError",
    "AgentFileError",
    "AgentMismatchError",
    "PickleRefusedError",
    "build_policy",
    "is_agent_file",
    "load_agent",
    "read_metadata",
    "same_layout",
    "save_agent",
    "save_mlp_agent",
    "space_from_json",
    "space_to_json",
]
