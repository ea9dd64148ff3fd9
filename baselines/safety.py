"""Our additions to the paper's servo: indentation estimate, image dead reckoning through a missed
detection, latency prediction, probe rates and the normal filter.

All of it reads only the observation (``oct_gap``, ``contact``, ``detected``, ``prev_action``,
``q``, ``probe_px``, ``tip_px``) and the nominal model; nothing of the simulator.
"""

from __future__ import annotations

import math

import numpy as np

from octscan_env.errors import ObservationError
from octscan_env.sim.kinematics import Kinematics, bend_functions
from octscan_env.sim.oct import ContactState, contact_state

GAP_CAP = 10.0  # [mm] the observation's bound on oct_gap (octscan_env.envs.observation)


def observed_gap(obs: dict[str, np.ndarray], range_mm: float) -> tuple[float, bool]:
    """The OCT gap [mm] of the observation, and whether it is only a lower bound.

    State I (nothing within the range) or a capped reading: the gap is at least ``range_mm``
    (a lower bound); absent out of state I: 0 (contact assumed).
    """
    none = contact_index(np.asarray(obs["contact"]).tolist()) == _NONE
    if "oct_gap" in obs:
        gap = float(np.asarray(obs["oct_gap"]).item(0))
        if not math.isfinite(gap):  # the env caps a missing reading at GAP_CAP, never NaN
            raise ObservationError(
                f"observation['oct_gap'] must be finite (the env reads {GAP_CAP} mm when it sees "
                f"no tissue), got {gap}; pass the env's observation unchanged"
            )
        if gap < GAP_CAP - 1e-6:
            if none and gap < range_mm:
                return range_mm, True
            return gap, False
    return (range_mm, True) if none else (0.0, False)


_NONE = int(ContactState.NONE)
_ONE_HOT = [0.0, 0.0, 1.0]


def contact_index(onehot: list[float]) -> int:
    """The contact state (0, 1, 2: I, II, III) of the observation's one-hot ``contact`` (a list
    of 3); :class:`ObservationError` unless it is one-hot: a NaN or an all-zero vector read by
    argmax is state I, "no tissue", and the servo would approach at full speed."""
    if sorted(onehot) != _ONE_HOT:
        raise ObservationError(
            f"observation['contact'] must be one-hot over the contact states I, II, III (one 1, "
            f"two 0), got {onehot}; pass the env's observation unchanged"
        )
    return onehot.index(1.0)


def is_detected(obs: dict[str, np.ndarray]) -> bool:
    """False when the observation says the probe detection was missed (stale image position)."""
    if "detected" not in obs:
        return True
    return bool(np.asarray(obs["detected"]).item(0) > 0.5)


def predict_latency(
    obs: dict[str, np.ndarray],
    kin: Kinematics,
    range_mm: float,
    contact_tol: float,
) -> dict[str, np.ndarray]:
    """Observation one step ahead: features of the previous step moved by the last increment.

    With one step of sensing latency the features (``q``, ``probe_px``, ``tip_px``, ``oct_gap``,
    ``contact``) describe the state before the last applied increment ``prev_action``; this
    predicts them with the nominal Jacobians (first order). ``q_cmd`` and the targets are current.
    """
    dq = np.asarray(obs["prev_action"], dtype=float)  # (5,)
    q = np.asarray(obs["q"], dtype=float)
    jac = kin.jacobians(q)
    m = np.asarray(obs["normal"], dtype=float)
    m = m / np.linalg.norm(m)
    out = dict(obs)
    out["q"] = q + dq
    out["probe_px"] = np.asarray(obs["probe_px"], dtype=float) + jac["J"] @ dq
    out["tip_px"] = np.asarray(obs["tip_px"], dtype=float) + jac["J_m_ins"] @ dq[:3]
    if "oct_gap" in obs:
        gap = float(np.asarray(obs["oct_gap"]).ravel()[0])
        if gap < GAP_CAP - 1e-6:
            gap_pred = gap + float(m @ (jac["J_r"] @ dq))
            onehot = np.zeros(3)
            onehot[int(contact_state(gap_pred, range_mm, contact_tol))] = 1.0
            out["oct_gap"] = np.array([gap_pred])
            out["contact"] = onehot
    return out


