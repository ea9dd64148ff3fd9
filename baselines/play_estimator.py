"""QP servo + a play-aware state estimate + the inverse-backlash feed-forward (no privileged info).

Under backlash the QP servo's inputs are wrong in two ways: the measurements are noisy, and the
motion it commanded is not the motion the robot made, so a filter that predicts with the commanded
increments (:mod:`baselines.image_filter`) averages the noise but lags every reversal. Here each
joint's true position is estimated by a grid Bayes filter over the play operator's unknown width
(inside the configured range: prior knowledge) and unknown start inside the band, pushed through
the play operator with the commands really applied and weighted by the noisy joint measurements
(markers for the instrument, the board for the camera; their noise is the sensor's specification,
``PerceptionConfig.q_noise``). The estimate then drives

- the inverse-backlash feed-forward: the output model and the widths are the filter's posterior
  means (not an open-loop model with envelope-estimated widths);
- a complementary filter on the measured image position that predicts with the ESTIMATED motion,
  ``p_hat = a p_meas + (1 - a) (p_hat_prev + J(q_hat) (q_hat - q_hat_prev))``, which knows the play;
- the QP servo, which sees ``q_hat`` and ``p_hat``.

A forgetting factor on the accumulated residuals keeps the filter from locking onto the grid point
nearest the truth (the true width and start are almost never on the grid).

Measured on ``OCTScanBacklash-v0`` (the paper's servo, gated circle, mean image error):

- model selection, seeds 9000-9019, over the image gain ``a``: 1.0 1.72 px, 0.5 1.08, 0.3 0.87,
  0.25 0.83-0.84, 0.2 0.84, 0.15 0.89 (the adaptive inverse + image filter: 1.77; the QP: 2.71); the
  forgetting factor 0.95-1.0 changes it by less than its interval;
- held out, seeds 10000-10019: 0.83 px, coverage 1.000, 0 violations (QP 2.66, adaptive inverse +
  image filter 1.72);
- the instrument joints' estimate is 6-8x closer to the truth than the markers' measurement; the
  camera's is not better than the board's (``J_c``'s model error of up to 3 % is not in the
  filter's model), so moving ``probe_px`` to the estimated camera made it worse (1.28 px), and a
  complementary filter on the camera changed nothing beyond the noise;
- through the vision pipeline (``OCTScanBacklashVision-v0``), whose joint estimate is already
  play-aware, it does not help (1.17 px against the adaptive inverse's 1.11, seeds 9000-9005).

The fused image measurement (``tip_fusion``, ``camera_gain``; the builtin policy
``qp-play-estimator-fused``): ``probe_px`` is the OCT point projected through the board's camera
translation, so its error is the pixel noise plus ``f / z`` times the camera's (0.12 mm, ~0.6 px);
``tip_px``, the same point in the real camera, is another pixel draw. Averaging the two (``tip_px``
moved to F_c0 by the camera translation) halves the pixel noise's variance, and a complementary
filter on the camera translation that predicts with the estimated tendon motion lowers the
camera's share. Where the error comes from (selection seeds 9000-9009): 0.80 px as shipped; with
the true ``probe_px`` fed in 0.49, the true joints 0.78; without pixel noise 0.66, without camera
noise 0.68. Selection seeds 9000-9019: 0.84 px without, tip fusion alone 0.79, with
``camera_gain`` 0.3 / 0.4 / 0.5 / 0.7 / 1.0 0.76 / 0.76 / 0.76 / 0.77 / 0.78; held out
(10000-10019) with 0.4: **0.74 ± 0.04 px** against 0.83 ± 0.05, coverage 1.000, 0 violations.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from baselines.inverse_backlash import (
    InverseBacklashServo,
    _encoder_camera,
    default_deadzone_frac,
    require_backlash_env,
)
from baselines.servo import QPVisualServo
from octscan_env.errors import ConfigError


class JointPlayFilter:
    """Grid Bayes filter of ``n`` joints, each behind a play operator of unknown width and start.

    Hypotheses per joint: ``n_width`` widths in ``[low, high]`` x ``n_pos`` starts in the band;
    every array is ``(n, H)``. ``forget`` multiplies the accumulated squared residuals each update
    (1: the exact batch posterior; below 1: a window of about ``1 / (1 - forget)`` steps).
    """

    def __init__(
        self,
        width_low: np.ndarray,
        width_high: np.ndarray,
        meas_std: np.ndarray,
        n_width: int = 17,
        n_pos: int = 17,
        forget: float = 0.99,
    ) -> None:
        lo = np.asarray(width_low, dtype=float)  # (n,)
        hi = np.asarray(width_high, dtype=float)  # (n,)
        std = np.asarray(meas_std, dtype=float)  # (n,)
        if lo.ndim != 1 or lo.shape != hi.shape or lo.shape != std.shape:
            raise ValueError(
                f"width_low, width_high and meas_std must be 1-D of one length, got "
                f"{lo.shape}, {hi.shape}, {std.shape}"
            )
        if np.any(lo < 0) or np.any(hi < lo) or np.any(std <= 0):
            raise ValueError("need 0 <= width_low <= width_high and meas_std > 0")
        if n_width < 1 or n_pos < 1:
            raise ValueError(f"n_width and n_pos must be >= 1, got {n_width}, {n_pos}")
        if not 0 < forget <= 1:
            raise ValueError(f"forget must be in (0, 1], got {forget}")
        t = np.linspace(0.0, 1.0, n_width) if n_width > 1 else np.array([0.5])
        f = np.linspace(-1.0, 1.0, n_pos) if n_pos > 1 else np.array([0.0])
        w = lo[:, None] + (hi - lo)[:, None] * t[None, :]  # (n, n_width)
        self.width = np.repeat(w, len(f), axis=1)  # (n, H) full band widths
        self._half = 0.5 * self.width  # (n, H)
        self._frac = np.tile(f, len(t))[None, :]  # (1, H) start / half width
        self._inv_var = 1.0 / std[:, None] ** 2  # (n, 1)
        self.forget = float(forget)
        self.y = np.zeros_like(self.width)  # (n, H) true joint per hypothesis
        self.sse = np.zeros_like(self.width)  # (n, H) discounted squared residuals / var
        self._w: np.ndarray | None = None

    def reset(self, x0: np.ndarray) -> None:
        """First command ``x0`` (n,): the true joints anywhere in their bands around it."""
        self.y = np.asarray(x0, dtype=float)[:, None] + self._half * self._frac
        self.sse = np.zeros_like(self.y)
        self._w = None

    def predict(self, x_cmd: np.ndarray) -> None:
        """The command ``x_cmd`` (n,) through every hypothesis' play operator."""
        x = np.asarray(x_cmd, dtype=float)[:, None]  # (n, 1)
        self.y = np.minimum(np.maximum(self.y, x - self._half), x + self._half)

    def update(self, x_meas: np.ndarray) -> None:
        """A measurement ``x_meas`` (n,) of the true joints (white noise of ``meas_std``)."""
        r = self.y - np.asarray(x_meas, dtype=float)[:, None]  # (n, H)
        self.sse = self.forget * self.sse + r * r * self._inv_var
        self._w = None

    def weights(self) -> np.ndarray:
        """(n, H) posterior weights, each row summing to 1."""
        if self._w is None:
            w = np.exp(-0.5 * (self.sse - self.sse.min(axis=1, keepdims=True)))
            self._w = w / w.sum(axis=1, keepdims=True)
        return self._w

    @property
    def estimate(self) -> np.ndarray:
        """(n,) posterior mean of the true joints."""
        return np.einsum("nh,nh->n", self.weights(), self.y)

    @property
    def width_estimate(self) -> np.ndarray:
        """(n,) posterior mean of the band widths."""
        return np.einsum("nh,nh->n", self.weights(), self.width)


