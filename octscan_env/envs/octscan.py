"""The one composed Gymnasium env: robot model x sensing mode, scene, path task."""

from __future__ import annotations

import copy
import dataclasses
import math
import warnings
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from octscan_env.config import (
    BacklashConfig,
    EnvConfig,
    PathConfig,
    SurfaceConfig,
    VisionConfig,
    replace,
)
from octscan_env.envs.observation import FeatureObservation
from octscan_env.envs.options import build_config, resolve_defaults
from octscan_env.envs.registration import MAX_EPISODE_STEPS
from octscan_env.envs.robots import ROBOT_MODELS, RobotModel
from octscan_env.envs.sensing import SENSING_MODES, SensingMode
from octscan_env.envs.task import PathTask, gate_open, reward_terms, weighted_sum
from octscan_env.errors import ActionError, ConfigError, UnreachableError
from octscan_env.perception.base import Features
from octscan_env.sim.actuation import clip_increment
from octscan_env.sim.feasibility import check_scene_cached
from octscan_env.sim.paths import make_path
from octscan_env.sim.scenario import first_feasible, scene_info
from octscan_env.sim.simulator import SimState, STRASSimulator


class OCTScanEnv(gym.Env):
    """STRAS flexible endoscope with a side-viewing OCT probe tracking a path drawn on the image.

    ## Description
    Simulates the system of Zhang et al., "Image-Guided Control of an Endoscopic Robot for OCT
    Path Scanning" (RA-L 2021): a flexible instrument (rotation ``alpha``, bending ``beta``,
    insertion ``d``) carrying a rigid OCT probe, out of a channel of an endoscope whose camera
    translates (``q_x``, ``q_y``). The probe must follow a path on the tissue with its axis
    parallel to the surface and its sheath touching it.

    One class composes a **robot model** (``robot=``, :data:`~octscan_env.envs.robots.ROBOT_MODELS`)
    and a **sensing mode** (``sensing=``, :data:`~octscan_env.envs.sensing.SENSING_MODES`); the
    registered ids are presets:

    ============================  ==========  =======
    id                            robot       sensing
    ============================  ==========  =======
    ``OCTScan-v0``                ideal       model
    ``OCTScanVision-v0``          ideal       vision
    ``OCTScanBacklash-v0``        backlash    model
    ``OCTScanBacklashVision-v0``  backlash    vision
    ============================  ==========  =======

    *ideal*: the nominal model, exactly. *backlash*: a play operator per joint between the
    commanded and the true joints ``x = [alpha, beta, d, q_c1, q_c2]`` and a true robot whose
    bending length, probe length and tendon-to-camera Jacobian ``J_c`` differ from the nominal
    model, drawn per episode (:class:`~octscan_env.config.BacklashConfig`; the draws are in
    ``info["backlash"]``, never observed). The paper names such nonlinearities as the main
    limitation of its servo (§VII). *model* sensing: the true state plus calibrated noise, no
    rendering. *vision* sensing: the pipeline of paper §VI on a rendered endoscopic image
    (ChArUco board on the tissue, two probe markers) and a polar OCT B-scan.

    Backlash calibration (``python benchmarks/backlash_calibration.py --episodes 20 --scale 0 0.5
    1 1.5 2``: the paper's QP servo, gated circle, held-out seeds 10000-10019, tracking phase; mean
    over episodes of the per-episode mean / max image error, coverage; measured 2026-12-14):
    widths x 0: 1.64 / 4.7 px, 0.999; x 0.5: 2.10 / 8.9, 0.986; defaults: 2.61 / 13.0, 0.957;
    x 1.5: 3.05 / 15.2, 0.912; x 2: 3.28 / 15.5, 0.859; ``camera_estimate="commanded"`` (the
    encoders, blind to the camera play): 5.73 / 16.7, 0.588. The paper's experiment: 4.64 / 10 px
    with the error threshold, 5.61 / 17.4 without; our vision pipeline on the same robot
    (``OCTScanBacklashVision-v0``): 2.04 / 14.7 gated.

    ## Action Space
    ``Box(-dq_max, dq_max, (5,), float32)``: ``dq = [d_alpha, d_beta, d_d, d_q_x, d_q_y]`` in rad,
    rad, mm, mm, mm per step (defaults 0.157, 0.157, 2, 2, 2). Out-of-range finite actions are
    clipped to the velocity and position limits and the clip is reported in ``info``; non-finite,
    non-real or wrongly shaped actions raise :class:`~octscan_env.errors.ActionError` (a
    ``ValueError``). RL code should use ``gymnasium.wrappers.RescaleAction(env, -1, 1)``.

    ## Observation Space
    ``Dict`` of float32 ``Box`` es: ``q`` (estimated configuration, 5), ``q_cmd`` (commanded, 5),
    ``probe_px`` (OCT point in the virtual camera F_c0, px, 2), ``target_px`` (desired pixel, 2),
    ``tip_px`` (OCT point in the real image, for visibility, 2), ``probe_dir`` (n, 3), ``normal``
    (estimated m, 3), ``contact`` (one-hot states I/II/III, 3), ``camera_mm`` (2), ``path_preview``
    (the next ``preview`` target pixels, flattened), ``prev_action`` (5), ``progress`` (fraction of
    the path done, 1), ``oct_gap`` (estimated OCT gap d_OCT, mm, 1, at most 10; negative when
    indenting, which only model sensing sees) and ``detected`` (1 when the probe was detected this
    step, else its image position is the last one, 1). Vision sensing adds ``camera`` (uint8 H x W x 3, the frame downsampled to
    ``vision.image_size``, default 144 x 180; left out with ``vision.image_observation=False``)
    and ``oct`` (uint8 B-scan, rows x A-lines x 1). With
    the backlash robot in model mode, the camera part of ``q`` is the board estimate the vision
    pipeline makes (``camera_estimate="board"``: true plus 0.12 mm per axis, also in ``probe_px``);
    ``"commanded"`` is the encoders' (blind to the camera tendons' play).

    ## Rewards
    ``reward = sum(w_k * term_k)`` over the named terms ``image`` (-e_i / e_i,t), ``orientation``
    (-|n.m| / e_o,t), ``depth`` (-|depth error| / 1 mm), each capped at -5, ``progress`` (+1 per
    path sample advanced), ``safety`` (-1 on indentation > delta_max) and ``effort``
    (-||dq / dq_max||^2); weights in :class:`~octscan_env.config.RewardConfig`. The unweighted
    terms are in ``info["reward_terms"]``.

    ## Starting State
    The probe ``start_height`` mm above the first path sample (inverse kinematics, camera at the
    origin of F_c0), on the branch the whole-path feasibility sweep found at construction
    (:mod:`octscan_env.sim.feasibility`; an unscannable scene raises
    :class:`~octscan_env.errors.UnreachableError` naming the first infeasible sample), perturbed uniformly by ``start_noise`` on ``alpha``, ``beta`` (rad) and ``d``
    (mm); with backlash, each joint also starts at a random position inside its dead band.

    ## Episode End
    ``terminated`` when the last path sample has been scanned, or on a safety violation
    (indentation, or penetration of the bending section or rigid probe, above ``delta_max``;
    ``info["errors"]["shaft_penetration_mm"]``). Truncation only through ``max_episode_steps``
    (600).

    ## Arguments
    ``config`` (:class:`~octscan_env.config.EnvConfig` or nested dict, unknown keys rejected) and
    the shortcuts ``robot`` ("ideal" | "backlash"), ``sensing`` ("model" | "vision"), ``path``
    (kind or dict), ``surface`` (kind or dict), ``schedule`` ("timed" | "gated"; default timed
    for the ideal robot in model mode, gated otherwise), ``psi_deg``, ``psi_convention`` ("full" |
    "half"), ``psi_sampling`` ("cap" | "angle"), ``pixel_noise``, ``dropout_prob``, ``q_noise``,
    ``camera_estimate`` ("true" | "board" | "commanded"; these perception disturbances, and
    ``PerceptionConfig``'s ``gap_noise`` and ``contact_flip_prob``, are model sensing's: a vision
    id raises ``ConfigError`` on them), ``backlash`` and ``vision`` (sections as dicts; on the
    ideal robot only ``backlash.sensing_latency`` applies, its widths and model errors raise; a
    model-sensing id raises on ``vision`` settings but ``image_observation``),
    ``scenario`` ("fixed" | "random" or a :class:`~octscan_env.config.ScenarioConfig` dict: a new
    feasible scene from the env's RNG at every reset, described in ``info["scene"]``; a reset
    that finds none in ``max_draws`` raises ``UnreachableError`` and leaves no episode),
    ``image_size`` (height, width), ``render_mode`` ("rgb_array"). Keywords override the config.

    ## Version History
    * v0: initial release. 0.2: whole-probe contact, feasibility sweep and start branch, block
      noise, EKF vision estimator; the backlash robot's model-mode camera estimate is the board's
      (``"board"``), was the encoders' (``"commanded"``, still available);
      ``vision.image_observation`` (default True: the observation is unchanged); a vision id
      refuses the model-sensing disturbances (``psi_deg``, ``dropout_prob``, ...), a model id the
      ``vision`` settings (``image_size``, ...), and the ideal robot the backlash widths and model
      errors, which they used to ignore; the ids are registered without gymnasium's passive env
      checker (``disable_env_checker=True``: after a first reset that raised, it broke every
      later step), same trajectories.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012

    def __init__(
        self,
        config: EnvConfig | Mapping[str, Any] | None = None,
        *,
        render_mode: str | None = None,
        **keywords: Any,
    ) -> None:
        cfg = build_config(config, **keywords)
        check_composition(cfg)
        robot_cls, sensing_cls = ROBOT_MODELS[cfg.robot_model], SENSING_MODES[cfg.sensing]
        if cfg.sensing != "model":
            check_vision_perception(cfg.perception, robot_cls.defaults)
        else:
            check_model_vision(cfg.vision, robot_cls.defaults)
        if cfg.robot_model == "ideal":
            check_ideal_backlash(cfg.backlash)
        cfg = resolve_defaults(cfg, robot_cls.defaults, sensing_cls.defaults)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}"
            )
        self.cfg = cfg
        self.render_mode = render_mode
        self.robot_model: RobotModel = robot_cls(cfg)
        self._sensing_cls = sensing_cls
        self._build_scene(cfg)
        warn_episode_length(cfg.task, len(self.task.targets))  # random scenes are sized to fit
        self.scene_info: dict[str, Any] = {"kind": "fixed", "draws": 0, **self._scene_summary()}
        self._q_min = np.asarray(
            cfg.robot.q_min, dtype=float
        )  # (5,) limits, cached off the hot path
        self._q_max = np.asarray(cfg.robot.q_max, dtype=float)  # (5,)
        self._dq_max = np.asarray(cfg.robot.dq_max, dtype=float)  # (5,)
        self._limits = (self._q_min.tolist(), self._q_max.tolist(), self._dq_max.tolist())
        self._weights = cfg.reward.as_dict()  # reward weights by term name (frozen config)
        self.action_space = spaces.Box(
            -self._dq_max.astype(np.float32), self._dq_max.astype(np.float32), dtype=np.float32
        )
        self.features_obs = FeatureObservation(cfg)
        self.observation_space = spaces.Dict(
            {**self.features_obs.spaces(), **self.sensing.spaces()}
        )
        self.episode_id = -1  # incremented at every reset (lets policies detect a new episode)
        self.last_info: dict[str, Any] = {}
        self._prev_action = np.zeros(5)
        self._state: SimState | None = None
        self._features: Features | None = None

    # ------------------------------------------------------------------ gymnasium API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        if options is not None and not isinstance(options, Mapping):
            raise ConfigError(f"reset options must be a dict or None, got {type(options).__name__}")
        if options:  # a silently ignored option would hide a misconfigured experiment
            raise ConfigError(
                f"OCTScanEnv.reset takes no options, got keys {sorted(options)}; configure the "
                "env through gym.make(ID, config=..., scenario=...) instead"
            )
        super().reset(seed=seed)
        rng = self.np_random
        self.episode_id += 1
        if self.cfg.scenario.kind == "random":
            try:
                self._draw_scene(rng)
            except UnreachableError as e:
                self._state = None  # no episode: step() asks for a reset, not the last scene's
                raise UnreachableError(
                    f"{e}. Reset with another seed, or widen the ScenarioConfig ranges (or raise "
                    "max_draws)"
                ) from e
        self.sim.set_model(*self.robot_model.sample_episode(rng))
        dmm, drad = self.cfg.task.start_noise
        q0 = self.start_q + rng.uniform(-1.0, 1.0, 5) * np.array([drad, drad, dmm, 0.0, 0.0])
        q0 = np.clip(q0, self.cfg.robot.q_min, self.cfg.robot.q_max)
        self.task.reset()
        self.sensing.reset()
        self._prev_action = np.zeros(5)
        self._state = self.sim.reset(q0, rng)
        self._features = self.sensing.observe(self.sim, self._state, self._state.q_cmd, 0, rng)
        info = {
            "target_index": 0,
            "phase": "positioning",
            "scene": copy.deepcopy(self.scene_info),
            **self.robot_model.info(),
        }
        self.last_info = info
        return self._observation(), info

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Apply the action, simulate, observe, reward terms, termination, info."""
        if self._state is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        a = check_action(action)
        dq, clip, clipped = clip_increment(a, self.sim.q_cmd, *self._limits)
        index, tracking = self.task.index, not self.task.positioning
        state = self._state = self.sim.step(dq)
        feats = self._features = self.sensing.observe(
            self.sim, state, state.q_cmd, index, self.np_random
        )
        err = self.task.errors(state, self.kin, index)
        cc = self.cfg.contact
        violation = (
            state.shaft_penetration if cc.whole_probe else state.indentation
        ) > cc.delta_max
        self.task.record(index, err, state.contact, tracking or self.cfg.task.schedule == "gated")
        gate = self._gate(feats, index)
        advanced = self.task.advance(gate)
        terms = reward_terms(err, advanced, violation, dq, self._limits[2], self.cfg.task)
        reward = weighted_sum(terms, self._weights)
        terminated = bool(self.task.finished or violation)
        self._prev_action = dq
        info = self._step_info(err, terms, clip, clipped, index, tracking, violation, gate)
        self.last_info = info
        return self._observation(), reward, terminated, False, info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return self.sensing.render(self)

    # ------------------------------------------------------------------ scene
    def _build_scene(self, cfg: EnvConfig) -> None:
        """Simulator, task, sensing and the start pose of the scene of ``cfg``; raises
        :class:`~octscan_env.errors.UnreachableError` when the whole-path sweep rejects it."""
        sim = STRASSimulator(cfg)
        path = make_path(cfg.path, sim.surface, sim.kin)
        task = PathTask(cfg.task, path, sim.surface, sim.kin, cfg.robot.sheath_radius)
        tc = cfg.task
        feas = check_scene_cached(
            sim.kin, task.targets, task.normals, tc.start_height, tc.e_o_threshold, cfg.surface
        )
        self.scene_cfg, self.sim, self.kin, self.task = cfg, sim, sim.kin, task
        self.feasibility, self.start_q = feas, feas.start_q
        self.sensing: SensingMode = self._sensing_cls(cfg, sim, task)

    def _draw_scene(self, rng: np.random.Generator) -> None:
        """A new feasible random scene from ``rng`` (re-drawn while the sweep rejects it)."""

        def build(surface: SurfaceConfig, path: PathConfig) -> None:
            self._build_scene(replace(self.cfg, surface=surface, path=path))

        _, _, _, draws, reasons = first_feasible(self.cfg.scenario, self.cfg.camera, rng, build)
        self.scene_info = {
            "kind": "random",
            "draws": draws,
            "rejected": reasons,
            **self._scene_summary(),
        }

    def _scene_summary(self) -> dict[str, Any]:
        c = self.scene_cfg
        return {
            **scene_info(c.surface, c.path),
            "n_samples": self.task.n,
            "feasibility": self.feasibility.summary(),
        }

    # ------------------------------------------------------------------ step parts
    def _gate(self, feats: Features, index: int) -> bool:
        """Algorithm 1's gate on the *estimated* errors (what the controller could know)."""
        tc = self.cfg.task
        n0, n1, n2 = feats.probe_dir.tolist()
        m0, m1, m2 = feats.normal.tolist()
        e_o_est = abs(n0 * m0 + n1 * m1 + n2 * m2)
        pd = self.task.target_rows[index]
        u, v = feats.probe_px.tolist()
        e_i_est = math.hypot(u - pd[0], v - pd[1])
        return gate_open(e_o_est, e_i_est, feats.contact, tc.e_o_threshold, tc.e_i_threshold)

    def _step_info(
        self,
        err: dict[str, float],
        terms: dict[str, float],
        clip: np.ndarray,
        clipped: bool,
        index: int,
        tracking: bool,
        violation: bool,
        gate: bool,
    ) -> dict[str, Any]:
        state, feats = self._state, self._features
        assert state is not None and feats is not None
        return {
            "errors": err,
            "reward_terms": terms,
            "action_clipped": clipped,
            "action_clip": clip,
            "target_index": index,
            "next_target_index": self.task.index,
            "tracking": tracking,
            "phase": "tracking" if tracking else "positioning",
            "contact_state": int(state.contact),
            "contact_state_est": int(feats.contact),
            "indentation_mm": state.indentation,
            "force_n": state.force,
            "shaft_penetration_mm": state.shaft_penetration,  # whole instrument, after deflection
            "commanded_penetration_mm": state.commanded_penetration,  # before the contact model
            "safety_violation": bool(violation),
            "coverage": self.task.coverage,
            "path_finished": self.task.finished,
            "is_success": bool(
                self.task.finished
                and not violation
                and self.task.coverage >= self.cfg.task.success_coverage
            ),
            "gate": gate,
            **self.robot_model.info(),
        }

    def _observation(self) -> dict[str, np.ndarray]:
        f, s = self._features, self._state
        assert f is not None and s is not None
        obs = self.features_obs.build(f, s.q_cmd, self.task, self._prev_action)
        obs.update(self.sensing.observation())
        return obs

    # ------------------------------------------------------------------ for people and tools
    @property
    def state(self) -> SimState | None:
        """True simulator state (for evaluation and figures; not part of the observation)."""
        return self._state

    @property
    def features(self) -> Features | None:
        """The perception's latest estimate (what the observation was built from)."""
        return self._features


