"""QP servo + inverse-backlash feed-forward with the TRUE dead-band widths (classical reference).

The classical compensation of a play operator (Tao & Kokotovic) keeps a model ``y_hat`` of the
actuator output (the true joints) by running the play operator on the commands that were really
applied, and inverts it: to move the output by ``dx`` it commands ``y_hat + dx + w/2`` when
moving up and ``y_hat + dx - w/2`` when moving down, so a reversal adds a jump of the full width.
The initial position inside the band is unknown to the controller (it assumes the centre).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from baselines.servo import QPVisualServo, check_finite, check_observation
from octscan_env.errors import ConfigError, ObservationError
from octscan_env.sim.actuation import play_operator


def require_backlash_env(env: Any, who: str, backlash: bool = True) -> None:
    """:class:`ConfigError` unless ``env`` is one OCTScan env (on the backlash robot if
    ``backlash``)."""
    import gymnasium as gym

    from octscan_env.config import EnvConfig

    base = getattr(env, "unwrapped", env)
    if isinstance(base, gym.vector.VectorEnv) or not isinstance(
        getattr(base, "cfg", None), EnvConfig
    ):
        raise ConfigError(
            f"{who}.from_env needs one OCTScan env (gym.make('OCTScanBacklash-v0'); it runs on a "
            f"single env, not a batch), got {type(base).__name__}"
        )
    if backlash and base.cfg.robot_model != "backlash":
        raise ConfigError(
            f"{who} compensates tendon backlash: use it on OCTScanBacklash-v0 or "
            f"OCTScanBacklashVision-v0, not on the {base.cfg.robot_model!r} robot"
        )


class InverseBacklashServo:
    """Wraps :class:`QPVisualServo`; same SB3-style ``predict`` protocol, single env only.

    ``widths`` are the full dead-band widths in joint space ``[alpha, beta, d, q_c1, q_c2]``.
    With ``env`` given (an ``OCTScanBacklash`` env, wrapped or not) they are read from the env's
    current episode draws at the start of every episode (``env.unwrapped.robot_model.draws``): the
    privileged "true widths" reference.
    """

    def __init__(
        self,
        servo: QPVisualServo,
        widths: np.ndarray | None = None,
        env: Any = None,
        deadzone: float = 1e-4,
        correct_camera: bool = True,
        deadzone_frac: float = 0.0,
    ) -> None:
        if widths is None and env is None:
            raise ValueError(
                "InverseBacklashServo needs either the true widths or the env to read them from"
            )
        self.servo = servo
        # the observed camera is the encoders' (camera_estimate="commanded"): replace it by the
        # backlash model's; False when the env observes the true camera (board, true)
        self.correct_camera = bool(correct_camera)
        self.env = env.unwrapped if env is not None and hasattr(env, "unwrapped") else env
        self.widths = None if widths is None else self._check(widths)
        self.deadzone = float(
            deadzone
        )  # [joint units] increments below this do not count as a direction
        if not 0.0 <= deadzone_frac < 1.0:
            raise ValueError(f"deadzone_frac must be in [0, 1), got {deadzone_frac}")
        # [-] and below this fraction of the joint's width either (see VISION_DEADZONE_FRAC)
        self.deadzone_frac = float(deadzone_frac)
        kin = servo.kin
        self.J_c_xy = kin.J_c[:2]  # (2, 2) nominal tendons -> camera
        self._y_hat: np.ndarray | None = None  # (5,) model of the true joints
        self._episode: int | None = None
        self.last_info: dict[str, Any] = {}

    @staticmethod
    def _check(widths: np.ndarray) -> np.ndarray:
        w = np.asarray(widths, dtype=float)
        if w.shape != (5,) or not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError(
                f"widths must be 5 finite values >= 0, got {np.asarray(widths).tolist()}"
            )
        return w

    @classmethod
    def from_env(cls, env: Any, **servo_overrides: Any) -> InverseBacklashServo:
        require_backlash_env(env, cls.__name__)
        servo = QPVisualServo.from_env(env, **servo_overrides)
        return cls(
            servo,
            env=env,
            correct_camera=_encoder_camera(env),
            deadzone_frac=default_deadzone_frac(env),
        )

    def reset(self) -> None:
        self._new_episode()
        self._episode = None

    def _new_episode(self) -> None:
        self.servo.reset()  # fresh solver: order-independent evaluations
        self._y_hat = None

    def _correct_camera(
        self, observation: dict[str, np.ndarray], x_cmd: np.ndarray
    ) -> dict[str, np.ndarray]:
        """Replace the encoder camera estimate by the backlash model's (J_c y_hat), first order.

        ``probe_px`` of the virtual camera moves with the camera estimate through the
        interaction matrix at the estimated OCT point.
        """
        assert self._y_hat is not None
        q = np.asarray(observation["q"], dtype=float)
        cam_model = self.J_c_xy @ self._y_hat[3:5]  # (2,) [mm]
        dcam = cam_model - self.J_c_xy @ x_cmd[3:5]  # (2,) [mm] model - encoder estimate
        if not np.any(dcam):
            return observation
        t_c0 = self.servo.kin.tip_c0(q)  # (3,) [mm]
        L = self.servo.kin.interaction_matrix(t_c0)  # (2, 3)
        out = dict(observation)
        out["probe_px"] = np.asarray(observation["probe_px"], dtype=float) + L[:, :2] @ dcam
        q2 = q.copy()
        q2[3:5] += dcam
        out["q"] = q2
        if "camera_mm" in out:
            out["camera_mm"] = np.asarray(observation["camera_mm"], dtype=float) + dcam
        return out

    # what the wrapper reads itself, with trailing shapes (its servo checks the rest)
    OWN_KEYS: ClassVar[dict[str, tuple[int, ...]]] = {"q": (5,), "q_cmd": (5,)}

    def _check_single(self, observation: Any) -> None:
        """:class:`ObservationError` unless one env's finite observation: checked before the play
        model sees it (a NaN there would stay in its state)."""
        check_observation(observation, self.OWN_KEYS)
        check_finite(observation, self.OWN_KEYS)
        if np.asarray(observation["q_cmd"]).ndim != 1:
            raise ObservationError(
                f"{type(self).__name__} runs on a single (non-vector) env observation"
            )

    def _start_step(
        self, observation: dict[str, np.ndarray], episode_start: np.ndarray | None
    ) -> np.ndarray:
        """``q_cmd`` (5,) of a single-env observation; a new episode resets the model."""
        self._check_single(observation)
        q_cmd = np.asarray(observation["q_cmd"], dtype=float)
        if episode_start is not None and np.any(episode_start):
            self.reset()
        return q_cmd

    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        q_cmd = self._start_step(observation, episode_start)
        if self.env is not None:
            ep = getattr(self.env, "episode_id", None)
            if ep != self._episode:  # new episode: forget the model, read that episode's widths
                self._new_episode()
                self._episode = ep
            self.widths = self._check(self.env.robot_model.draws["widths"])
        assert self.widths is not None
        x_cmd = self.servo.kin.q_to_x(q_cmd)  # (5,) commands really applied so far
        # the model of the output follows the real commands (so env clipping is accounted for)
        self._y_hat = (
            x_cmd.copy() if self._y_hat is None else play_operator(x_cmd, self._y_hat, self.widths)
        )
        obs = self._correct_camera(observation, x_cmd) if self.correct_camera else observation
        return self._act(obs, x_cmd, state)

    def _act(
        self, obs: dict[str, np.ndarray], x_cmd: np.ndarray, state: Any
    ) -> tuple[np.ndarray, Any]:
        """The servo's increment on ``obs`` through the inverse of the play model (``_y_hat``,
        ``widths``), from the applied commands ``x_cmd`` (5,)."""
        assert self._y_hat is not None and self.widths is not None
        dq_qp, _ = self.servo.predict(obs)
        dq_qp = np.asarray(dq_qp, dtype=float)
        dx = self.servo.kin.q_to_x(dq_qp)  # (5,) desired output increment, joint space
        h = 0.5 * self.widths
        y_d = self._y_hat + dx
        dz = np.maximum(self.deadzone, self.deadzone_frac * self.widths)  # (5,)
        x_new = np.where(dx > dz, y_d + h, np.where(dx < -dz, y_d - h, x_cmd + dx))
        dx_cmd = x_new - x_cmd  # (5,) joint increment including the compensation
        dq = self.servo.kin.x_to_q(dx_cmd)
        dq = np.clip(dq, -self.servo.dq_max, self.servo.dq_max)
        self.last_info = {**self.servo.last_info, "compensation": (dq - dq_qp).tolist()}
        return dq.astype(np.float32), state


class AdaptiveInverseBacklashServo(InverseBacklashServo):
    """Inverse-backlash feed-forward with widths ESTIMATED online (no privileged information).

    The instrument joints are observed (markers): their gap ``q_cmd - q`` stays within
    ``+- w/2`` and spans the band after reversals, so the envelope of the low-pass filtered gap
    (EMA, to keep the marker noise out) estimates each width, clipped to the configured range.
    Until a joint has reversed (envelope below half the range's low end) it uses the middle of
    the range; the camera tendons, which the servo cannot observe, always use the middle.
    Measured (10 held-out seeds, gated circle, ``OCTScanBacklash-v0``): 2.39 px mean image error
    (QP 5.66, these widths fixed at mid-range 3.03, true widths 1.88).
    """

    def __init__(
        self,
        servo: QPVisualServo,
        width_low: np.ndarray,
        width_high: np.ndarray,
        smoothing: float = 0.3,
        deadzone: float = 1e-4,
        correct_camera: bool = True,
        deadzone_frac: float = 0.0,
    ) -> None:
        self.width_low = self._check(width_low)  # (5,) joint space
        self.width_high = self._check(width_high)  # (5,)
        if not 0 < smoothing <= 1:
            raise ValueError(f"smoothing must be in (0, 1], got {smoothing}")
        self.smoothing = float(smoothing)  # EMA weight of the newest gap
        mid = 0.5 * (self.width_low + self.width_high)
        super().__init__(
            servo,
            widths=mid,
            deadzone=deadzone,
            correct_camera=correct_camera,
            deadzone_frac=deadzone_frac,
        )
        self._new_episode()

    @classmethod
    def from_env(cls, env: Any, **servo_overrides: Any) -> AdaptiveInverseBacklashServo:
        """The env's configured width RANGE (prior knowledge), never the episode's draws."""
        require_backlash_env(env, cls.__name__)
        bl = env.unwrapped.cfg.backlash
        servo = QPVisualServo.from_env(env, **servo_overrides)
        lo, hi = np.asarray(bl.width_low), np.asarray(bl.width_high)
        return cls(
            servo,
            lo,
            hi,
            correct_camera=_encoder_camera(env),
            deadzone_frac=default_deadzone_frac(env),
        )

    @property
    def _n_seen(self) -> int:
        """Joints whose true position is observed: the camera too unless it is the encoders'."""
        return 3 if self.correct_camera else 5

    def _new_episode(self) -> None:
        super()._new_episode()
        k = self._n_seen
        self._ema: np.ndarray | None = None  # (k,) filtered gap of the observed joints
        self._lo = np.full(k, np.inf)
        self._hi = np.full(k, -np.inf)
        self.widths = 0.5 * (self.width_low + self.width_high)

    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        self._check_single(observation)
        if episode_start is not None and np.any(episode_start):
            self.reset()
        k = self._n_seen
        kin = self.servo.kin
        x = kin.q_to_x(np.asarray(observation["q"], dtype=float))  # (5,) joint space
        gap = (kin.q_to_x(np.asarray(observation["q_cmd"], dtype=float)) - x)[:k]  # (k,)
        a = self.smoothing
        self._ema = gap if self._ema is None else (1 - a) * self._ema + a * gap
        self._lo = np.minimum(self._lo, self._ema)
        self._hi = np.maximum(self._hi, self._ema)
        span = self._hi - self._lo  # (k,)
        lo, hi = self.width_low[:k], self.width_high[:k]
        mid = 0.5 * (lo + hi)
        self.widths = np.concatenate(
            [np.where(span > 0.5 * lo, np.clip(span, lo, hi), mid), self.widths[k:]]
        )
        return super().predict(observation, state, None, deterministic)


__all__ = [
    "VISION_DEADZONE_FRAC",
    "AdaptiveInverseBacklashServo",
    "InverseBacklashServo",
    "default_deadzone_frac",
]

# [-] Through the vision pipeline, a compensation on every sign change of the servo's increment
# falls into a two-step limit cycle with the pipeline's play-aware joint estimate (coverage
# 0.24-0.29 on the selection seeds 9000-9005): increments below this fraction of the joint's
# width then move without a compensation jump. Measured on 6 selection seeds (adaptive + filter /
# true widths, px): 0.1 5.70 / 3.20 (cycle), 0.15 1.64 / 2.22 (coverage 0.96 / 0.75), 0.2
# 1.55 / 1.30, 0.3 1.48 / 1.33, 0.5 1.64 / 1.48; on 20 (9000-9019): 0.25 2.05 / 1.49 with
# episodes still cycling (min coverage 0.27 / 0.41), 0.3 1.58 / 1.35, 0.35 1.64 / 1.37 (min
# coverage 0.95 / 0.97): 0.35 keeps a margin above the cycle. Model sensing keeps none (0.1
# 1.68 / 1.83, 0.2 1.95 / 1.94 px against 1.79 / 1.80 with none).
VISION_DEADZONE_FRAC = 0.35


def default_deadzone_frac(env: Any) -> float:
    """:data:`VISION_DEADZONE_FRAC` on a vision-sensing env, else 0 (no relative dead zone)."""
    cfg = _env_cfg(env)
    return VISION_DEADZONE_FRAC if getattr(cfg, "sensing", "model") == "vision" else 0.0


def _encoder_camera(env: Any) -> bool:
    """Whether the env observes the camera through the encoders (``camera_estimate="commanded"``)."""
    cfg = _env_cfg(env)
    return cfg is None or getattr(cfg.perception, "camera_estimate", "commanded") == "commanded"


def _env_cfg(env: Any) -> Any:
    """The ``EnvConfig`` of an octscan env, wrapped or not (None for anything else)."""
    return getattr(env.unwrapped if hasattr(env, "unwrapped") else env, "cfg", None)