class PlayEstimatingServo(InverseBacklashServo):
    """The QP servo on a play-aware joint and image estimate, with the inverse feed-forward.

    Same SB3-style ``predict`` protocol, single env. Needs ``q`` to measure the true joints (model
    sensing with ``camera_estimate`` "board" or "true", or the vision pipeline's estimate).
    """

    # its filters read these too (a NaN there would stay in the image and camera estimates)
    OWN_KEYS: ClassVar[dict[str, tuple[int, ...]]] = {
        "q": (5,),
        "q_cmd": (5,),
        "probe_px": (2,),
        "tip_px": (2,),
        "camera_mm": (2,),
    }

    def __init__(
        self,
        servo: QPVisualServo,
        width_low: np.ndarray,
        width_high: np.ndarray,
        meas_std: np.ndarray,
        gain: float = 0.25,
        forget: float = 0.99,
        deadzone_frac: float = 0.0,
        n_grid: int = 17,
        tip_fusion: bool = False,
        camera_gain: float | None = None,
    ) -> None:
        lo = self._check(width_low)  # (5,) joint space
        hi = self._check(width_high)  # (5,)
        if not 0 < gain <= 1:
            raise ValueError(f"gain must be in (0, 1], got {gain}")
        if not isinstance(tip_fusion, bool | np.bool_):
            raise ValueError(f"tip_fusion must be true or false, got {tip_fusion!r}")
        if camera_gain is not None and (
            isinstance(camera_gain, bool)
            or not isinstance(camera_gain, int | float)
            or not 0 < camera_gain <= 1
        ):
            raise ValueError(f"camera_gain must be None or a number in (0, 1], got {camera_gain!r}")
        super().__init__(
            servo, widths=0.5 * (lo + hi), correct_camera=False, deadzone_frac=deadzone_frac
        )
        # a floor on the noise: a joint measured exactly still has rounding (float32 observations)
        std = np.maximum(np.asarray(meas_std, dtype=float), 1e-6)  # (5,) joint space
        self.filter = JointPlayFilter(lo, hi, std, n_grid, n_grid, forget)
        self.gain = float(gain)  # [-] weight of the new image measurement
        # average probe_px with the real camera's tip_px moved to F_c0 (an independent pixel draw)
        self.tip_fusion = bool(tip_fusion)
        # [-] weight of the new board camera measurement in a camera filter (None: no filter)
        self.camera_gain = None if camera_gain is None else float(camera_gain)
        self._q_hat: np.ndarray | None = None  # (5,) configuration estimate
        self._p_hat: np.ndarray | None = None  # (2,) [px] filtered probe_px
        self._t_hat: np.ndarray | None = None  # (2,) [mm] filtered camera translation

    @classmethod
    def from_env(
        cls,
        env: Any,
        tip_fusion: bool = False,
        camera_gain: float | None = None,
        **servo_overrides: Any,
    ) -> PlayEstimatingServo:
        """The env's width RANGE and noise specification (prior knowledge), never its draws.

        ``tip_fusion`` and ``camera_gain`` are this estimator's (``__init__``); every other
        keyword goes to :meth:`QPVisualServo.from_env`."""
        require_backlash_env(env, cls.__name__, backlash=False)  # its estimate runs on any robot
        u = env.unwrapped
        if _encoder_camera(env):
            raise ConfigError(
                "PlayEstimatingServo needs the camera measured (camera_estimate='board' or "
                "'true'); with the encoder estimate use the adaptive inverse servo"
            )
        if (tip_fusion or camera_gain is not None) and u.cfg.sensing == "vision":
            raise ConfigError(
                "tip_fusion and camera_gain fuse model sensing's independent tip_px and board "
                "camera; the vision pipeline's are not (OCTScanBacklashVision-v0: 3.06 px "
                "against 1.27 without): leave them off on a vision env"
            )
        bl = u.cfg.backlash
        servo = QPVisualServo.from_env(env, **servo_overrides)
        kin = servo.kin
        # (5,) [rad, rad, mm, mm, mm] of q (the env's config is resolved: the robot default)
        q_std = np.asarray(u.cfg.perception.q_noise or (0.0,) * 5, dtype=float)
        # the camera translation's noise in tendon space: through the nominal J_c^-1 (per row)
        cam_std = np.sqrt((kin.J_c_inv**2) @ (q_std[3:5] ** 2))  # (2,)
        std = np.concatenate([q_std[:3], cam_std])  # (5,) joint space
        return cls(
            servo,
            np.asarray(bl.width_low),
            np.asarray(bl.width_high),
            std,
            deadzone_frac=default_deadzone_frac(env),
            tip_fusion=tip_fusion,
            camera_gain=camera_gain,
        )

    def _new_episode(self) -> None:
        super()._new_episode()
        self._q_hat = None
        self._p_hat = None
        self._t_hat = None

    def _image_measurement(
        self, observation: dict[str, np.ndarray], q_hat: np.ndarray
    ) -> np.ndarray:
        """(2,) [px] the probe's F_c0 pixel measurement this step, before the image filter.

        ``probe_px`` projects the OCT point through the board's camera translation ``t`` (the
        camera part of ``q``), so its error is the pixel noise plus ``f / z`` times the camera's.
        With ``camera_gain``, ``t`` is replaced by a complementary filter of it that predicts with
        the estimated tendon motion. With ``tip_fusion``, the real camera's ``tip_px`` (the same
        point, another pixel draw) moved to F_c0 by that ``t`` is averaged in: the pixel noise's
        variance halves.
        """
        meas = np.asarray(observation["probe_px"], dtype=float)  # (2,)
        if not (self.tip_fusion or self.camera_gain is not None):
            return meas
        kin = self.servo.kin
        t_meas = np.asarray(observation["q"], dtype=float)[3:5]  # (2,) [mm] board camera
        t = t_meas
        if self.camera_gain is not None:
            if self._t_hat is not None and self._q_hat is not None:
                pred = self._t_hat + (q_hat[3:5] - self._q_hat[3:5])  # (2,)
                t = self.camera_gain * t_meas + (1.0 - self.camera_gain) * pred
            self._t_hat = t
        cam = kin.camera
        z = float(kin.tip_c0(q_hat)[2])  # [mm] the OCT point's depth (the same in F_ck)
        f = np.array([cam.fx / z, cam.fy / z])  # (2,) [px/mm]
        meas = meas + f * (t - t_meas)
        if self.tip_fusion:
            if "tip_px" not in observation:
                raise ValueError(
                    "tip_fusion needs the observation's 'tip_px'; build the servo with "
                    "tip_fusion=False for this env"
                )
            moved = np.asarray(observation["tip_px"], dtype=float) + f * t  # (2,) in F_c0
            meas = 0.5 * (meas + moved)
        return meas

    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        q_cmd = self._start_step(observation, episode_start)
        kin = self.servo.kin
        x_cmd = kin.q_to_x(q_cmd)  # (5,) commands really applied so far
        x_meas = kin.q_to_x(np.asarray(observation["q"], dtype=float))  # (5,)
        if self._q_hat is None:  # the episode's first step
            self.filter.reset(x_cmd)
        else:
            self.filter.predict(x_cmd)
        self.filter.update(x_meas)
        x_hat = self.filter.estimate  # (5,)
        self.widths = self.filter.width_estimate
        self._y_hat = x_hat
        q_hat = kin.x_to_q(x_hat)  # (5,)
        meas = self._image_measurement(observation, q_hat)  # (2,)
        detected = float(np.asarray(observation.get("detected", 1.0)).reshape(-1)[0]) > 0.5
        if self._p_hat is None:  # the first step (set together with _q_hat)
            p_hat = meas
        else:
            J = kin.jacobians(q_hat)["J"]  # (2, 5) image Jacobian at the estimate
            predicted = self._p_hat + J @ (q_hat - self._q_hat)  # (2,)
            p_hat = self.gain * meas + (1.0 - self.gain) * predicted if detected else predicted
        self._q_hat, self._p_hat = q_hat, p_hat
        obs = dict(observation)
        obs["q"] = q_hat.astype(np.float32)
        obs["probe_px"] = p_hat.astype(np.float32)
        if "camera_mm" in obs:
            cam = np.asarray(observation["camera_mm"], dtype=float).copy()
            cam[:2] = q_hat[3:5]
            obs["camera_mm"] = cam.astype(np.float32)
        return self._act(obs, x_cmd, state)


__all__ = ["JointPlayFilter", "PlayEstimatingServo"]