def check_composition(cfg: EnvConfig) -> None:
    """:class:`ConfigError` unless ``cfg`` names a known robot model and sensing mode."""
    if cfg.robot_model not in ROBOT_MODELS:
        raise ConfigError(f"robot must be one of {sorted(ROBOT_MODELS)}, got {cfg.robot_model!r}")
    if cfg.sensing not in SENSING_MODES:
        raise ConfigError(f"sensing must be one of {sorted(SENSING_MODES)}, got {cfg.sensing!r}")


# PerceptionConfig fields of model sensing (the perception model's disturbances) and their
# unset values: the vision pipeline measures the rendered images instead, so a value set there
# would be ignored without a word (dropout_prob=0.5 on OCTScanVision-v0 kept every detection)
_MODEL_ONLY = {
    "pixel_noise": None,
    "dropout_prob": 0.0,
    "q_noise": None,
    "camera_estimate": None,
    "psi_deg": 0.0,
    "contact_flip_prob": 0.0,
    "gap_noise": 0.0,
}


def check_vision_perception(pc: Any, robot_defaults: Mapping[str, Any]) -> None:
    """:class:`ConfigError` naming the model-sensing disturbances set for vision sensing (a value
    equal to the robot model's default is what an env's resolved ``cfg`` holds: accepted, so
    ``gym.make(id, config=env.unwrapped.cfg)`` makes the same env)."""
    bad = [
        f"{k}={getattr(pc, k)!r}"
        for k, unset in _MODEL_ONLY.items()
        if getattr(pc, k) != unset and getattr(pc, k) != robot_defaults.get(k, unset)
    ]
    if bad:
        raise ConfigError(
            f"{', '.join(bad)}: model-sensing disturbances (PerceptionConfig), which the vision "
            "pipeline does not use: it measures the rendered camera image and B-scan. Disturb "
            "those instead (config={'vision': {'render': {'noise_std': ..., 'n_specular': ...}, "
            "'occluders': [...]}}), or use sensing='model' (OCTScan-v0, OCTScanBacklash-v0)"
        )


