"""Model perception and per-episode draws of :class:`~octscan_env.envs.vector_env.OCTScanVectorEnv`
(the batch of :class:`~octscan_env.perception.model.ModelPerception`, from each env's own RNG)."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from octscan_env.perception.model import NOISE_BLOCK
from octscan_env.sim.batch_sim import gap_estimates, sample_cone

if TYPE_CHECKING:
    from octscan_env.envs.vector_env import OCTScanVectorEnv

_FEATURES = ("q", "probe_px", "tip_px", "probe_dir", "normal", "contact", "gap", "detected")


RngCalls = tuple[Callable[[int], Any] | None, Callable[..., Any], Callable[..., Any]]


def rng_calls(rng: np.random.Generator) -> RngCalls:
    """An env's Generator's bound calls, bound once at seeding (not looked up per block):
    PCG64 ``advance`` (None for other bit generators), ``random``, ``standard_normal``."""
    bg = rng.bit_generator
    return (bg.advance if type(bg) is np.random.PCG64 else None, rng.random, rng.standard_normal)


def refill_blocks(env: OCTScanVectorEnv, envs: list[int]) -> None:
    """Fresh noise blocks of the ``envs``: ``random((B, 5))`` then ``standard_normal((B, 9))``
    from each env's own Generator; unread uniforms only advance a PCG64 stream (one 64-bit
    draw per double, exactly as ``random`` consumes them)."""
    calls, zb, ub = env.draws, env.z_rows, env.u_rows
    n_u, skip = env.u_block[0].size, env._u_advance
    for k in envs:
        advance, uniform, normal = calls[k]
        if skip and advance is not None:
            advance(n_u)
        else:
            uniform(out=ub[k])
        normal(out=zb[k])


def noise_rows(
    env: OCTScanVectorEnv, idx: Any, live: np.ndarray | None = None, refilled: bool = False
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """This step's noise rows (n, 5), (n, 9) of the envs ``idx`` (indices, or ``slice(None)``
    for all), None for a half the perception does not read; refills spent blocks, only of
    the ``live`` envs (due resets must not draw), unless the step has ``refilled`` them
    already (:func:`spent_blocks`)."""
    rows = env.env_index[idx]  # (n,)
    row = env.row[idx]
    spent = row >= NOISE_BLOCK
    if live is not None:
        spent &= live
    if not refilled:
        refill_blocks(env, rows[spent].tolist())
    row = np.where(spent, 0, np.minimum(row, NOISE_BLOCK - 1))
    env.row[idx] = row + 1
    if not (env._u_used or env._z_used):
        return None, None
    # np.take on the flattened blocks: 3x faster than [rows, row]
    flat = rows * (NOISE_BLOCK + 1)
    flat += row
    u = env._u_pad.reshape(-1, 5).take(flat, axis=0) if env._u_used else None
    z = env._z_pad.reshape(-1, 9).take(flat, axis=0) if env._z_used else None
    return u, z


def spent_blocks(env: OCTScanVectorEnv) -> list[int]:
    """Envs whose noise block is used up (refilled at their next observation)."""
    return np.flatnonzero(env.row >= NOISE_BLOCK).tolist()


def perceive(
    env: OCTScanVectorEnv,
    s: dict[str, np.ndarray],
    m: np.ndarray,
    idx: Any,
    live: np.ndarray | None = None,
    refilled: bool = False,
) -> None:
    """Model perception (noise, dropout, cone, flips) of the envs ``idx`` into feats."""
    pc = env.cfg.perception
    direct = not env._latency and isinstance(idx, slice) and idx == slice(None)  # in place
    u, z = noise_rows(env, idx, live, refilled)
    q, tip = s["q_true"], s["tip"]
    if env._commanded:
        q, tip = _commanded_camera(s)
    # (n, 9) scaled normals: pixel noise (4) and joint noise (5), one contiguous product
    zs = None if z is None else np.multiply(z, env._z_scale_rows[: len(z)], out=z)
    if zs is not None and env._noisy_q:
        q = np.add(q, zs[:, 4:9], out=env.feats["q"] if direct else None)  # (n, 5)
    if zs is not None and env._board:  # camera translation from the board estimate
        tip = tip.copy()
        tip[:, 0] += zs[:, 7]  # (column by column: a (N, 2) strided op loops over rows of 2)
        tip[:, 1] += zs[:, 8]
    if zs is not None and pc.pixel_noise > 0:  # (x + 0 * z == x: skipping zero noise is exact)
        f = env.feats if direct else None  # (in place, unless held or delayed below)
        probe_px = env.bkin.project(tip, zs[:, 0], zs[:, 1], f and f["probe_px"])
        tip_px = env.bkin.project(s["tip_ck"], zs[:, 2], zs[:, 3], f and f["tip_px"])
    else:
        same = tip is s["tip"] and "probe_px_true" in s  # the step's projection of the tip
        probe_px = s["probe_px_true"] if same else env.bkin.project(tip)
        tip_px = env.bkin.project(s["tip_ck"])
    detected = np.ones(len(probe_px), dtype=bool)
    if u is not None and pc.dropout_prob > 0:
        probe_px, tip_px, detected = _hold_missed(env, u[:, 0], idx, probe_px, tip_px)
    normal = m
    if u is not None and pc.half_angle > 0:
        normal = sample_cone(m, pc.half_angle, u[:, 1], u[:, 2], pc.psi_sampling)
    contact = s["contact"]
    if u is not None and pc.contact_flip_prob > 0:
        flip = u[:, 3] < pc.contact_flip_prob
        contact = np.where(flip, (contact + 1 + (u[:, 4] * 2).astype(np.int64)) % 3, contact)
    cur = {
        "q": q,
        "probe_px": probe_px,
        "tip_px": tip_px,
        # n of the estimated joints (no joint noise: the true n, same formula and bits)
        "probe_dir": env.bkin.direction(q[:, :3], env.feats["probe_dir"] if direct else None)
        if env._noisy_q
        else s["direction"],
        "normal": normal,
        "contact": contact,
        "gap": gap_estimates(s["gap"], env.rngs, idx, live, pc.gap_noise),
        "detected": detected,
    }
    for k, v in cur.items():
        if env._latency:  # DelayedPerception: last step's features
            env.feats[k][idx] = env.delayed[k][idx]
            env.delayed[k][idx] = v
        elif v is not env.feats[k]:  # (not written in place)
            env.feats[k][idx] = v


def _commanded_camera(s: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Joints (n, 5) and OCT points (n, 3) with the camera from the encoders
    (CommandedCameraPerception)."""
    q = np.concatenate([s["q_true"][:, :3], s["q_cmd"][:, 3:5]], axis=1)
    tip = s["tip_ck"].copy()
    tip[:, :2] += s["q_cmd"][:, 3:5]
    return q, tip