class IndentationEstimate:
    """Current indentation [mm] (negative: clearance) from the OCT gap and the joint estimate.

    A B-scan cannot see an indentation (its gap is >= 0 in contact), so in contact state III the
    estimate is the larger of the measured one and the estimated motion of the tip into the tissue
    since the last gap seen out of contact (``depth``: the tip's position along ``-m`` from the
    joint estimate), from that gap on, as if the tissue were rigid (an upper bound up to the joint
    estimate's error). ``integrate=False`` when the gap measurement does see the indentation
    (model sensing): then it is used as is.

    Out of the OCT's view the gap is only a lower bound (``lower_bound``); the clearance is then
    also at least the last one known plus the tip's estimated motion away since, so that stepping
    out raises it (without this a guarded point beyond its bound with the tissue out of view
    steps out for ever: every step out leaves the estimate where it was).
    """

    def __init__(self, integrate: bool = True) -> None:
        self.integrate = integrate
        self.value = 0.0  # [mm]
        self.reset()

    def reset(self) -> None:
        self.value = 0.0
        self._ref: tuple[float, float] | None = None  # (-gap, depth) last seen out of contact

    def update(self, gap: float, state: int, depth: float, lower_bound: bool = False) -> float:
        """``gap`` [mm] observed (``lower_bound``: the clearance is at least this), ``state`` the
        contact state, ``depth`` [mm] the tip's estimated position into the tissue along the
        normal (any fixed origin)."""
        if state == int(ContactState.CONTACT) and self.integrate:
            base, depth0 = self._ref if self._ref is not None else (0.0, depth)
            self._ref = (base, depth0)
            self.value = max(-gap, base + depth - depth0)
        else:
            clearance = gap
            if lower_bound and self._ref is not None:
                base, depth0 = self._ref  # clearance then: -base; moved out since: depth0 - depth
                clearance = max(gap, depth0 - depth - base)
            self._ref = (-clearance, depth)
            self.value = -clearance
        return self.value