def _changed(value: Any, default: Any, prefix: str = "") -> list[str]:
    """``name=value`` of the fields of a config dataclass that differ from ``default``'s
    (nested sections by their dotted names)."""
    out: list[str] = []
    for f in dataclasses.fields(value):
        v, d = getattr(value, f.name), getattr(default, f.name)
        if v == d:
            continue
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            out += _changed(v, d, f"{prefix}{f.name}.")
        else:
            out.append(f"{prefix}{f.name}={v!r}")
    return out


def check_model_vision(vc: VisionConfig, robot_defaults: Mapping[str, Any]) -> None:
    """:class:`ConfigError` naming the ``vision`` fields set for model sensing, which renders no
    image and runs no vision pipeline (``image_size``, the renderer, the markers' tracking ...
    would be ignored); a ``charuco_motion`` equal to the robot model's default is what an env's
    resolved ``cfg`` holds: accepted, and so is ``image_observation`` (no image either way)."""
    default = dataclasses.replace(VisionConfig(), image_observation=vc.image_observation)
    if vc.charuco_motion == robot_defaults.get("charuco_motion"):
        default = dataclasses.replace(default, charuco_motion=vc.charuco_motion)
    bad = _changed(vc, default)
    if bad:
        raise ConfigError(
            f"vision {', '.join(bad)}: the vision pipeline's settings, which model sensing does "
            "not use (it renders no image); use sensing='vision' (OCTScanVision-v0, "
            "OCTScanBacklashVision-v0), or disturb the model's perception with psi_deg, "
            "pixel_noise, dropout_prob, q_noise"
        )


