"""Training configuration: a frozen, validated section of the one config tree.

:class:`TrainConfig` holds what ``octscan train`` reads from its YAML: the residual settings, the
env (``env_kwargs``: ``gym.make`` keywords, validated into an
:class:`~octscan_env.config.EnvConfig`), the servo (``servo_kwargs``: fields of
:class:`~baselines.servo.ServoConfig`) and the SB3 algorithm (``algo_kwargs``, checked against
the algorithm's constructor). Unknown keys are rejected at every level.
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from octscan_env.config import check_types, from_dict, require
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


def validate(cfg: TrainConfig, algo: str, env_id: str) -> None:
    """Check the nested settings against what they configure (env, servo, SB3 algorithm)."""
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
            loaded = yaml.safe_load(p.read_text())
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
    return dataclasses.replace(cfg, algo_kwargs=algo_kwargs)
