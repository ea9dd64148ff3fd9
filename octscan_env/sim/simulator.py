"""The STRAS simulator: joints -> true probe pose with soft-tissue contact. No gymnasium here."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from octscan_env.config import EnvConfig, RobotConfig
from octscan_env.sim.actuation import Actuation, IdealActuation
from octscan_env.sim.kinematics import Kinematics
from octscan_env.sim.oct import ContactState, contact_state, oct_gap
from octscan_env.sim.tissue import Surface, make_surface, signed_distances


@dataclass
class SimState:
    """True state after a step (F_c0 unless noted)."""

    q_cmd: np.ndarray  # (5,) commanded configuration
    q_true: np.ndarray  # (5,) true configuration (after actuation)
    camera: np.ndarray  # (3,) [mm] camera translation t_ck in F_c0
    tip: np.ndarray  # (3,) [mm] true OCT point (after tissue contact)
    tip_ck: np.ndarray  # (3,) [mm] true OCT point in F_ck
    bend_end: np.ndarray  # (3,) [mm] first marker
    direction: np.ndarray  # (3,) unit probe direction n
    penetration: float  # [mm] how deep the kinematic probe tip would sit inside the tissue
    indentation: float  # [mm] tissue indentation delta at the deepest point of the instrument
    force: float  # [N] contact force k_tissue * delta
    gap: float  # [mm] d_OCT (negative when indenting)
    contact: ContactState
    # [mm] deepest tissue penetration of the whole instrument (bending section + rigid probe,
    # sheath radius included) after the contact deflection
    shaft_penetration: float = 0.0
    # [mm] deepest penetration of the commanded (undeflected) instrument: what the command asks,
    # before the contact model absorbs it
    commanded_penetration: float = 0.0


class STRASSimulator:
    """Composes kinematics (true and nominal), actuation, tissue and OCT geometry."""

    def __init__(
        self,
        cfg: EnvConfig,
        true_robot: RobotConfig | None = None,
        actuation: Actuation | None = None,
    ) -> None:
        self.cfg = cfg
        self.kin = Kinematics(cfg.robot, cfg.camera)  # nominal model (what controllers know)
        self.true_kin = Kinematics(true_robot or cfg.robot, cfg.camera)  # what the robot really is
        self.surface: Surface = make_surface(cfg.surface)
        self.actuation: Actuation = actuation or IdealActuation()
        self.q_cmd = np.zeros(5)
        self.state: SimState | None = None

    def set_model(
        self, true_robot: RobotConfig | None = None, actuation: Actuation | None = None
    ) -> None:
        """Swap the true robot model / actuation (per-episode randomisation)."""
        if true_robot is not None and true_robot is not self.true_kin.robot:
            self.true_kin = Kinematics(true_robot, self.cfg.camera)
        if actuation is not None:
            self.actuation = actuation

    def reset(self, q0: np.ndarray, rng: np.random.Generator) -> SimState:
        self.q_cmd = np.array(q0, dtype=float)
        self.actuation.reset(self.kin.q_to_x(self.q_cmd), rng)
        self.state = self._evaluate(self.q_cmd)
        return self.state

    def step(self, dq: np.ndarray) -> SimState:
        """Apply a configuration increment (already within the limits) and simulate."""
        self.q_cmd = self.q_cmd + dq
        self.state = self._evaluate(self.q_cmd)
        return self.state

    def _evaluate(self, q_cmd: np.ndarray) -> SimState:
        x_cmd = self.kin.q_to_x(q_cmd)  # mapping module: configuration -> joints (nominal J_c)
        x_true = self.actuation.apply(x_cmd)
        camera = self.true_kin.J_c @ x_true[3:5]  # (3,) eq (1) with the true J_c
        q_true = np.array([x_true[0], x_true[1], x_true[2], camera[0], camera[1]])
        pose = self.true_kin.instrument_pose(x_true[:3])
        tip_kin = pose.tip + camera
        r = self.true_kin.robot.sheath_radius
        sd = self.surface.signed_distance(tip_kin)
        pen = r - sd
        cc = self.cfg.contact
        pts = self.true_kin.centre_line(x_true[:3], pose) + camera  # (M, 3) F_c0, tip last
        body = r - signed_distances(self.surface, pts[:-1])  # (M - 1,) bending section, probe
        j = int(np.argmax(body))
        # the deepest point of the whole instrument meets the tissue (the tip, usually)
        whole = cc.whole_probe and body[j] > pen
        deep, at = (float(body[j]), pts[j]) if whole else (pen, tip_kin)
        commanded = max(0.0, pen, float(body[j]))
        if deep > 0.0:
            # tissue and instrument share the penetration as springs in series
            delta = cc.kappa * deep
            shift = (deep - delta) * self.surface.normal_at(at)
            tip = tip_kin + shift
            bend_end = pose.bend_end + camera + shift
            tip_ck = pose.tip + shift
            shaft = max(0.0, float(np.max(r - signed_distances(self.surface, pts + shift))))
        else:
            delta, shaft = 0.0, max(0.0, float(body[j]))
            tip, bend_end, tip_ck = tip_kin, pose.bend_end + camera, pose.tip
        pen = max(0.0, pen)
        gap = oct_gap(self.surface, tip, pose.direction, r, self.cfg.oct.n_alines)
        state = contact_state(gap, self.cfg.oct.range_mm, self.cfg.oct.contact_tol)
        return SimState(
            q_cmd=q_cmd.copy(),
            q_true=q_true,
            camera=camera,
            tip=tip,
            tip_ck=tip_ck,
            bend_end=bend_end,
            direction=pose.direction,
            penetration=pen,
            indentation=delta,
            force=cc.k_tissue * delta,
            gap=gap,
            contact=state,
            shaft_penetration=shaft,
            commanded_penetration=commanded,
        )