def check_ideal_backlash(bc: BacklashConfig) -> None:
    """:class:`ConfigError` naming the ``backlash`` fields set for the ideal robot, which has no
    play and no model error: only ``sensing_latency`` applies to it (a value equal to the
    default's or to ``BacklashConfig.ideal()``'s is accepted)."""
    default, none = BacklashConfig(), BacklashConfig.ideal()
    bad = [
        f"{f.name}={getattr(bc, f.name)!r}"
        for f in dataclasses.fields(bc)
        if f.name != "sensing_latency"
        and getattr(bc, f.name) not in (getattr(default, f.name), getattr(none, f.name))
    ]
    if bad:
        raise ConfigError(
            f"backlash {', '.join(bad)}: the ideal robot has no tendon play and no model error "
            "(only backlash.sensing_latency applies to it); use robot='backlash' "
            "(OCTScanBacklash-v0, OCTScanBacklashVision-v0)"
        )


def warn_episode_length(task: Any, n_samples: int, limit: int = MAX_EPISODE_STEPS) -> None:
    """Warn when the path cannot be finished within the registered time limit: the timed
    schedule needs ``positioning_steps + n_samples`` steps, the gated one at least ``n_samples``
    (the env cannot see a ``max_episode_steps`` given to ``gym.make``: gymnasium keeps it in the
    TimeLimit wrapper)."""
    need = n_samples + (task.positioning_steps if task.schedule == "timed" else 0)
    if need > limit:
        warnings.warn(
            f"the path has {n_samples} samples and the {task.schedule} schedule needs at least "
            f"{need} steps, more than the registered {limit} (max_episode_steps): the episode "
            "is truncated before the path's end. Widen PathConfig.spacing, shorten the path, or "
            "pass gym.make(..., max_episode_steps=...) above it",
            UserWarning,
            stacklevel=3,
        )


def check_action(action: Any) -> np.ndarray:
    """The action as a float (5,) array; :class:`ActionError` if it is not 5 finite real numbers."""
    if type(action) is np.ndarray and action.shape == (5,) and action.dtype.kind in "fiub":
        a = action.astype(float)
        if all(map(math.isfinite, a.tolist())):  # the usual case, without the checks below
            return a
    try:
        arr = np.asarray(action)
    except (ValueError, TypeError) as exc:  # ragged nested sequences
        raise ActionError(f"action must be 5 real numbers, got {action!r} ({exc})") from None
    if arr.dtype.kind not in "fiub":  # complex, strings, objects: not real numbers
        raise ActionError(
            f"action must be 5 real numbers [d_alpha, d_beta, d_d, d_q_x, d_q_y], got dtype {arr.dtype}"
        )
    a = arr.astype(float)
    if a.shape != (5,):
        raise ActionError(
            f"action must have shape (5,) [d_alpha, d_beta, d_d, d_q_x, d_q_y], got {a.shape}"
        )
    if not np.isfinite(a).all():
        raise ActionError(f"action must be finite, got {a.tolist()}")
    return a
