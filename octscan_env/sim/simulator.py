"""The STRAS simulator: joints -> true probe pose with soft-tissue contact. No gymnasium here."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from octscan_env.config import EnvConfig, RobotConfig
from octscan_env.sim.actuation import Actuation, BacklashActuation, IdealActuation
from octscan_env.sim.kinematics import Kinematics, Vec3
from octscan_env.sim.oct import ContactState, contact_state, oct_gap
from octscan_env.sim.tissue import Cylinder, Plane, Surface, make_surface, signed_distances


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

    def with_changes(self, **changes: object) -> SimState:
        """Shallow copy with some fields replaced: :func:`dataclasses.replace` without its
        per-call field checks (a per-step operation of the model perceptions)."""
        new = object.__new__(SimState)
        new.__dict__.update(self.__dict__)
        for k in changes:
            if k not in new.__dict__:
                raise TypeError(f"SimState has no field {k!r}")
        new.__dict__.update(changes)
        return new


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

    def _depths(self, pts: list[Vec3], shift: Vec3 | None = None) -> list[float]:
        """Penetrations ``r - sd`` [mm] of the points (shifted by ``shift``): scalar on a plane."""
        r = self.true_kin.robot.sheath_radius
        surf = self.surface
        if isinstance(surf, Plane):
            m0, m1, m2 = surf.normal_xyz
            off = surf.offset
            if shift is None:
                return [r - (m0 * x + m1 * y + m2 * z - off) for x, y, z in pts]
            sx, sy, sz = shift
            return [r - (m0 * (x + sx) + m1 * (y + sy) + m2 * (z + sz) - off) for x, y, z in pts]
        if type(surf) is Cylinder:  # ~10 points: scalar math beats NumPy's per-call overhead
            sd = surf.signed_distance
            if shift is None:
                return [r - sd(p) for p in pts]
            sx, sy, sz = shift
            return [r - sd((x + sx, y + sy, z + sz)) for x, y, z in pts]
        arr = np.array(pts)  # (M, 3)
        if shift is not None:
            arr = arr + np.array(shift)
        return (r - signed_distances(surf, arr)).tolist()

    def _evaluate(self, q_cmd: np.ndarray) -> SimState:
        # mapping module: configuration -> joints (nominal J_c); the actuation gives the true ones
        x_cmd = self.kin.q_to_x_list(q_cmd)
        act = self.actuation
        if type(act) is IdealActuation:
            xt = x_cmd
        elif isinstance(act, BacklashActuation):
            xt = act.apply_floats(x_cmd)
        else:
            xt = act.apply(np.array(x_cmd)).tolist()
        tk = self.true_kin
        cx, cy, cz = tk.tendons_to_camera_xyz(xt[3], xt[4])  # eq (1) with the true J_c
        tip_ck, bend_ck, n = tk.pose_points(xt[0], xt[1], xt[2])
        tip_kin = (tip_ck[0] + cx, tip_ck[1] + cy, tip_ck[2] + cz)
        r = tk.robot.sheath_radius
        surf = self.surface
        pen = r - surf.signed_distance(tip_kin)  # type: ignore[arg-type]
        cc = self.cfg.contact
        plane = isinstance(surf, Plane)
        if plane:  # heights m . p of the centre line (M,) F_c0, tip last: no points needed
            hs = tk.centre_line_heights(
                xt[0], xt[1], xt[2], bend_ck, tip_ck, (cx, cy, cz), surf.normal_xyz
            )
            b_max = r - (min(hs[:-1]) - surf.offset)  # bending section, probe
            deepest: Vec3 = tip_kin  # not needed: the normal is the same everywhere
        else:
            # (M,) F_c0, tip last
            pts = tk.centre_line_points(xt[0], xt[1], xt[2], bend_ck, tip_ck, (cx, cy, cz))
            body = self._depths(pts[:-1])  # (M - 1,) bending section, probe
            b_max = max(body)
            deepest = pts[body.index(b_max)]  # the first deepest point (numpy's argmax)
        # the deepest point of the whole instrument meets the tissue (the tip, usually)
        whole = cc.whole_probe and b_max > pen
        deep, at = (b_max, deepest) if whole else (pen, tip_kin)
        commanded = max(0.0, pen, b_max)
        bend = (bend_ck[0] + cx, bend_ck[1] + cy, bend_ck[2] + cz)
        if deep > 0.0:
            # tissue and instrument share the penetration as springs in series
            delta = cc.kappa * deep
            m0, m1, m2 = surf.normal_xyz if plane else surf.normal_at(np.array(at)).tolist()
            k = deep - delta
            sh = (k * m0, k * m1, k * m2)
            tip = (tip_kin[0] + sh[0], tip_kin[1] + sh[1], tip_kin[2] + sh[2])
            bend = (bend[0] + sh[0], bend[1] + sh[1], bend[2] + sh[2])
            tip_ck = (tip_ck[0] + sh[0], tip_ck[1] + sh[1], tip_ck[2] + sh[2])
            if plane:  # the shift moves every height by m . sh
                m_sh = m0 * sh[0] + m1 * sh[1] + m2 * sh[2]
                shaft = max(0.0, r - (min(hs) + m_sh - surf.offset))
            else:
                shaft = max(0.0, max(self._depths(pts, sh)))
        else:
            delta, shaft = 0.0, max(0.0, b_max)
            tip = tip_kin
        oc = self.cfg.oct
        gap = oct_gap(surf, tip, n, r, oc.n_alines)  # type: ignore[arg-type]
        return SimState(  # positional, in field order: a third of the keyword call's cost
            q_cmd.copy(),  # q_cmd
            np.array([xt[0], xt[1], xt[2], cx, cy]),  # q_true
            np.array((cx, cy, cz)),  # camera
            np.array(tip),  # tip
            np.array(tip_ck),  # tip_ck
            np.array(bend),  # bend_end
            np.array(n),  # direction
            max(0.0, pen),  # penetration
            delta,  # indentation
            cc.k_tissue * delta,  # force
            gap,  # gap
            contact_state(gap, oc.range_mm, oc.contact_tol),  # contact
            shaft,  # shaft_penetration
            commanded,  # commanded_penetration
        )
