"""The paper's QP visual servo (Algorithm 1) as a policy with stable-baselines3's ``predict()``.

``ServoConfig.safety`` (default on) adds our safety layer (:mod:`baselines.safety`): a hard bound
on the indentation, exact for the play operator (a joint's realised step lies between 0 and its
commanded increment, so the commanded-but-unrealised play ``q_cmd - q`` never moves the probe by
itself), a hold on a missed detection (the image positions dead-reckoned from the joint estimate,
the bound unchanged: the OCT gap is still fresh) and the latency prediction;
``ServoConfig.paper()`` (or ``safety=False``) is the paper's servo exactly.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from baselines.qp import clip_box, make_solver
from baselines.safety import (
    DeadReckoning,
    IndentationEstimate,
    NormalFilter,
    contact_index,
    guarded_points,
    indentation_allowance,
    is_detected,
    observed_gap,
    predict_latency,
)
from baselines.servo_qp import ServoQP
from octscan_env.config import CameraConfig, EnvConfig, RobotConfig, from_dict, replace
from octscan_env.config.base import check_types
from octscan_env.envs.registration import ENV_IDS
from octscan_env.envs.task import gate_open
from octscan_env.errors import ConfigError, ObservationError
from octscan_env.sim.feasibility import TILT_FRACTION, TILT_GOAL
from octscan_env.sim.kinematics import Kinematics
from octscan_env.sim.oct import ContactState


@dataclass(frozen=True)
class ServoConfig:
    """Weights and parameters of eq (6) and Algorithm 1 (paper §V defaults)."""

    chi_o: float = 1.0  # orientation weight
    chi_i: float = 1.0  # image weight [1/px^2 scale]
    chi_d: float = 1.0  # depth weight
    chi_c: float = 1e-5  # camera displacement limitation
    chi_a: float = 1e-6  # regularisation
    horizon: float = 5.0  # N of the visibility constraint (eq 20)
    eta: tuple[float, float, float] = (2.0, 0.2, -0.1)  # [mm] eta for contact states I, II, III
    e_o_threshold: float = 0.1  # [-] e_o,t
    e_i_threshold: float = 7.9  # [px] e_i,t: the paper's 10 px (1.21 mm) at our camera's scale
    solver: str = "proxqp"  # "proxqp" | "daqp" | "quadprog"
    # ---- our safety layer (not in the paper); safety=False is the paper's servo exactly
    safety: bool = True  # master switch of the three below
    indentation_limit: bool = True  # hard QP bound on the worst-case step into the tissue
    hold_on_dropout: bool = True  # missed detection: image dead-reckoned from q (a "hold")
    predict_latency: bool = True  # predict the features over latency_steps (last increments)
    latency_steps: int = 0  # [steps] 0 or 1: sensing latency of the env (from_env sets it)
    delta_max: float = 3.0  # [mm] indentation limit of the env
    delta_margin: float = 1.0  # [mm] kept below delta_max (model errors, normal disturbance)
    range_mm: float = 3.0  # [mm] OCT perception range (state I: gap >= range)
    contact_tol: float = 0.0  # [mm] gap at or below which the OCT reports contact
    normal_filter: float = 0.03  # [-] weight of a new normal in its running mean (1: no filter)
    # the OCT gap cannot see an indentation (a B-scan): integrate the commanded motion in contact;
    # False when the gap estimate does see it (model sensing; from_env sets it)
    integrate_indentation: bool = True
    retreat_mm: float = 0.5  # [mm] nominal step out of a guarded point beyond its bound
    normal_sigmas: float = 2.0  # [-] spreads of the mean normal allowed for in the probe's tilt
    # the joints may realise any part of a step (tendon play): the indentation bound holds for
    # every subset of the joints (31 rows); False (an ideal robot, from_env): the step is
    # realised as commanded and one row per guarded point bounds it. The subsets on an ideal
    # robot froze a tip at its bound on a tilted plane, where sliding along the tissue needs a
    # joint that alone would move it in (OCTScan-v0, psi = 33 deg, seed 0: coverage 0.30)
    play: bool = True
    # on a curved wall the running mean of the normal (normal_filter) is carried along by the
    # normal's turn under the tip's estimated motion, -S dp (S the target's shape operator, the
    # scene prior of wall_curvature): a plain mean lags a normal turning along the path by
    # |S| dp (1 - w) / w, ~8 deg on a 191 mm wall at one sample a step, beyond the bound's
    # normal_sigmas spreads: the probe body entered the wall by 3.04 mm (OCTScan-v0, psi = 62
    # deg, the concave wall of docs/results/safety_sweep_concave_r191.json, seed 10005)
    normal_transport: bool = True
    # [mm] per step: an integrated indentation estimate (vision) that reaches its bound in contact
    # backs the probe out by this until the OCT sees a gap, which resets the estimate's drift
    # (else the estimate, an upper bound, can hold the probe at the bound for good); out of
    # contact, a point of the body at its bound steps out by it (its zero allowance can freeze
    # every joint that leads to the target); 0: off
    recover_mm: float = 0.2
    # tilt the probe (n'm < 0, tip toward the tissue) where its body lying flat would enter a
    # concave wall, by the rule of the feasibility sweep's poses (which accepts such scenes only
    # with that tilt); the target's curvature from the env of from_env (plan_source, task.shapes),
    # a servo without one keeps n'm = 0 (QPVisualServo.body_tilt)
    follow_tilt: bool = True
    # the indentation bound's body samples also sit deeper by the rise of a concave wall between
    # them and the tip (the same scene prior: the target's shape operator, wall_shape); the
    # planar bound alone let the rigid probe enter a 64 mm lumen wall by 3.06 mm while the tip,
    # the only point the OCT sees, stayed 0.4 mm off it (OCTScan-v0 random scene, seed 73099)
    wall_curvature: bool = True
    # with wall_curvature, a convex wall's S too: its body samples sit higher by the wall's fall
    # u'Su/2 (a cylinder falls away by R - sqrt(R^2 - u^2), more than that: still conservative);
    # the planar bound had a body sample 20 mm from the tip 1.5 mm "deeper" than it is on a
    # 130 mm wall, froze the approach at that sample's bound and left the tip 1.2 mm in the
    # tissue once the gate opened (OCTScan-v0 random scene, seed 77058: coverage 0.22)
    convex_curvature: bool = True
    # steer toward the feasibility sweep's pose of the current target (joint space, the env of
    # from_env: plan_source.feasibility.path_q) once the gate has stayed closed for stall_steps
    # steps, until it opens: the sweep certifies a joint path, and a servo that resolved its
    # redundancy otherwise (another alpha / camera split) can sit at a camera or insertion
    # limit for good; a servo without one never steers
    follow_plan: bool = True
    stall_steps: int = 100  # [steps] of a closed gate before follow_plan steers (normal: <= 45)
    # [mm] per step: stalled so (follow_plan steering) and in contact with a guarded point within
    # this of its bound, the probe steps out by this: that point's zero allowance can balance the
    # image task pushing in against the depth task pulling out for good, the plan's posture then
    # never moves it (recover_mm does not fire on a measured indentation, and its 0.2 mm only
    # lets the probe crawl); 0: off
    stall_retreat_mm: float = 0.5
    # in contact, the depth task asks to take out the estimated indentation (eta = min(eta_III,
    # -indentation)): the paper's eta_III = -0.1 mm let the image task hold the tip ~1 mm in the
    # tissue on the backlash robot, more than coverage's 1 mm tolerance (OCTScanBacklash-v0 random
    # scene, seed 86061: 10 samples passed 1.1 mm in, coverage 0.76). QP servo, gated, 100
    # random scenes per block (docs/results/scene_sweep*.json), median coverage off -> on:
    # OCTScanBacklash-v0 10000 0.986 -> 0.992, 73000 0.979 -> 0.980, 77000 0.972 -> 0.981, 78000
    # 0.979 -> 0.986, 79000 0.983 -> 0.982, 86000 0.979 -> 0.985, 89000 0.985 -> 0.988 (the mean
    # up 0.007-0.044 in each); OCTScanBacklashVision-v0 10000 0.981 -> 0.993, 89000 0.982 -> 0.988.
    # Under sensing latency the indentation taken out is the one predicted after the last step.
    contact_retract: bool = True

    # documented interval of every number (element-wise for tuples), checked by check_types
    RANGES: ClassVar[dict[str, str]] = {
        "chi_o": "(0, 1e12]",
        "chi_i": "(0, 1e12]",
        "chi_d": "(0, 1e12]",
        "chi_c": "(0, 1e12]",
        "chi_a": "(0, 1e12]",
        "horizon": "[1, 1e6] steps",
        "eta": "[-100, 100] mm",
        "e_o_threshold": "(0, 1]",
        "e_i_threshold": "(0, 1e4] px",
        "latency_steps": "[0, 1] steps",
        "delta_max": "(0, 100] mm",
        "delta_margin": "[0, 100] mm",
        "range_mm": "(0, 100] mm",
        "contact_tol": "[0, 100] mm",
        "normal_filter": "(0, 1]",
        "retreat_mm": "[0, 100] mm",
        "normal_sigmas": "[0, 100]",
        "recover_mm": "[0, 100] mm",
        "stall_steps": "[1, 1000000] steps",
        "stall_retreat_mm": "[0, 100] mm",
    }

    @classmethod
    def paper(cls, **kwargs: Any) -> ServoConfig:
        """The paper's servo (Algorithm 1, eqs 6-20), without our safety layer."""
        return cls(**{"safety": False, **kwargs})

    def __post_init__(self) -> None:
        check_types(self)  # types (finite reals, bools, the eta triple) and RANGES
        if min(self.chi_o, self.chi_i, self.chi_d) <= 0:
            raise ConfigError("chi_o, chi_i and chi_d must be > 0")
        if not (0 < self.chi_a < self.chi_c):
            raise ConfigError(
                f"the paper requires 0 < chi_a < chi_c (got chi_a={self.chi_a}, chi_c={self.chi_c})"
            )
        if self.horizon < 1:
            raise ConfigError(f"horizon N must be >= 1, got {self.horizon}")
        if self.latency_steps not in (0, 1):
            raise ConfigError(f"latency_steps must be 0 or 1, got {self.latency_steps}")
        if not (0 < self.normal_filter <= 1):
            raise ConfigError(f"normal_filter must be in (0, 1], got {self.normal_filter}")
        if not (0 <= self.recover_mm <= self.retreat_mm):
            raise ConfigError(
                f"need 0 <= recover_mm <= retreat_mm, got {self.recover_mm}, {self.retreat_mm}"
            )
        if not (0 <= self.delta_margin < self.delta_max):
            raise ConfigError(
                f"need 0 <= delta_margin < delta_max, got {self.delta_margin}, {self.delta_max}"
            )