def _hold_missed(
    env: OCTScanVectorEnv, u: np.ndarray, idx: Any, probe_px: np.ndarray, tip_px: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Missed detections (uniform u (n,) below the dropout rate) hold the last pixels."""
    detected = ~((u < env.cfg.perception.dropout_prob) & env.has_last[idx])
    hold = ~detected[:, None]
    probe_px = np.where(hold, env.last_px[idx], probe_px)
    tip_px = np.where(hold, env.last_tip_px[idx], tip_px)
    env.last_px[idx], env.last_tip_px[idx], env.has_last[idx] = probe_px, tip_px, True
    return probe_px, tip_px, detected


def episode_draws(
    env: OCTScanVectorEnv, idx: np.ndarray, blocks: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Start-noise uniforms (n, 5) and band offsets (n, 5) of the envs ``idx``, and their
    first noise blocks (without ``blocks``, the caller draws those next, :func:`refill_blocks`).
    The single env draws, one after the other: [backlash: the model's 11 uniforms], the start
    noise ``uniform(-1, 1, 5)``, [backlash: the band offsets ``uniform(-1, 1, 5)``], then at
    its first observation ``random((B, 5))`` and ``standard_normal((B, 9))``; consecutive
    uniforms are one ``random`` call here (``uniform(-1, 1)`` is ``-1 + 2 * random()``, bit
    for bit): two calls per env."""
    head = 21 if env._backlash else 5  # uniforms before the noise block
    calls, zb = env.draws, env.z_rows
    if blocks and env._u_used:  # the head and the uniform block: one call
        u = np.empty((len(idx), head + 5 * NOISE_BLOCK))  # (n, head + 5B)
        for i, k in enumerate(idx.tolist()):
            _, uniform, normal = calls[k]
            uniform(out=u[i])
            normal(out=zb[k])
        env.u_block[idx] = u[:, head:].reshape(len(idx), NOISE_BLOCK, 5)
    else:
        u = np.empty((len(idx), head))  # (n, head)
        for i, k in enumerate(idx.tolist()):
            calls[k][1](out=u[i])
        if blocks:
            refill_blocks(env, idx.tolist())
    env.row[idx] = 0  # the fresh block serves the first observation
    if not env._backlash:
        return 2.0 * u[:, :5] - 1.0, np.zeros((len(idx), 5))
    env._set_models(idx, u[:, :11])
    start_u = 2.0 * u[:, 11:16] - 1.0  # (n, 5)
    if env.cfg.backlash.initial != "random":
        return start_u, np.zeros((len(idx), 5))
    return start_u, 0.5 * env.widths[idx] * (2.0 * u[:, 16:21] - 1.0)


__all__ = [
    "episode_draws",
    "noise_rows",
    "perceive",
    "refill_blocks",
    "rng_calls",
    "spent_blocks",
]