class DeadReckoning:
    """Image positions through a missed detection: the last detected ones moved by the nominal
    projection of the joint motion since (``q`` is estimated every step, the probe image is not)."""

    def __init__(self, kin: Kinematics) -> None:
        self.kin = kin
        self.reset()

    def reset(self) -> None:
        self._q: np.ndarray | None = None  # (5,) joints at the last detection
        self._px: np.ndarray | None = None  # (2,) probe_px there
        self._tip_px: np.ndarray | None = None  # (2,) tip_px there

    def _project(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nominal virtual-camera (``probe_px``) and real-camera (``tip_px``) image points."""
        kin = self.kin
        return kin.project(kin.tip_c0(q)), kin.project(kin.instrument_pose(q[:3]).tip)

    def update(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The observation with predicted ``probe_px`` and ``tip_px`` when the detection missed."""
        q = np.asarray(obs["q"], dtype=float)
        if is_detected(obs) or self._q is None:
            self._q = q
            self._px = np.asarray(obs["probe_px"], dtype=float)
            self._tip_px = np.asarray(obs["tip_px"], dtype=float)
            return obs
        px0, tip0 = self._project(self._q)
        px1, tip1 = self._project(q)
        out = dict(obs)
        out["probe_px"] = self._px + (px1 - px0)
        out["tip_px"] = self._tip_px + (tip1 - tip0)
        return out


def probe_rates(
    kin: Kinematics, q: np.ndarray, m: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distance-to-tissue rates ``m' J_p`` (P, 5) of the tip (row 0) and of the other collision
    samples of the instrument centre line (bending section, rigid probe; the simulator's), and
    how much deeper [mm] each sits than the tip along ``-m`` (a locally planar tissue: the OCT
    sees only the tip), shape (P,); also their distances [mm] to the tip (P,).

    ``J_p`` is analytic (:func:`guarded_points`)."""
    rows, below, dist, _ = guarded_points(kin, q, m)
    return np.array(rows), np.array(below), np.array(dist)


def guarded_points(
    kin: Kinematics,
    q: np.ndarray,
    m: np.ndarray,
    n_bend: int = 4,
    n_probe: int = 3,
    shape: np.ndarray | None = None,
) -> tuple[list[list[float]], list[float], list[float], tuple[float, float, float]]:
    """:func:`probe_rates` on floats (P x 5, P, P) at ``q`` (5,), and the tip in F_c0 (3).

    ``shape``: the tissue's shape operator S (3, 3) at the tip (None: a plane); a sample at
    tangent offset ``u`` from the tip then sits ``u'Su/2`` deeper still (a concave wall rises
    toward the body: the local quadric of :meth:`~baselines.servo.QPVisualServo.body_tilt`).

    The samples are those of :meth:`Kinematics.centre_line_points` after the (fixed) channel
    exit, tip first: the start of the bending section, the arc, its end and the rigid probe.
    Their Jacobians are analytic: on the arc (constant curvature) a point at arc fraction ``fr``
    sits at ``lat = s fr f(beta fr)`` from the axis and ``ax = s fr g(beta fr)`` along it
    (``bend_functions``), on the probe at ``p_b + t (t_tip - p_b)``; the rates ``m' R J`` are
    taken in the channel frame, ``(R'm)' J``."""
    alpha, beta, d, q3, q4 = np.asarray(q, dtype=float).tolist()
    t, pb, _, J_t, J_b, _ = kin.pose_floats(alpha, beta, d)  # F_ch
    (r0, r1, r2), (ox, oy, oz) = kin.ch2cam_R.tolist(), kin.ch2cam_t.tolist()
    tilt = kin.robot.channel_tilt
    m0, m1, m2 = np.asarray(m, dtype=float).tolist()  # F_ck (= F_c0 directions)
    c0 = r0[0] * m0 + r1[0] * m1 + r2[0] * m2  # R'm: the normal in F_ch
    c1 = r0[1] * m0 + r1[1] * m1 + r2[1] * m2
    c2 = r0[2] * m0 + r1[2] * m1 + r2[2] * m2

    def to_cam(p: list[float]) -> tuple[float, float, float]:
        if tilt == 0.0:
            return (p[0] + ox, p[1] + oy, p[2] + oz)
        return tuple(
            a * p[0] + b * p[1] + c * p[2] + o
            for (a, b, c), o in zip((r0, r1, r2), (ox, oy, oz), strict=True)
        )  # type: ignore[return-value]

    def rate(J: list[list[float]]) -> list[float]:
        (a, b, c), (e, f, g), (h, i, j) = J
        return [c0 * a + c1 * e + c2 * h, c0 * b + c1 * f + c2 * i, c0 * c + c1 * g + c2 * j]

    tip, bend = to_cam(t), to_cam(pb)
    s_len = kin.robot.bend_length
    ca, sa = math.cos(alpha), math.sin(alpha)
    u_lat, u_rad = c1 * ca - c0 * sa, c0 * ca + c1 * sa  # m' d(ca, sa, 0)/d alpha, m' (ca, sa, 0)
    rows = [rate(J_t), [0.0, 0.0, c2]]  # the tip, the start of the bending section
    for k in range(1, n_bend):
        fr = k / n_bend
        f, _, fp, gp = bend_functions(beta * fr)
        sf = s_len * fr * fr
        rows.append([s_len * fr * f * u_lat, sf * fp * u_rad + sf * gp * c2, c2])
    rb, rt = rate(J_b), rows[0]
    rows.append(rb)
    for k in range(1, n_probe):
        w = k / n_probe
        rows.append([b + w * (e - b) for b, e in zip(rb, rt, strict=True)])
    for r in rows:
        r += (m0, m1)  # the camera translation moves every sample
    pts = kin.centre_line_points(alpha, beta, d, bend, tip, n_bend=n_bend, n_probe=n_probe)[1:]
    pts = [pts[-1], *pts[:-1]]  # tip first; the channel exit is fixed
    tx, ty, tz = tip
    rel = [(tx - x, ty - y, tz - z) for x, y, z in pts]  # tip minus point
    below = [m0 * x + m1 * y + m2 * z for x, y, z in rel]
    dist = [math.sqrt(x * x + y * y + z * z) for x, y, z in rel]
    if shape is not None:
        (s00, s01, s02), (s10, s11, s12), (s20, s21, s22) = np.asarray(shape, dtype=float).tolist()
        for k, ((x, y, z), b) in enumerate(zip(rel, below, strict=True)):
            ux, uy, uz = x - b * m0, y - b * m1, z - b * m2  # -u: the sign drops out of u'Su
            su = (
                ux * (s00 * ux + s01 * uy + s02 * uz)
                + uy * (s10 * ux + s11 * uy + s12 * uz)
                + uz * (s20 * ux + s21 * uy + s22 * uz)
            )
            below[k] = b + 0.5 * su
    return rows, below, dist, (tx + q3, ty + q4, tz + 0.0)


def indentation_allowance(
    rows: list[list[float]],
    room: list[float],
    prev: list[float] | None,
    dq_max: list[float],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rates ``a`` (K, 5), allowance (K,) and room (K,) [mm] of the samples that need a row of
    the indentation bound: ``room`` (P,) less the worst case of the last increment ``prev`` when
    it may be realised but not yet seen (latency); a sample no step can bring to its bound
    (deeper one-step motion ``|a| dq_max`` below its room) needs no row, the tip always has one.
    The allowance is the room clipped at 0."""
    kept_a, kept_room = [], []
    v0, v1, v2, v3, v4 = dq_max
    for p, (a, r) in enumerate(zip(rows, room, strict=True)):
        a0, a1, a2, a3, a4 = a
        if prev is not None:
            r -= sum(max(0.0, -x * v) for x, v in zip(a, prev, strict=True))
        reach = abs(a0) * v0 + abs(a1) * v1 + abs(a2) * v2 + abs(a3) * v3 + abs(a4) * v4
        if p == 0 or r <= reach:
            kept_a.append(a)
            kept_room.append(r)
    allow = [r if r > 0.0 else 0.0 for r in kept_room]
    return np.array(kept_a), np.array(allow), np.array(kept_room)


class NormalFilter:
    """Running mean of the observed surface normal (a per-step disturbance averages out), and
    the spread of that mean (from the running variance of the observations).

    The weight of a new observation is ``max(weight, 1/k)`` at the ``k``-th one: the plain mean
    (and sample variance) until the exponential window is full, so the first estimates are
    neither dominated by the first draw nor overconfident."""

    def __init__(self, weight: float) -> None:
        self.weight = weight
        self.value: np.ndarray | None = None
        self.var = 0.0  # running mean of |m_obs - mean|^2
        self._count = 0
        self._s2 = 1.0  # [-] sum of the squared weights of the observations in the mean

    def reset(self) -> None:
        self.value = None
        self.var = 0.0
        self._count = 0
        self._s2 = 1.0

    @property
    def spread(self) -> float:
        """Standard deviation [-] of the running mean (0 for a noise-free normal)."""
        return math.sqrt(self.var * self._s2)

    def update(self, m: np.ndarray, shift: np.ndarray | None = None) -> np.ndarray:
        """The filtered unit normal (3,) after observing ``m`` (3,) (on floats). ``shift`` (3,):
        the change of the true normal since the last observation, predicted (a curved wall: the
        running mean is carried along with it before the new observation is blended in, so it
        does not lag behind a normal that turns along the path)."""
        if shift is not None and self.value is not None and self.weight < 1.0:
            v0, v1, v2 = (self.value + np.asarray(shift, dtype=float)).tolist()
            k = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
            if k > 0.0 and math.isfinite(k):
                self.value = np.array([v0 / k, v1 / k, v2 / k])
        m0, m1, m2 = np.asarray(m, dtype=float).tolist()
        k = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
        if not (k > 0.0 and math.isfinite(k)):  # before the state: one bad normal must not
            raise ObservationError(  # poison the running mean for the rest of the episode
                f"observation['normal'] must be a finite, non-zero vector, got {[m0, m1, m2]}"
            )
        m0, m1, m2 = m0 / k, m1 / k, m2 / k
        self._count += 1
        if self.value is None or self.weight >= 1.0:
            self._s2 = 1.0
        else:
            w = max(self.weight, 1.0 / self._count)
            v0, v1, v2 = self.value.tolist()
            d0, d1, d2 = m0 - v0, m1 - v1, m2 - v2
            self.var = (1.0 - w) * self.var + w * (d0 * d0 + d1 * d1 + d2 * d2)
            self._s2 = (1.0 - w) ** 2 * self._s2 + w * w
            u = 1.0 - w
            m0, m1, m2 = u * v0 + w * m0, u * v1 + w * m1, u * v2 + w * m2
            k = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
            m0, m1, m2 = m0 / k, m1 / k, m2 / k
        self.value = np.array([m0, m1, m2])
        return np.array([m0, m1, m2])