# what the servo reads of an observation, and the trailing shape of each key
SERVO_KEYS: dict[str, tuple[int, ...]] = {
    "q": (5,),
    "q_cmd": (5,),
    "prev_action": (5,),
    "normal": (3,),
    "contact": (3,),
    "oct_gap": (1,),
    "probe_px": (2,),
    "tip_px": (2,),
    "target_px": (2,),
}


def check_observation(observation: Any, keys: dict[str, tuple[int, ...]] = SERVO_KEYS) -> None:
    """Raise :class:`ObservationError` unless ``observation`` is a mapping with every key of
    ``keys`` of that trailing shape, all with the same leading (batch) shape."""
    if not isinstance(observation, Mapping):
        raise ObservationError(
            f"the servo takes the env's Dict observation (a mapping of arrays), got "
            f"{type(observation).__name__}; do not flatten it (e.g. FlattenObservation)"
        )
    missing = [k for k in keys if k not in observation]
    if missing:
        raise ObservationError(
            f"observation lacks {missing}; the servo needs {list(keys)} (pass the unwrapped "
            "Dict observation of an OCTScan env)"
        )
    lead: tuple[int, ...] | None = None
    for k, shape in keys.items():
        a = np.asarray(observation[k])
        if a.ndim not in (len(shape), len(shape) + 1) or a.shape[a.ndim - len(shape) :] != shape:
            raise ObservationError(
                f"observation[{k!r}] must have shape {shape} (or {('N', *shape)} batched), got "
                f"{a.shape}"
            )
        here = a.shape[: a.ndim - len(shape)]
        if lead is not None and here != lead:
            raise ObservationError(
                f"observation keys disagree on the batch shape: {k!r} has {here}, others {lead}"
            )
        lead = here


