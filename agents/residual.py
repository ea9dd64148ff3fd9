"""Residual RL on top of the QP visual servo: the wrapper, scaled features and a loadable policy.

Final action (physical units, per step): ``dq = clip(dq_QP + scale * a * dq_max)`` with the
agent's ``a`` in ``[-1, 1]^5``, clipped to the velocity and position limits. The pure-RL variant
(no base policy) uses ``dq = clip(a * dq_max)``.

The agent sees a Dict of scaled features (fixed scales, no running statistics, so a saved model
needs no normaliser), built by :class:`ResidualFeatures` from the raw env observation:

========================  =====  =====================================================
key                       size   content
========================  =====  =====================================================
``q``                     5      estimated configuration, mapped to [-1, 1] over its limits
``gap``                   5      ``(q_cmd - q) / dq_max`` (what the backlash hides)
``image_error``           2      ``(probe_px - target_px) / e_i,t``
``tip_px``                2      real-image probe position, centre 0, image half-size 1
``probe_dir``/``normal``  3+3    unit vectors as observed
``orientation_error``     1      ``(n . m) / e_o,t``
``contact``               3      one-hot I/II/III
``preview``               2k     next targets relative to the current one / 50 px
``prev_action``           5      ``prev dq / dq_max``
``play_state``            5      a play operator of reference width (mid of the env's
                                 width range) run on the *commanded* joints: where the
                                 command sits in a typical dead band (from command
                                 history only; the true widths are never used)
``progress``              1      fraction of the path done
``base_action``           5      ``dq_QP / dq_max`` (residual variant only)
========================  =====  =====================================================
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from agents.config import BASE_POLICIES, FEATURE_SETS
from baselines.servo import QPVisualServo, check_finite, octscan_base
from octscan_env.errors import ObservationError
from octscan_env.sim.actuation import increment_bounds, play_operator

PREVIEW_SCALE = 50.0  # [px] scale of the preview offsets
CLIP = 10.0  # scaled features are clipped to +- this
FEATURE_PX = 10.0  # [px] scale of the image-error features (the paper's e_i,t in pixels)


def make_base_policy(
    env: gym.Env, base: str = "qp", servo_kwargs: dict[str, Any] | None = None
) -> Any:
    """The base policy of a residual agent: the QP servo, or the QP servo with the adaptive
    (online-estimated widths, non-privileged) inverse-backlash feed-forward, optionally with the
    complementary filter on the measured image position (:mod:`baselines.image_filter`;
    ``_filtered``), or the QP servo on the play-aware state estimate with the inverse
    feed-forward (:mod:`baselines.play_estimator`; ``play_estimator``)."""
    if base == "qp":
        return QPVisualServo.from_env(env, **(servo_kwargs or {}))
    if base == "play_estimator":
        from baselines.play_estimator import PlayEstimatingServo

        return PlayEstimatingServo.from_env(env, **(servo_kwargs or {}))
    if base in ("adaptive_inverse", "adaptive_inverse_filtered"):
        from baselines.inverse_backlash import AdaptiveInverseBacklashServo

        policy = AdaptiveInverseBacklashServo.from_env(env, **(servo_kwargs or {}))
        if base == "adaptive_inverse_filtered":
            from baselines.image_filter import FilteredServo

            policy.servo = FilteredServo(policy.servo)
        return policy
    raise ValueError(f"base must be one of {list(BASE_POLICIES)}, got {base!r}")


# the scene-independent keys: errors, joint lags, the play state and actions (no absolute joints,
# pixels or directions, whose distribution is the training scene's)
RELATIVE_KEYS = (
    "gap",
    "image_error",
    "orientation_error",
    "contact",
    "preview",
    "prev_action",
    "play_state",
    "base_action",
)
HISTORY = 4  # [steps] past image errors and applied increments of features="history"


class ResidualFeatures:
    """Raw ``OCTScan`` observation -> scaled Dict for the agent (stateful: ``play_state``).

    ``features="relative"`` keeps only :data:`RELATIVE_KEYS`; ``"history"`` adds the last
    :data:`HISTORY` image errors and applied increments (oldest first), so that a memoryless
    policy can average the measurement noise over the motion it commanded.

    ``flat=True`` gives the same numbers as one ``Box`` (the Dict's keys concatenated in the
    order of :attr:`dict_space`, i.e. ``gymnasium.spaces.flatten``) for an SB3 ``MlpPolicy``:
    SB3's Dict path (a replay buffer and a flatten per key) costs ~28 % of each SAC update on
    these small networks (12.3 against 8.8 ms, measured side by side)."""

    def __init__(
        self,
        env: gym.Env,
        with_base_action: bool = True,
        features: str = "full",
        flat: bool = False,
    ) -> None:
        if features not in FEATURE_SETS:
            raise ValueError(f"features must be one of {FEATURE_SETS}, got {features!r}")
        self.feature_set = features
        base = octscan_base(env, "ResidualFeatures")
        rob = base.cfg.robot
        cam = base.cfg.camera
        self.q_mid = 0.5 * (np.asarray(rob.q_min) + np.asarray(rob.q_max))  # (5,)
        self.q_half = 0.5 * (np.asarray(rob.q_max) - np.asarray(rob.q_min))  # (5,)
        self.dq_max = np.asarray(rob.dq_max, dtype=float)  # (5,)
        self.center = np.array([cam.width / 2.0, cam.height / 2.0])  # (2,) [px]
        self.half = np.array([cam.width / 2.0, cam.height / 2.0])  # (2,) [px]
        self.e_i_t = FEATURE_PX  # a fixed scale (not the gate): shipped agents keep their inputs
        self.e_o_t = float(base.cfg.task.e_o_threshold)
        self.preview = int(base.cfg.task.preview)
        self.J_c_inv = base.kin.J_c_inv  # (2, 2) nominal
        bl = base.cfg.backlash if base.cfg.robot_model == "backlash" else None
        if bl is not None:
            self.w_ref = 0.5 * (
                np.asarray(bl.width_low) + np.asarray(bl.width_high)
            )  # (5,) joint space
        else:
            self.w_ref = np.zeros(5)
        self.with_base_action = with_base_action
        self._y_ref: np.ndarray | None = None
        n = 2 * self.preview
        sizes = {
            "q": 5,
            "gap": 5,
            "image_error": 2,
            "tip_px": 2,
            "probe_dir": 3,
            "normal": 3,
            "orientation_error": 1,
            "contact": 3,
            "preview": n,
            "prev_action": 5,
            "play_state": 5,
            "progress": 1,
        }
        if with_base_action:
            sizes["base_action"] = 5
        if features == "relative":
            sizes = {k: v for k, v in sizes.items() if k in RELATIVE_KEYS}
        if features == "history":
            sizes["image_error_history"] = 2 * HISTORY
            sizes["action_history"] = 5 * HISTORY
        self._hist: list[np.ndarray] = []  # (HISTORY, 7) past [image error (2), increment (5)]
        self._keys = tuple(sizes)
        self.dict_space = spaces.Dict(
            {k: spaces.Box(-CLIP, CLIP, (s,), dtype=np.float32) for k, s in sizes.items()}
        )
        self.flat = bool(flat)
        self.space: spaces.Space = (
            spaces.flatten_space(self.dict_space) if self.flat else self.dict_space
        )

    @property
    def keys(self) -> tuple[str, ...]:
        """The feature names, in the order of the flat layout."""
        return tuple(self.dict_space.spaces)

    def reset(self) -> None:
        self._y_ref = None
        self._hist = []

    def __call__(
        self, obs: dict[str, np.ndarray], base_action: np.ndarray | None = None
    ) -> dict[str, np.ndarray] | np.ndarray:
        q = np.asarray(obs["q"], dtype=float)
        q_cmd = np.asarray(obs["q_cmd"], dtype=float)
        x_cmd = np.concatenate([q_cmd[:3], self.J_c_inv @ q_cmd[3:5]])  # (5,) commanded joints
        self._y_ref = (
            x_cmd.copy() if self._y_ref is None else play_operator(x_cmd, self._y_ref, self.w_ref)
        )
        h = 0.5 * self.w_ref
        play = np.divide(x_cmd - self._y_ref, h, out=np.zeros(5), where=h > 0)  # (5,) in [-1, 1]
        target = np.asarray(obs["target_px"], dtype=float)
        prev = np.asarray(obs["path_preview"], dtype=float).reshape(-1, 2) - target  # (k, 2)
        n = np.asarray(obs["probe_dir"], dtype=float)
        m = np.asarray(obs["normal"], dtype=float)
        out = {
            "q": (q - self.q_mid) / self.q_half,
            "gap": (q_cmd - q) / self.dq_max,
            "image_error": (np.asarray(obs["probe_px"], dtype=float) - target) / self.e_i_t,
            "tip_px": (np.asarray(obs["tip_px"], dtype=float) - self.center) / self.half,
            "probe_dir": n,
            "normal": m,
            "orientation_error": np.array([float(n @ m) / self.e_o_t]),
            "contact": np.asarray(obs["contact"], dtype=float),
            "preview": prev.ravel() / PREVIEW_SCALE,
            "prev_action": np.asarray(obs["prev_action"], dtype=float) / self.dq_max,
            "play_state": play,
            "progress": np.asarray(obs["progress"], dtype=float),
        }
        if self.with_base_action:
            if base_action is None:
                raise ValueError("the residual features need the base action")
            out["base_action"] = np.asarray(base_action, dtype=float) / self.dq_max
        if self.feature_set == "history":
            now = np.concatenate([out["image_error"], out["prev_action"]])  # (7,)
            if not self._hist:  # episode start: the history is the present
                self._hist = [now] * HISTORY
            past = np.array(self._hist)  # (HISTORY, 7) oldest first
            out["image_error_history"] = past[:, :2].ravel()
            out["action_history"] = past[:, 2:].ravel()
            self._hist = [*self._hist[1:], now]
        if self.flat:  # one clip and cast instead of one per key
            flat = np.concatenate([out[k] for k in self.dict_space.spaces])  # (d,)
            return np.clip(flat, -CLIP, CLIP).astype(np.float32)
        return {k: np.clip(out[k], -CLIP, CLIP).astype(np.float32) for k in self._keys}


def compose_action(
    a: np.ndarray,
    base_dq: np.ndarray | None,
    scale: float,
    q_cmd: np.ndarray,
    dq_max: np.ndarray,
    q_min: np.ndarray,
    q_max: np.ndarray,
) -> np.ndarray:
    """``clip(base + scale * a * dq_max)`` (or ``clip(a * dq_max)`` without base) to the limits."""
    a = np.asarray(a, dtype=float)
    if a.shape != (5,):
        raise ValueError(f"residual action must have shape (5,), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"residual action must be finite, got {a.tolist()}")
    a = np.clip(a, -1.0, 1.0)
    dq = a * dq_max if base_dq is None else np.asarray(base_dq, dtype=float) + scale * a * dq_max
    lo, hi = increment_bounds(q_cmd, q_min, q_max, dq_max)
    return np.minimum(np.maximum(dq, lo), hi)


class ResidualWrapper(gym.Wrapper):
    """Residual (default) or pure-RL action on a raw ``OCTScan`` env, with scaled features.

    Args:
        env: a raw (physical-units) ``OCTScan*`` env.
        scale: residual authority as a fraction of ``dq_max`` (residual variant only).
        residual: ``False`` gives the pure-RL variant (no base policy, no ``base_action`` key).
        residual_penalty: reward weight on ``-||a||^2 / 5`` (keeps the agent near the QP servo).
        servo_kwargs: overrides for :meth:`QPVisualServo.from_env` (e.g. ``solver``).
        base_policy: the base policy the residual corrects (:func:`make_base_policy`).
        features: the agent's inputs, one of :data:`~agents.config.FEATURE_SETS`
            (:class:`ResidualFeatures`).
        flat: the features as one ``Box`` (for an ``MlpPolicy``) instead of a ``Dict``.
    """

    def __init__(
        self,
        env: gym.Env,
        scale: float = 0.5,
        residual: bool = True,
        residual_penalty: float = 0.0,
        servo_kwargs: dict[str, Any] | None = None,
        base_policy: str = "qp",
        features: str = "full",
        flat: bool = False,
    ) -> None:
        super().__init__(env)
        if not (np.isfinite(scale) and scale > 0):
            raise ValueError(f"scale must be a finite number > 0, got {scale!r}")
        if not (np.isfinite(residual_penalty) and residual_penalty >= 0):
            raise ValueError(f"residual_penalty must be >= 0, got {residual_penalty!r}")
        base = octscan_base(env, "ResidualWrapper")
        rob = base.cfg.robot
        self.scale = float(scale)
        self.residual = bool(residual)
        self.residual_penalty = float(residual_penalty)
        self.dq_max = np.asarray(rob.dq_max, dtype=float)
        self.q_min = np.asarray(rob.q_min, dtype=float)
        self.q_max = np.asarray(rob.q_max, dtype=float)
        self.servo = make_base_policy(env, base_policy, servo_kwargs) if self.residual else None
        self.features = ResidualFeatures(
            env, with_base_action=self.residual, features=features, flat=flat
        )
        self.observation_space = self.features.space
        self.action_space = spaces.Box(-1.0, 1.0, (5,), dtype=np.float32)
        self._raw: dict[str, np.ndarray] | None = None
        self._base: np.ndarray | None = None

    def _base_action(self, raw: dict[str, np.ndarray]) -> np.ndarray | None:
        if self.servo is None:
            return None
        a, _ = self.servo.predict(raw)
        return np.asarray(a, dtype=float)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        raw, info = self.env.reset(seed=seed, options=options)
        if self.servo is not None:
            self.servo.reset()
        self.features.reset()
        self._raw = raw
        self._base = self._base_action(raw)
        return self.features(raw, self._base), info

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if self._raw is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        a = np.asarray(action, dtype=float)
        dq = compose_action(
            a,
            self._base,
            self.scale,
            np.asarray(self._raw["q_cmd"], dtype=float),
            self.dq_max,
            self.q_min,
            self.q_max,
        )
        raw, reward, terminated, truncated, info = self.env.step(dq.astype(np.float32))
        a_c = np.clip(a, -1.0, 1.0)
        pen = float(a_c @ a_c) / 5.0
        info["base_action"] = None if self._base is None else self._base.copy()
        info["residual_action"] = a_c
        info["applied_action"] = dq
        info["residual_penalty"] = -pen
        reward = float(reward) - self.residual_penalty * pen
        self._raw = raw
        self._base = self._base_action(raw)
        return self.features(raw, self._base), reward, terminated, truncated, info


class ResidualPolicy:
    """A trained SB3 model + (optionally) the QP servo, on RAW env observations; ``predict()`` protocol.

    Runs exactly the wrapper's pipeline (base action, scaled features, composition) so
    ``octscan evaluate --policy PATH.zip`` can run it on the raw env.
    """

    def __init__(
        self,
        model: Any,
        env: gym.Env,
        scale: float,
        residual: bool,
        servo_kwargs: dict[str, Any] | None = None,
        base_policy: str = "qp",
        features: str = "full",
        flat: bool = False,
    ) -> None:
        base = octscan_base(env, "ResidualPolicy")
        rob = base.cfg.robot
        self.model = model
        self.env = base
        self.scale = float(scale)
        self.residual = bool(residual)
        self.servo = make_base_policy(env, base_policy, servo_kwargs) if residual else None
        self.features = ResidualFeatures(
            env, with_base_action=residual, features=features, flat=flat
        )
        self.dq_max = np.asarray(rob.dq_max, dtype=float)
        self.q_min = np.asarray(rob.q_min, dtype=float)
        self.q_max = np.asarray(rob.q_max, dtype=float)
        self.last_info: dict[str, Any] = {}
        self._episode: Any = object()

    def reset(self) -> None:
        if self.servo is not None:
            self.servo.reset()
        self.features.reset()
        self._episode = getattr(self.env, "episode_id", None)

    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        try:
            return self._predict(observation, state, episode_start, deterministic)
        except (KeyError, IndexError, TypeError, ValueError, AttributeError):
            self._check_observation(observation)  # a clear message when the input is the cause
            raise

    def _check_observation(self, observation: Any) -> None:
        """:class:`ObservationError` unless ``observation`` is one finite observation of the env."""
        space = self.env.observation_space
        if not isinstance(observation, Mapping):
            raise ObservationError(
                f"ResidualPolicy takes the env's Dict observation, got {type(observation).__name__}"
            )
        missing = [k for k in space.spaces if k not in observation]
        if missing:
            raise ObservationError(
                f"observation lacks {missing}; the env's keys are {list(space.spaces)}"
            )
        for k, sub in space.spaces.items():
            a = np.asarray(observation[k])
            if a.shape != sub.shape:
                raise ObservationError(
                    f"observation[{k!r}] must have shape {sub.shape} (one env: ResidualPolicy "
                    f"runs on a single raw env observation), got {a.shape}"
                )
        check_finite(observation, list(space.spaces))

    def _predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any,
        episode_start: np.ndarray | None,
        deterministic: bool,
    ) -> tuple[np.ndarray, Any]:
        if np.asarray(observation["q"]).ndim != 1:
            raise ValueError("ResidualPolicy runs on a single (non-vector) raw env observation")
        ep = getattr(self.env, "episode_id", None)
        if (episode_start is not None and np.any(episode_start)) or (
            ep is not None and ep != self._episode
        ):
            self.reset()
        base = None
        if self.servo is not None:
            b, _ = self.servo.predict(observation)
            base = np.asarray(b, dtype=float)
            self.last_info = dict(self.servo.last_info)
        feats = self.features(observation, base)
        a, _ = self.model.predict(feats, deterministic=deterministic)
        a = np.asarray(a, dtype=float).reshape(5)
        dq = compose_action(
            a,
            base,
            self.scale,
            np.asarray(observation["q_cmd"], dtype=float),
            self.dq_max,
            self.q_min,
            self.q_max,
        )
        self.last_info["residual_action"] = a.tolist()
        return dq.astype(np.float32), state


def metadata_path(model_path: str | Path) -> Path:
    p = Path(model_path)
    return p.with_suffix(".json") if p.suffix == ".zip" else p.with_name(p.name + ".json")


def algo_class(algo: str) -> Any:
    """SB3 algorithm class by name (imports torch)."""
    from stable_baselines3 import PPO, SAC, TD3

    classes = {"sac": SAC, "td3": TD3, "ppo": PPO}
    if algo not in classes:
        raise ValueError(f"algo must be one of {sorted(classes)}, got {algo!r}")
    return classes[algo]


def load_policy(
    path: str | Path, env: gym.Env, trust_pickle: bool = False, force: bool = False
) -> ResidualPolicy:
    """A :class:`ResidualPolicy` from a shipped agent's name, an ``.agent.zip`` or an SB3 zip.

    ``.agent.zip`` archives load without pickle (:func:`agents.agent_file.load_agent`); a plain
    SB3 zip is pickled and is refused (:class:`~agents.agent_file.PickleRefusedError`) unless
    ``trust_pickle`` (then loaded by SB3, with a warning). The agent's observation layout must
    equal the features this env yields, and the env's id the one it was trained on unless
    ``force`` (:class:`~agents.agent_file.AgentMismatchError`).
    """
    from agents.agent_file import (
        AgentFileError,
        AgentMismatchError,
        is_agent_file,
        load_agent,
        same_layout,
    )
    from agents.registry import resolve_model
    from agents.sb3_zip import load_sb3_zip

    if not isinstance(path, str | Path):
        raise TypeError(f"path must be an agent name or a file path, got {type(path).__name__}")
    if not isinstance(env, gym.Env):
        raise TypeError(
            f"env must be a gymnasium env (gym.make of an OCTScan id), got {type(env).__name__}"
        )
    octscan_base(env, "load_policy", AgentMismatchError)  # before any file is read
    p = resolve_model(path)
    if is_agent_file(p):
        model, meta = load_agent(p)
    else:
        model, meta = load_sb3_zip(p, trust_pickle=trust_pickle)
    own, spec = meta.get("env_id"), env.unwrapped.spec or env.spec
    if own is not None and spec is not None and spec.id != own and not force:
        raise AgentMismatchError(
            f"{p.name} was trained on {own}, not {spec.id}; pass force=True (--force) to run "
            "it there anyway"
        )
    flat = meta.get("flat_features", False)
    if not isinstance(flat, bool):  # an SB3 zip's metadata (agent files are checked on read)
        raise AgentFileError(f"{p}: metadata flat_features must be true or false, got {flat!r}")
    pol = ResidualPolicy(
        model,
        env,
        meta["scale"],
        meta["residual"],
        meta.get("servo_kwargs"),
        meta.get("base_policy", "qp"),
        meta.get("features", "full"),
        flat,
    )
    if not same_layout(pol.features.space, model.observation_space):
        raise AgentMismatchError(
            f"{p}: the agent's observations {model.observation_space} differ from the features "
            f"of this env {pol.features.space} (other preview length or residual flag?)"
        )
    return pol


__all__ = [
    "ResidualFeatures",
    "ResidualPolicy",
    "ResidualWrapper",
    "compose_action",
    "load_policy",
    "metadata_path",
]
