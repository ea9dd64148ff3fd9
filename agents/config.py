"""Training configuration: a frozen, validated section of the one config tree.

:class:`TrainConfig` holds what ``octscan train`` reads from its YAML: the residual settings, the
env (``env_kwargs``: ``gym.make`` keywords, validated into an
:class:`~octscan_env.config.EnvConfig`), the servo (``servo_kwargs``: fields of
:class:`~baselines.servo.ServoConfig`) and the SB3 algorithm (``algo_kwargs``, checked against
the algorithm's constructor; ``policy_kwargs`` against the SB3 policy's). Unknown keys are
rejected at every level; :func:`validate` also checks, before any env is built, the values that
SB3 would refuse only later or silently misuse (``net_arch``, ``learning_rate``, ``batch_size``,
``gamma``, ...: :data:`ALGO_RANGES`).
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from octscan_env.config import check_types, from_dict, require
from octscan_env.config.base import require_in, require_int
from octscan_env.errors import ConfigError

ALGOS = ("sac", "td3", "ppo")

ALGO_DEFAULTS: dict[str, dict[str, Any]] = {
    "sac": {
        "learning_rate": 3e-4,
        "buffer_size": 100_000,
        "batch_size": 256,
        "learning_starts": 1_000,
        "gamma": 0.98,
        "tau": 0.01,
        "ent_coef": "auto_0.05",
    },
    "td3": {
        "learning_rate": 1e-3,
        "buffer_size": 100_000,
        "batch_size": 256,
        "learning_starts": 1_000,
        "gamma": 0.98,
    },
    "ppo": {
        "learning_rate": 3e-4,
        "n_steps": 1024,
        "batch_size": 256,
        "gamma": 0.98,
        "n_epochs": 10,
    },
}
# keys of algo_kwargs train() sets itself
RESERVED_ALGO_KEYS = ("policy", "env", "seed", "device", "tensorboard_log", "policy_kwargs")
MAX_BUFFER_SIZE = 10_000_000  # replay transitions (GBs of observations): more is a typo, not a run
# SB3 algo_kwargs checked by value before any env is built: key -> (int or float, interval);
# ent_coef, train_freq and gradient_steps take other forms too (_check_algo_values)
ALGO_RANGES: dict[str, tuple[type, str]] = {
    "learning_rate": (float, "(0, inf)"),
    "buffer_size": (int, f"[1, {MAX_BUFFER_SIZE}]"),
    "batch_size": (int, "[1, inf)"),
    "learning_starts": (int, "[0, inf)"),
    "n_steps": (int, "[1, inf)"),
    "n_epochs": (int, "[1, inf)"),
    "gamma": (float, "[0, 1]"),
    "tau": (float, "(0, 1]"),
    "gae_lambda": (float, "[0, 1]"),
    "clip_range": (float, "(0, inf)"),
    "vf_coef": (float, "[0, inf)"),
    "max_grad_norm": (float, "(0, inf)"),
    "policy_delay": (int, "[1, inf)"),
    "target_update_interval": (int, "[1, inf)"),
    "target_policy_noise": (float, "[0, inf)"),
    "target_noise_clip": (float, "[0, inf)"),
}
OPTIONAL_RANGES: dict[str, tuple[type, str]] = {  # these may also be None (off)
    "target_kl": (float, "(0, inf)"),
    "clip_range_vf": (float, "(0, inf)"),
}
# policy_kwargs checked by value (net_arch: check_net_arch); keys taking classes are refused
POLICY_BOOLS = (
    "use_sde",
    "use_expln",
    "squash_output",
    "ortho_init",
    "share_features_extractor",
    "normalize_images",
)


FEATURE_SETS = ("full", "relative", "history")  # agents.residual.ResidualFeatures
# the base a residual corrects (agents.residual.make_base_policy)
BASE_POLICIES = ("qp", "adaptive_inverse", "adaptive_inverse_filtered", "play_estimator")
# servo_kwargs a base policy takes besides ServoConfig's fields: its estimator's own options
BASE_POLICY_KWARGS: dict[str, tuple[str, ...]] = {"play_estimator": ("tip_fusion", "camera_gain")}


@dataclass(frozen=True)
class TrainConfig:
    """Settings of one training run (YAML keys = field names)."""

    residual: bool = True  # False: pure RL (no base policy)
    scale: float = 0.5  # [-] residual authority, fraction of dq_max
    residual_penalty: float = 0.1  # [-] reward weight on -||a||^2 / 5
    # one of BASE_POLICIES (agents.residual.make_base_policy)
    base_policy: str = "qp"
    # "full" | "relative" | "history" (FEATURE_SETS; relative: errors, lags and
    # the base action only, no absolute joints, pixels or directions; history: full + the last 4
    # image errors and applied increments)
    features: str = "full"
    # the features as one Box for an SB3 MlpPolicy (the same numbers, the Dict's keys concatenated
    # in order): SB3's Dict replay buffer and per-key flattening cost ~28 % of a SAC update here
    flat_features: bool = False
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)  # gym.make keywords
    # ServoConfig fields, plus the base policy's estimator options (BASE_POLICY_KWARGS)
    servo_kwargs: Mapping[str, Any] = field(default_factory=dict)
    policy_kwargs: Mapping[str, Any] = field(default_factory=lambda: {"net_arch": [128, 128]})
    algo_kwargs: Mapping[str, Any] = field(default_factory=dict)  # over ALGO_DEFAULTS[algo]
    eval_freq: int = 5_000  # [steps] total over the vector env
    n_eval_episodes: int = 5
    checkpoint_freq: int = 10_000  # [steps] total over the vector env
    vec_env: str = "dummy"  # "dummy" | "subproc"
    # residual RL starts at the base policy: the actor's last layer is scaled by init_gain (mean
    # residual ~ 0) and SAC's log-std bias set to init_log_std (small initial exploration)
    init_gain: float = 0.01
    init_log_std: float = -3.0
    action_noise_sigma: float = 0.1  # TD3 Gaussian exploration noise ([-1, 1] action units)

    def __post_init__(self) -> None:
        check_types(self)
        require(0 < self.scale <= 2, f"scale must be in (0, 2], got {self.scale}")
        require(
            self.base_policy in BASE_POLICIES,
            f"base_policy must be one of {BASE_POLICIES}, got {self.base_policy!r}",
        )
        require(
            self.features in FEATURE_SETS,
            f"features must be one of {FEATURE_SETS}, got {self.features!r}",
        )
        require(0 <= self.residual_penalty <= 100, "residual_penalty must be in [0, 100]")
        for name in ("eval_freq", "checkpoint_freq", "n_eval_episodes"):
            require(getattr(self, name) >= 1, f"{name} must be >= 1, got {getattr(self, name)}")
        require(
            self.vec_env in ("dummy", "subproc"),
            f"vec_env must be 'dummy' or 'subproc', got {self.vec_env!r}",
        )
        require(0 < self.init_gain <= 1, f"init_gain must be in (0, 1], got {self.init_gain}")
        require(-10 <= self.init_log_std <= 1, "init_log_std must be in [-10, 1]")
        require(0 <= self.action_noise_sigma <= 1, "action_noise_sigma must be in [0, 1]")

    def to_dict(self) -> dict[str, Any]:
        return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}


def _plain(v: Any) -> Any:
    if isinstance(v, Mapping):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, tuple | list):
        return [_plain(x) for x in v]
    return v


def validate(cfg: TrainConfig, algo: str, env_id: str, n_envs: int = 1) -> None:
    """Check the nested settings against what they configure (env, servo, SB3 algorithm: the
    keys and the values of ``algo_kwargs`` and ``policy_kwargs``), before any env is built;
    ``n_envs``: the training envs (PPO's rollout is ``n_steps * n_envs``)."""
    from baselines.servo import ServoConfig
    from octscan_env.envs.options import build_config

    if algo not in ALGOS:
        raise ConfigError(f"algo must be one of {list(ALGOS)}, got {algo!r}")
    kw = dict(cfg.env_kwargs)
    try:
        build_config(kw.pop("config", None), **{k: v for k, v in kw.items() if k != "render_mode"})
    except TypeError as e:
        raise ConfigError(f"env_kwargs: {e}") from e
    servo_fields = {f.name for f in dataclasses.fields(ServoConfig)}
    servo_fields |= set(BASE_POLICY_KWARGS.get(cfg.base_policy, ()) if cfg.residual else ())
    unknown = sorted(set(cfg.servo_kwargs) - servo_fields)
    if unknown:
        raise ConfigError(
            f"unknown servo_kwargs keys {unknown} for base_policy {cfg.base_policy!r}; valid "
            f"keys are {sorted(servo_fields)}"
        )
    params = _algo_params(algo)
    bad = sorted(set(cfg.algo_kwargs) - params)
    if bad:
        raise ConfigError(f"unknown algo_kwargs for {algo} {bad}; valid keys are {sorted(params)}")
    _check_algo_values(dict(cfg.algo_kwargs), algo, n_envs, cfg.flat_features)
    _check_policy_kwargs(dict(cfg.policy_kwargs), algo, cfg.flat_features)


def _check_algo_values(kw: dict[str, Any], algo: str, n_envs: int, flat: bool) -> None:
    """The SB3 meaning of the common ``algo_kwargs`` (types and ranges; SB3 itself would fail
    only after the envs are built, or, as ``batch_size: 0``, train on empty minibatches)."""
    for key, (kind, spec) in ALGO_RANGES.items():
        if key in kw:
            require_in(f"algo_kwargs.{key}", kw[key], kind, spec)
    for key, (kind, spec) in OPTIONAL_RANGES.items():
        if kw.get(key) is not None:
            require_in(f"algo_kwargs.{key}", kw[key], kind, spec)
    if "ent_coef" in kw:
        _check_ent_coef(kw["ent_coef"], algo)
    if "gradient_steps" in kw:
        require_int("algo_kwargs.gradient_steps", kw["gradient_steps"])
        if kw["gradient_steps"] < 1 and kw["gradient_steps"] != -1:
            raise ConfigError(
                "algo_kwargs.gradient_steps must be >= 1 (or -1: as many as the env steps), "
                f"got {kw['gradient_steps']}"
            )
    if "train_freq" in kw:
        _check_train_freq(kw["train_freq"], n_envs)
    if algo == "ppo" and kw.get("normalize_advantage", True) is not False:
        # SB3 normalises the advantages over a minibatch and a rollout: one sample gives NaN
        if kw.get("batch_size", 2) < 2:
            raise ConfigError(
                "algo_kwargs.batch_size must be >= 2 for ppo (advantage "
                f"normalisation), got {kw['batch_size']}"
            )
        if kw.get("n_steps", 2) * n_envs < 2:
            raise ConfigError(
                f"algo_kwargs.n_steps x n_envs must be >= 2 for ppo, got {kw['n_steps']} x {n_envs}"
            )
    if algo != "ppo" and not flat and kw.get("n_steps", 1) != 1:
        raise ConfigError(
            f"algo_kwargs.n_steps {kw['n_steps']}: SB3's n-step returns need flat features "
            "(set flat_features: true), or leave n_steps out"
        )


def _check_ent_coef(value: Any, algo: str) -> None:
    if algo == "sac" and isinstance(value, str):
        rest = value.removeprefix("auto")
        try:
            ok = value.startswith("auto") and (
                rest == "" or (rest[0] == "_" and 0 < float(rest[1:]) < math.inf)
            )
        except ValueError:
            ok = False
        if not ok:
            raise ConfigError(
                f"algo_kwargs.ent_coef must be a number >= 0, 'auto' or 'auto_<initial value "
                f"> 0>' (e.g. auto_0.05), got {value!r}"
            )
        return
    require_in("algo_kwargs.ent_coef", value, float, "[0, inf)")


def _check_train_freq(value: Any, n_envs: int) -> None:
    """An integer >= 1 (env steps), or ``[N, "step" | "episode"]``."""
    n, unit = (
        tuple(value) if isinstance(value, list | tuple) and len(value) == 2 else (value, "step")
    )
    if (
        isinstance(n, bool)
        or not isinstance(n, numbers.Integral)
        or n < 1
        or unit
        not in (
            "step",
            "episode",
        )
    ):
        raise ConfigError(
            "algo_kwargs.train_freq must be an integer >= 1 (env steps) or [N, 'step' | "
            f"'episode'] with N >= 1, got {value!r}"
        )
    if unit == "episode" and n_envs > 1:
        raise ConfigError(
            f"algo_kwargs.train_freq in episodes needs one training env (SB3), not {n_envs}"
        )


def _check_policy_kwargs(pk: dict[str, Any], algo: str, flat: bool) -> None:
    """``policy_kwargs``: keys of the SB3 policy's constructor, values of the right kind."""
    from agents.agent_file import FORBIDDEN_KWARGS, MAX_KWARG_SUM
    from agents.residual import algo_class

    policy = algo_class(algo).policy_aliases["MlpPolicy" if flat else "MultiInputPolicy"]
    sig = inspect.signature(policy.__init__)
    valid = {p for p in sig.parameters if p != "self"} - {
        "observation_space",
        "action_space",
        "lr_schedule",
    }
    bad = sorted(set(pk) - valid)
    if bad:
        raise ConfigError(f"unknown policy_kwargs for {algo} {bad}; valid keys are {sorted(valid)}")
    for key in sorted(FORBIDDEN_KWARGS & set(pk)):
        if not callable(pk[key]):
            raise ConfigError(
                f"policy_kwargs.{key} takes a Python class, got {pk[key]!r}: it cannot be set "
                "in a config file; leave it out"
            )
    for key in POLICY_BOOLS:
        if key in pk and not isinstance(pk[key], bool):
            raise ConfigError(f"policy_kwargs.{key} must be true or false, got {pk[key]!r}")
    if "log_std_init" in pk:
        require_in("policy_kwargs.log_std_init", pk["log_std_init"], float, "[-20, 2]")
    if "n_critics" in pk:
        require_in("policy_kwargs.n_critics", pk["n_critics"], int, "[1, 10]")
    for key in ("optimizer_kwargs", "features_extractor_kwargs"):
        if pk.get(key) is not None and not isinstance(pk[key], Mapping):
            raise ConfigError(f"policy_kwargs.{key} must be a mapping, got {pk[key]!r}")
    if pk.get("net_arch") is not None:
        total = check_net_arch(pk["net_arch"], algo)
        if total > MAX_KWARG_SUM:  # the agent file would refuse it after training
            raise ConfigError(
                f"policy_kwargs.net_arch: the layer widths sum to {total} > {MAX_KWARG_SUM}, "
                "more than an agent file holds"
            )


def check_net_arch(arch: Any, algo: str) -> int:
    """A list of layer widths (ints >= 1), or a dict of such lists keyed ``pi`` + ``qf``
    (sac/td3) or ``pi`` / ``vf`` (ppo), as SB3 takes it; returns the sum of the widths."""
    keys = ("pi", "vf") if algo == "ppo" else ("pi", "qf")
    form = (
        "a list of layer widths (integers >= 1, e.g. [128, 128]) or a mapping of such lists "
        f"with the keys {' and '.join(keys) if algo != 'ppo' else 'pi and/or vf'}"
    )

    def widths(x: Any, where: str) -> int:
        ok = isinstance(x, list | tuple) and all(
            isinstance(w, numbers.Integral) and not isinstance(w, bool) and w >= 1 for w in x
        )
        if not ok:
            raise ConfigError(f"{where} must be {form}, got {x!r}")
        return int(sum(x))

    if not isinstance(arch, Mapping):
        return widths(arch, "policy_kwargs.net_arch")
    extra = sorted(str(k) for k in set(arch) - set(keys))
    missing = [] if algo == "ppo" else [k for k in keys if k not in arch]
    if extra or missing:
        raise ConfigError(
            f"policy_kwargs.net_arch must be {form} ({algo}); unexpected keys {extra}, "
            f"missing {missing}"
        )
    return sum(widths(v, f"policy_kwargs.net_arch.{k}") for k, v in arch.items())


def _algo_params(algo: str) -> set[str]:
    """Constructor keywords of the SB3 algorithm (minus those train() sets itself)."""
    from agents.residual import algo_class

    sig = inspect.signature(algo_class(algo).__init__)
    return {p for p in sig.parameters if p != "self"} - set(RESERVED_ALGO_KEYS)


def load_train_config(path: str | Path | None, algo: str) -> TrainConfig:
    """Defaults, overridden by the YAML file; unknown keys rejected. Algo defaults merged in."""
    data: dict[str, Any] = {}
    if path is not None:
        import yaml

        p = Path(path)
        try:
            loaded = yaml.safe_load(p.read_text(encoding="utf-8"))
        except UnicodeDecodeError as e:
            raise ConfigError(
                f"{p}: not a UTF-8 text file (byte {e.object[e.start]:#04x} at position "
                f"{e.start}); the config must be a YAML file"
            ) from None
        except IsADirectoryError:
            raise ConfigError(f"{p}: is a directory; the config must be a YAML file") from None
        except yaml.YAMLError as e:
            raise ConfigError(f"{p}: not valid YAML ({str(e).splitlines()[0]})") from e
        except OSError as e:
            raise ConfigError(f"{p}: cannot read the config ({e.strerror})") from e
        if loaded is not None and not isinstance(loaded, Mapping):
            raise ConfigError(f"{p}: the YAML must be a mapping, got {type(loaded).__name__}")
        data = dict(loaded or {})
    try:
        cfg = from_dict(TrainConfig, data)
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}" if path else str(e)) from e
    algo_kwargs = {**ALGO_DEFAULTS.get(algo, {}), **dict(cfg.algo_kwargs)}
    if isinstance(algo_kwargs.get("train_freq"), list):  # YAML's [N, "step"]: SB3 takes a tuple
        algo_kwargs["train_freq"] = tuple(algo_kwargs["train_freq"])
    return dataclasses.replace(cfg, algo_kwargs=algo_kwargs)