def check_finite(observation: Any, keys: Any = SERVO_KEYS) -> None:
    """Raise :class:`ObservationError` naming the first of ``keys`` whose values are not all
    finite (called on the failure paths: a NaN makes the QP fail or the kinematics raise)."""
    for k in keys:
        if k not in observation:
            continue
        try:
            finite = bool(np.all(np.isfinite(np.asarray(observation[k], dtype=float))))
        except (TypeError, ValueError):
            raise ObservationError(
                f"observation[{k!r}] must hold real numbers, got {observation[k]!r}"
            ) from None
        if not finite:
            raise ObservationError(
                f"observation[{k!r}] has non-finite values ({np.asarray(observation[k]).tolist()});"
                " pass the env's observation unchanged (a NaN or inf there is not a state)"
            )


def octscan_base(env: Any, who: str, error: type[Exception] = ConfigError, hint: str = "") -> Any:
    """``env.unwrapped`` when it is an OCTScan env (single or batched: it has an
    :class:`EnvConfig` ``cfg``), else ``error`` saying that ``who`` needs one (and ``hint``)."""
    base = env.unwrapped if hasattr(env, "unwrapped") else env
    if not isinstance(getattr(base, "cfg", None), EnvConfig):
        spec = getattr(base, "spec", None) or getattr(env, "spec", None)
        name = type(base).__name__ + (f" ({spec.id})" if spec is not None else "")
        raise error(
            f"{who} needs an OCTScan env (gym.make or gym.make_vec of one of "
            f"{', '.join(ENV_IDS)}), got {name}{hint}"
        )
    return base


def servo_config(config: Any, overrides: Mapping[str, Any] | None = None) -> ServoConfig:
    """A :class:`ServoConfig` from ``config`` (None, a ServoConfig or a mapping of its fields)
    with ``overrides`` applied; unknown names are a :class:`ConfigError` listing the valid ones."""
    if config is None:
        cfg = ServoConfig()
    elif isinstance(config, ServoConfig):
        cfg = config
    elif isinstance(config, Mapping):
        cfg = from_dict(ServoConfig, config)
    else:
        raise ConfigError(
            f"config must be a ServoConfig or a mapping of its fields, got {type(config).__name__}"
        )
    if overrides:  # unknown names refused, YAML lists made tuples, as in from_dict
        cfg = replace(cfg, **overrides)
    return cfg


class QPVisualServo:
    """Computes ``dq`` from an ``OCTScan`` observation by solving the QP of eqs 6-20.

    One solver object per policy, warm-started; when the visibility constraint is infeasible it is
    relaxed to the current image position (reported in :attr:`last_info`), never raised.
    """

    def __init__(
        self,
        robot: RobotConfig,
        camera: CameraConfig,
        config: ServoConfig | None = None,
        **overrides: Any,
    ) -> None:
        if not isinstance(robot, RobotConfig) or not isinstance(camera, CameraConfig):
            raise ConfigError(
                f"QPVisualServo(robot, camera) takes a RobotConfig and a CameraConfig, got "
                f"{type(robot).__name__} and {type(camera).__name__}; for an OCTScan env use "
                "QPVisualServo.from_env(env)"
            )
        cfg = servo_config(config, overrides)
        self.config = cfg
        self.kin = Kinematics(robot, camera)
        self.rect = camera.visibility_rect
        self.q_min = np.asarray(robot.q_min, dtype=float)
        self.q_max = np.asarray(robot.q_max, dtype=float)
        self.dq_max = np.asarray(robot.dq_max, dtype=float)
        self._dq_max = self.dq_max.tolist()
        self.solver = make_solver(cfg.solver)
        self.fallback = make_solver(_FALLBACK_SOLVER)  # safety layer only
        self.mode = "positioning"
        self.last_info: dict[str, Any] = {}
        self.indentation = IndentationEstimate(cfg.integrate_indentation)
        self.normal = NormalFilter(cfg.normal_filter)
        self._prev_tip: np.ndarray | None = None  # (3,) [mm] for the normal's transport
        self.reckoning = DeadReckoning(self.kin)
        self._recovering = False  # backing out of a drifted indentation estimate (recover_mm)
        self._closed = 0  # [steps] the gate has stayed closed (follow_plan)
        self.qp = ServoQP(self.kin, cfg, self.rect, (self.q_min, self.q_max, self.dq_max))
        # the env whose task gives the shape operator of each target (follow_tilt), or None
        self.plan_source: Any = None

    @classmethod
    def from_env(cls, env: Any, config: ServoConfig | None = None, **overrides: Any) -> Any:
        """Servo with the nominal robot/camera model and eta of an env (wrapped or not).

        Given a batched env (``gymnasium.vector.VectorEnv`` with a ``cfg``, e.g.
        ``OCTScanVectorEnv``) it returns a :class:`baselines.batched_servo.BatchedQPServo`
        (``batch_solver="proxqp"`` or ``"active_set"`` in ``overrides``): the paper's servo
        (``safety=False``), as the batched servo has no safety layer yet.
        """
        import gymnasium as gym

        base = octscan_base(
            env,
            "QPVisualServo.from_env",
            hint="; for another robot build the servo from its RobotConfig and CameraConfig",
        )
        ec = base.cfg
        cfg = (
            servo_config(config)
            if config is not None
            else ServoConfig(
                eta=tuple(ec.oct.eta),
                e_o_threshold=ec.task.e_o_threshold,
                e_i_threshold=ec.task.e_i_threshold,
                latency_steps=ec.backlash.sensing_latency,
                delta_max=ec.contact.delta_max,
                range_mm=ec.oct.range_mm,
                contact_tol=ec.oct.contact_tol,
                integrate_indentation=ec.sensing != "model",
                play=ec.robot_model != "ideal",
                # the running mean is for the cone disturbance of the normal (psi); without it the
                # normal is exact (model) or within 0.05 deg (the board, vision) and a mean would only
                # lag it: along a curved path, and after board re-fits (stalled gates, measured)
                normal_filter=ServoConfig.normal_filter if ec.perception.psi_deg > 0 else 1.0,
            )
        )
        if isinstance(base, gym.vector.VectorEnv):
            from baselines.batched_servo import BatchedQPServo

            solver = overrides.pop("batch_solver", "proxqp")
            if config is None:  # no batched safety layer yet: the paper's servo
                cfg = dataclasses.replace(cfg, safety=False)
            cfg = servo_config(cfg, overrides)
            return BatchedQPServo(
                base.num_envs, base.cfg.robot, base.cfg.camera, cfg, solver=solver
            )
        if "batch_solver" in overrides:
            raise ConfigError("batch_solver is for a batched env (gym.make_vec); use solver=...")
        servo = cls(base.cfg.robot, base.cfg.camera, cfg, **overrides)
        servo.plan_source = base  # its current scene's task.shapes (follow_tilt)
        return servo

    def wall_shape(self, obs: dict[str, np.ndarray], convex: bool = False) -> np.ndarray | None:
        """The shape operator S (3, 3) of the current target where the wall there is concave
        (``PathTask.shapes`` of the env of :meth:`from_env`, a scene prior), else None: on a
        plane or a convex wall the body lies no deeper than the planar bound says. ``convex``:
        also a convex wall's S (the body then lies higher than the planar bound says)."""
        task = getattr(self.plan_source, "task", None)  # the env's current scene
        if task is None or "progress" not in obs:
            return None
        if convex:
            if not getattr(task, "any_curved", False):
                return None
            return task.shapes[_target_index(obs, len(task.shapes))]
        if not getattr(task, "any_concave", False):
            return None
        concave = task.concave  # (N,) PathTask.concave
        i = _target_index(obs, len(concave))
        return task.shapes[i] if concave[i] else None

    def body_tilt(self, obs: dict[str, np.ndarray]) -> float:
        """[-] target n'm of the orientation objective (follow_tilt): 0, or the least tilt (tip
        toward the tissue, n'm < 0, at most ``TILT_FRACTION e_o,t``) that keeps the instrument
        body within ``TILT_GOAL`` of a curved wall, the rule of the feasibility sweep's poses.

        The tissue model is local: the target's normal (observed) and shape operator ``S``
        (``PathTask.shapes`` of the env of :meth:`from_env`: 0 on a plane, so nothing changes
        there), the tip touching it; a body sample ``w`` from the tip sits ``u'Su/2 - m'w``
        deeper than the tip (``u`` its tangent offset). One fixed-point step per control step:
        the tilt moves by the deepest excess over its distance to the tip (the probe pivoting
        about the tip). A probe tilted more than that and past the gate's ``e_o,t``, the gate
        closed for ``PARALLEL_AFTER_STEPS``, gets 0."""
        S = self.wall_shape(obs)
        if S is None:  # a plane, a convex wall: the body lies no deeper than the tip, n'm = 0
            return 0.0
        q = np.asarray(obs["q"], dtype=float)
        m = np.asarray(obs["normal"], dtype=float)
        m = m / np.linalg.norm(m)
        pose = self.kin.instrument_pose(q[:3])
        w = self.kin.centre_line(q[:3], pose)[2:-1] - pose.tip  # (K, 3) bending section, probe
        z = w @ m  # (K,) [mm] height above the tip along m
        u = w - np.outer(z, m)  # (K, 3) tangent offsets
        depth = 0.5 * np.einsum("ij,jk,ik->i", u, S, u) - z  # (K,) [mm] deeper than the tip
        step = float(np.max((depth - TILT_GOAL) / np.linalg.norm(w, axis=1)))
        return self._tilt_target(float(pose.direction @ m), step)

    def _tilt_target(self, nm: float, step: float) -> float:
        """[-] the tilt target from the probe's n'm and the rule's step (:meth:`body_tilt`)."""
        e_o = self.config.e_o_threshold
        tilt = min(0.0, max(-TILT_FRACTION * e_o, nm - step))
        if nm < tilt and nm <= -e_o and self._closed >= PARALLEL_AFTER_STEPS:
            # tilted past both the rule's need (the body is lifted enough) and the gate's
            # |n'm| < e_o,t: the gate decides, and parallel is its target (a target n'm < 0 let
            # the other objectives hold a probe at its insertion limit at n'm = -0.10..-0.11 for
            # good, where the sweep's pose has -0.0999: OCTScan-v0 random scene, seed 78096)
            return 0.0
        return tilt

    def plan_pose(self, obs: dict[str, np.ndarray]) -> list[float] | None:
        """(5,) the feasibility sweep's pose of the current target (``follow_plan``) once the
        gate has stayed closed for ``stall_steps`` steps, else None (also without a plan: a
        servo not built from an env)."""
        if not self._stalled() or "progress" not in obs:
            return None
        path_q = getattr(getattr(self.plan_source, "feasibility", None), "path_q", None)
        if path_q is None or not len(path_q):
            return None
        pose = np.asarray(path_q[_target_index(obs, len(path_q))], dtype=float).tolist()
        q = obs.get("q")
        if q is not None:  # the sweep's pose in the joint form nearest the servo's
            pose[0], pose[1] = self._nearest_bending(pose[0], pose[1], float(q[0]), float(q[1]))
        return pose

    def _stalled(self) -> bool:
        """The gate has stayed closed for ``stall_steps`` steps (``follow_plan`` on)."""
        return self.config.follow_plan and self._closed >= self.config.stall_steps

    def _nearest_bending(
        self, alpha: float, beta: float, alpha_now: float, beta_now: float
    ) -> tuple[float, float]:
        """Of the joint pairs that bend the section alike, ``(alpha + k pi, (-1)^k beta)`` within
        the joint limits, the one nearest ``(alpha_now, beta_now)`` [rad]. The bending is
        ``f(beta) (cos alpha, sin alpha)`` sideways and ``g(beta)`` along the axis with f odd and g
        even, so all of them give the sweep's pose: a servo that reached the mirrored branch
        (beta of the other sign) is steered along it, not across the straight section."""
        lo, hi = self.q_min[:2].tolist(), self.q_max[:2].tolist()
        best, best_d = (alpha, beta), math.inf
        for k in range(-4, 5):
            a, b = alpha + k * math.pi, beta if k % 2 == 0 else -beta
            if lo[0] <= a <= hi[0] and lo[1] <= b <= hi[1]:
                d = (a - alpha_now) ** 2 + (b - beta_now) ** 2
                if d < best_d:
                    best, best_d = (a, b), d
        return best

    def reset(self) -> None:
        """New episode: a fresh solver, so no warm start carries over and an episode's actions do
        not depend on the episodes run before it (seeded evaluations are order-independent)."""
        self.solver = make_solver(self.config.solver)
        self.fallback = make_solver(_FALLBACK_SOLVER)
        self.mode = "positioning"
        self.last_info = {}
        self.indentation.reset()
        self.normal.reset()
        self._prev_tip = None
        self.reckoning.reset()
        self._recovering = False
        self._closed = 0
        self.qp.posture = None

    # ------------------------------------------------------------------ SB3 protocol
    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Action for one observation, or a batch (leading dimension) from a vector env."""
        try:
            q = np.asarray(observation["q"])
            if q.ndim == 1:
                if episode_start is not None and np.any(episode_start):
                    self.reset()  # SB3's protocol: a new episode starts here
                dq = self.increment(observation)
                if self.last_info["solver_failed"]:  # a NaN or inf input fails the QP
                    check_finite(observation)
                return np.array(dq, dtype=np.float32), state
            if episode_start is not None and np.any(episode_start) and q.shape[0] == 1:
                self.reset()
            acts = []
            for i in range(q.shape[0]):
                acts.append(self.compute({k: np.asarray(v)[i] for k, v in observation.items()}))
                if self.last_info["solver_failed"]:
                    check_finite(observation)
        except (KeyError, IndexError, TypeError, ValueError, ZeroDivisionError, OverflowError):
            check_observation(observation)  # a clear message when the input is the cause
            check_finite(observation)
            raise
        if not acts:
            raise ObservationError("the servo got a batch of 0 observations")
        return np.stack(acts).astype(np.float32), state

    # ------------------------------------------------------------------ the QP
    def build_problem(
        self,
        obs: dict[str, np.ndarray],
        relax_visibility: bool = False,
        guard: Guard | None = None,
    ) -> tuple[Any, dict[str, float]]:
        """Assemble the QP of eq (6) for one observation; also returns the estimated errors.

        ``guard`` (our safety layer, None for the paper's servo) caps the depth objective's eta
        by the room left below the limit and adds :func:`~baselines.qp.indentation_constraint`.
        Bit-identical to assembling the functions of :mod:`baselines.qp` (:class:`ServoQP`).
        """
        return self.qp.build(obs, relax_visibility, guard)

    def guard(self, obs: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], Guard]:
        """Our safety layer's inputs: the (filtered, latency-predicted) observation and the
        :class:`Guard` (bounds at the tip and along the instrument's centre line)."""
        c = self.config
        raw = dict(obs)
        m = self.normal.update(np.asarray(obs["normal"], dtype=float), self._normal_shift(obs))
        raw["normal"] = m
        hold = c.hold_on_dropout and not is_detected(raw)
        if c.hold_on_dropout:
            raw = self.reckoning.update(raw)
        obs = raw
        if c.predict_latency and c.latency_steps == 1:
            obs = predict_latency(raw, self.kin, c.range_mm, c.contact_tol)
        q_raw = np.asarray(raw["q"], dtype=float)
        # on a concave wall the body samples also sit deeper by the wall's rise (wall_shape)
        shape = self.wall_shape(raw, c.convex_curvature) if c.wall_curvature else None
        rows, below, dist, tip = guarded_points(self.kin, q_raw, m, shape=shape)  # tip first
        if not c.indentation_limit:
            return obs, Guard(hold, None, np.array(rows))  # (P, 5) rates of the distance
        state = contact_index(np.asarray(raw["contact"]).tolist())
        m0, m1, m2 = m.tolist()
        depth = -(m0 * tip[0] + m1 * tip[1] + m2 * tip[2])  # [mm] tip along -m, from q
        gap, bound = observed_gap(raw, c.range_mm)
        ind = self.indentation.update(gap, state, depth, bound)
        lim = c.delta_max - c.delta_margin
        ks = c.normal_sigmas * self.normal.spread
        # every sample may sit deeper than the tip (planar tissue), plus k spreads of m
        left = [lim - ((ind + b) + ks * d) for b, d in zip(below, dist, strict=True)]
        prev = None
        if c.latency_steps == 1:  # the last increment may be realised but not yet seen
            prev = np.asarray(raw["prev_action"], dtype=float).tolist()
        a, allowance, room = indentation_allowance(rows, left, prev, self._dq_max)
        if not (c.integrate_indentation and c.recover_mm > 0) or state != _CONTACT:
            self._recovering = False  # (a gap seen out of contact resets the estimate)
        elif float(room.min()) < AT_BOUND_MM:
            self._recovering = True
        retreat = c.recover_mm if self._recovering else 0.0
        if self._stalled() and state == _CONTACT and float(room.min()) < c.stall_retreat_mm:
            retreat = max(retreat, c.stall_retreat_mm)  # stalled at the bound (stall_retreat_mm)
        if state != _CONTACT and len(room) > 1:
            j = int(room.argmin())
            if j > 0 and float(room[j]) < AT_BOUND_MM:
                # out of contact, a point of the body at its bound: its zero allowance freezes
                # every joint that alone would move it in (the worst case under play), which can
                # leave no motion toward the target for good; stepping it out gives the next
                # step room (where the tip has to go down past it)
                retreat = c.recover_mm
        retract = 0.0  # contact_retract: the indentation to take out
        if c.contact_retract and c.predict_latency and c.latency_steps == 1:
            # the last increment may be realised: the predicted observation's (model sensing only)
            if contact_index(np.asarray(obs["contact"]).tolist()) == _CONTACT:
                retract = max(-observed_gap(obs, c.range_mm)[0], 0.0)
        elif c.contact_retract and state == _CONTACT:
            retract = max(ind, 0.0)
        return obs, Guard(hold, allowance, a, room=room, retreat=retreat, retract=retract)

    def _normal_shift(self, obs: dict[str, np.ndarray]) -> np.ndarray | None:
        """The true normal's predicted change since the last step, ``-S dp`` (3,) (``dp`` the
        tip's estimated motion in F_c0, S the current target's shape operator), or None: not a
        curved wall, no filter to carry (``normal_filter`` 1), or ``normal_transport`` off."""
        c = self.config
        if not (c.normal_transport and c.wall_curvature and self.normal.weight < 1.0):
            return None
        S = self.wall_shape(obs, convex=True)
        if S is None:
            return None
        tip = self.kin.tip_c0(np.asarray(obs["q"], dtype=float))  # (3,) [mm] F_c0
        prev, self._prev_tip = self._prev_tip, tip
        return None if prev is None else -(S @ (tip - prev))

    def solve(
        self, obs: dict[str, np.ndarray], relax: bool, guard: Guard | None
    ) -> tuple[Any, dict[str, float], Any]:
        """One QP solve; with an indentation bound, by cutting planes: the rows of the joint
        subsets that move inward in the solution are added until the worst case is within the
        allowance (usually none: the bound is rarely active), then all 31 rows. Without play
        (``ServoConfig.play``) the step is realised as commanded: one row per guarded point."""
        if guard is None or guard.allowance is None:
            problem, est = self.qp.build(obs, relax, guard)  # build_problem
            return problem, est, self.solver.solve(problem)
        if not self.config.play:
            return self._solve_rows(obs, relax, guard, _ALL_JOINTS)
        cuts = np.zeros((0, 5))
        for _ in range(_MAX_CUTS):
            problem, est = self.build_problem(obs, relax, guard.with_cuts(cuts))
            result = self.solver.solve(problem)
            if result.x is None:
                break
            inward = -guard.a * np.array(clip_box(result.x, problem.box))  # (P, 5)
            excess = np.maximum(inward, 0.0).sum(axis=1) - guard.allowance  # (P,)
            if excess.max() <= 1e-7:
                return problem, est, result
            cuts = np.vstack([cuts, (inward[int(np.argmax(excess))] > 0).astype(float)])
        return self._solve_rows(obs, relax, guard, None)

    def _solve_rows(
        self, obs: dict[str, np.ndarray], relax: bool, guard: Guard, rows: np.ndarray | None
    ) -> tuple[Any, dict[str, float], Any]:
        """One solve with these joint-subset ``rows`` of the bound (None: all 31)."""
        problem, est = self.build_problem(obs, relax, guard.with_cuts(rows))
        result = self.solver.solve(problem)
        if result.x is None:  # the bound's rows can be degenerate (zero allowance, a joint at
            result = self.fallback.solve(problem)  # its limit): the active-set solver takes them
        return problem, est, result

    def compute(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Solve the QP; fall back to a relaxed visibility constraint, then to no motion."""
        return np.array(self.increment(obs))  # (5,)

    def increment(self, obs: dict[str, np.ndarray]) -> list[float]:
        """:meth:`compute` as a list of floats."""
        guard = None
        if self.config.safety:
            if self.config.follow_tilt:
                self.qp.tilt = self.body_tilt(obs)
            if self.config.follow_plan:
                self.qp.posture = self.plan_pose(obs)
            obs, guard = self.guard(obs)
        problem, est, result = self.solve(obs, False, guard)
        relaxed = False
        if result.x is None:
            relaxed = True
            problem, est, result = self.solve(obs, True, guard)
        failed = result.x is None
        dq = [0.0] * 5 if failed else clip_box(result.x, problem.box)
        c = self.config
        self.mode = (
            "tracking"
            if gate_open(est["e_o"], est["e_i"], est["contact"], c.e_o_threshold, c.e_i_threshold)
            else "positioning"
        )
        self._closed = self._closed + 1 if self.mode == "positioning" else 0
        self.last_info = {
            **est,
            "visibility_relaxed": relaxed,
            "solver_failed": failed,
            "mode": self.mode,
            "follow_plan": self.qp.posture is not None,
        }
        if guard is not None:
            self.last_info.update(
                hold=guard.hold,
                allowance_mm=None if guard.allowance is None else guard.allowance.tolist(),
                indentation_est=self.indentation.value,
            )
        return dq


def _target_index(obs: dict[str, np.ndarray], n: int) -> int:
    """Index of the current target among the path's ``n`` samples, from the observation's
    ``progress`` (index / (n - 1), 1 once finished)."""
    i = round(float(np.asarray(obs["progress"]).item(0)) * max(1, n - 1))
    return min(max(i, 0), n - 1)


@dataclass(frozen=True)
class Guard:
    """Inputs of our safety layer for one step."""

    hold: bool  # missed detection: image positions dead-reckoned
    allowance: np.ndarray | None  # (P,) [mm] worst-case inward motion allowed (None: no bound)
    a: np.ndarray  # (P, 5) m' J: rate of the distance to the tissue per joint, P guarded points
    cuts: np.ndarray | None = None  # (k, 5) 0/1 joint subsets of the bound's rows; None: all 31
    room: np.ndarray | None = None  # (P,) [mm] allowance before clipping at 0 (< 0: excess)
    retreat: float = 0.0  # [mm] forced step out of the deepest point (recover_mm), 0: none
    retract: float = 0.0  # [mm] in contact: the depth task's eta at most -retract (contact_retract)

    def with_cuts(self, cuts: np.ndarray | None) -> Guard:
        """The same guard with other rows of the bound (``dataclasses.replace``, faster)."""
        return Guard(self.hold, self.allowance, self.a, cuts, self.room, self.retreat, self.retract)


AT_BOUND_MM = 0.02  # [mm] a guarded point this close to its bound is at it (recover_mm)
# [steps] of a closed gate after which a probe tilted past the tilt rule's need and past the
# gate aims parallel (QPVisualServo._tilt_target), before follow_plan's stall_steps: not in a
# brief swing past e_o,t (on at once, it changed 46 of 540 backlash sweep episodes, 28 for the
# worse; after 20 steps 1 of 30 on the concave walls)
PARALLEL_AFTER_STEPS = 20
_CONTACT = int(ContactState.CONTACT)  # state III
_FALLBACK_SOLVER = "daqp"  # active set: exact on the degenerate rows of the indentation bound
_MAX_CUTS = 6  # cutting-plane rounds before all 31 rows of the indentation bound are used
_ALL_JOINTS = np.ones((1, 5))  # the bound's one row without play: every joint moves as commanded
