"""One step of :class:`octscan_env.vector_env.OCTScanVectorEnv` (the body of ``OCTScanEnv.step``
on (N, .) arrays, then gymnasium's autoreset)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from gymnasium.vector import AutoresetMode

from octscan_env.envs.vector_perception import perceive, refill_blocks, spent_blocks
from octscan_env.sim.batch_sim import dot, norm2

if TYPE_CHECKING:
    from octscan_env.envs.vector_env import OCTScanVectorEnv

RewardTerms = dict[str, np.ndarray]


def _reward(
    env: OCTScanVectorEnv,
    err: dict[str, np.ndarray],
    advanced: np.ndarray,
    violation: np.ndarray,
    dq: np.ndarray,
) -> tuple[RewardTerms, np.ndarray]:
    """Named terms of :func:`octscan_env.task.reward_terms` and their weighted sum (N,)."""
    tc = env.cfg.task
    a = np.divide(_by_rows(env, dq), env._dq_max).reshape(dq.shape)
    a *= a  # (N, 5) squared normalised increments, summed by columns below (not rows of 5)
    effort = a[:, 0] + a[:, 1]
    for j in range(2, 5):
        effort += a[:, j]
    terms = {
        "image": _capped(err["image_px"], tc.e_i_threshold),
        "orientation": _capped(err["orientation"], tc.e_o_threshold),
        "depth": _capped(err["depth_mm"], 1.0),
        "progress": advanced.astype(float),
        "safety": np.where(violation, -1.0, 0.0),
        "effort": np.negative(effort, out=effort),
    }
    w = env._weights
    reward = np.zeros(len(dq))
    for k, v in terms.items():  # (a unit weight's product is the term itself)
        reward += v if w[k] == 1.0 else w[k] * v
    return terms, reward


def _capped(e: np.ndarray, scale: float) -> np.ndarray:
    """-min(e / scale, 5) (N,), in one buffer."""
    t = e / scale
    np.minimum(t, 5.0, out=t)
    return np.negative(t, out=t)


def _gate(env: OCTScanVectorEnv, pd: np.ndarray, err: dict[str, np.ndarray]) -> np.ndarray:
    """Algorithm 1's gate (N,) from the estimated features against target pixels pd (N, 2)
    (noise-free features: the true errors ``err``, the same sums of the same values)."""
    f, tc = env.feats, env.cfg.task
    if env._exact_gate:
        e_o, e_i = err["orientation"], err["image_px"]
    else:
        e_o = np.abs(dot(f["probe_dir"], f["normal"]))
        e_i = norm2(f["probe_px"][:, 0] - pd[:, 0], f["probe_px"][:, 1] - pd[:, 1])
    return (e_o < tc.e_o_threshold) & (e_i < tc.e_i_threshold) & (f["contact"] == 2)


def _by_rows(env: OCTScanVectorEnv, x: np.ndarray) -> np.ndarray:
    """(N, 5) -> (N / R, 5 R), the shape of the tiled limits (a view when contiguous)."""
    return x.reshape(-1, 5 * env._lim_rows)


def _clip_actions(
    env: OCTScanVectorEnv, a: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Increments dq (N, 5) within the rate and joint limits, ``dq - a`` and the clipped mask."""
    q_cmd, a_rows = env.q_cmd, _by_rows(env, a)
    q_rows = _by_rows(env, q_cmd)  # (N / R, 5 R) views
    lo = np.subtract(env._q_min, q_rows)
    np.maximum(env._neg_dq_max, lo, out=lo)
    hi = np.subtract(env._q_max, q_rows)
    np.minimum(env._dq_max, hi, out=hi)
    np.maximum(a_rows, lo, out=lo)
    np.minimum(lo, hi, out=lo)
    dq = lo.reshape(a.shape)  # (N, 5)
    clip = dq - a
    # |clip| > 1e-6 (1 + |a| + |q_cmd|) anywhere in a row; only nonzero entries can pass
    cells = np.flatnonzero(clip != 0.0)  # (m,) clipped entries (nonzero on bools: 8x faster)
    clipped = np.zeros(len(a), dtype=bool)
    if len(cells):
        tol = np.abs(a.reshape(-1)[cells])
        tol += 1.0
        tol += np.abs(q_cmd.reshape(-1)[cells])
        tol *= 1e-6
        over = np.abs(clip.reshape(-1)[cells]) > tol
        clipped[cells[over] // a.shape[1]] = True
    return dq, clip, clipped


# over 60 lines: the fixed step sequence of the batch (one pass, no per-env calls)
def step_all(
    env: OCTScanVectorEnv, a: np.ndarray
) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
    """Step every env with checked actions ``a`` (N, 5) float64; autoreset as configured.

    NEXT_STEP: the envs done last step start their new episode in this same pass (their
    episode draws first, then they are simulated and perceived with the others, as a reset
    would); the task, rewards and flags of those envs are masked out."""
    every = slice(None)
    stepping = ~env.autoreset  # (N,) envs that really step (the others reset now)
    due = np.flatnonzero(env.autoreset)  # only NEXT_STEP sets autoreset
    dq, clip, clipped = _clip_actions(env, a)
    q_new = env.q_cmd + dq  # (N, 5)
    y = env.x_true  # (N, 5) overwritten by this step's _store
    task = env.task
    if len(due):
        q_new[due], y[due] = env.begin_reset(due, blocks=False)
    refill_blocks(env, due.tolist() + spent_blocks(env))  # reset envs' first blocks, spent ones
    index = task.index.copy()
    tracking = ~task.positioning()
    s = env._simulate(q_new, y, every)
    env._store(s, every)
    rows = task.targets_of(index)  # (N, 8) t_d, m, target pixel
    s["probe_px_true"] = env.bkin.project(s["tip"])  # (N, 2) (the ideal perception's probe_px)
    err = task.errors(s["tip"], s["direction"], s["probe_px_true"], index, rows)
    err["gap_mm"] = s["gap"]
    err["indentation_mm"] = s["indentation"]
    err["shaft_penetration_mm"] = s["shaft_penetration"]
    err["commanded_penetration_mm"] = s["commanded_penetration"]
    cc = env.cfg.contact
    violation = (s["shaft_penetration"] if cc.whole_probe else s["indentation"]) > cc.delta_max
    task.record(index, err["position_mm"], s["contact"], (tracking | task.gated) & stepping)
    perceive(env, s, rows[:, 3:6], every, refilled=True)
    if len(due):
        env.end_reset(due)
    f = env.feats
    gate = _gate(env, rows[:, 6:8], err)
    advanced = task.advance(gate, stepping)
    terms, reward = _reward(env, err, advanced, violation, dq)
    terminated = task.finished | violation
    env.prev_action = dq
    env.elapsed += stepping
    if len(due):
        dq[due] = 0.0  # (the reset envs' previous action)
    truncated = (
        env.elapsed >= env.max_episode_steps
        if env.max_episode_steps is not None
        else np.zeros(env.num_envs, dtype=bool)
    )
    info: dict[str, Any] = {
        "errors": err,
        "reward_terms": terms,
        "action_clipped": clipped,
        "action_clip": clip,
        "target_index": index,
        "next_target_index": task.index.copy(),
        "tracking": tracking,
        "contact_state": s["contact"],
        "contact_state_est": f["contact"].copy(),
        "indentation_mm": s["indentation"],
        "force_n": s["force"],
        "shaft_penetration_mm": s["shaft_penetration"],  # whole instrument, after deflection
        "commanded_penetration_mm": s["commanded_penetration"],  # before the contact model
        "safety_violation": violation,
        "coverage": task.coverage,
        "path_finished": task.finished.copy(),
        "is_success": task.finished & ~violation & (task.coverage >= env.cfg.task.success_coverage),
        "gate": gate,
    }
    if env._backlash:
        info["joint_gap"] = s["x_cmd"] - s["x_true"]  # (N, 5) commanded - true joints
    return _autoreset(env, stepping, due, reward, terminated, truncated, info)


def _autoreset(
    env: OCTScanVectorEnv,
    stepping: np.ndarray,
    due: np.ndarray,
    reward: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
    info: dict[str, Any],
) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
    """NEXT_STEP: finish the reset of the envs ``due`` (done last step, reset in this pass);
    SAME_STEP: reset those done now.

    As gymnasium's vector envs: the reset envs' reset info (``backlash_*``) is merged in, and in
    SAME_STEP mode ``final_obs`` / ``final_info`` hold the done envs' last step.
    """
    for k in list(info):
        info["_" + k] = stepping
    if env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP:
        if len(due):  # (reset in the step's pass)
            reward[due] = 0.0
            terminated[due] = False
            truncated[due] = False
            _merge_reset_info(info, env._reset_info(due))
        env.autoreset = terminated | truncated
        return env._observation(), reward, terminated, truncated, info
    done = np.flatnonzero(terminated | truncated)
    obs = env._observation()
    if len(done):
        mask = terminated | truncated
        info["final_obs"] = {k: v.copy() for k, v in obs.items()}
        info["final_info"] = {k: v for k, v in info.items() if k != "final_obs"}
        info["_final_obs"] = info["_final_info"] = mask
        env._reset_envs(done)
        _merge_reset_info(info, env._reset_info(done))
        obs = env._observation()
    return obs, reward, terminated, truncated, info


def _merge_reset_info(info: dict[str, Any], reset_info: dict[str, Any]) -> None:
    """Add the reset-only keys (with their masks); step keys keep their step values."""
    for k, v in reset_info.items():
        if not k.startswith("_") and k not in info:
            info[k], info["_" + k] = v, reset_info["_" + k]


__all__ = ["step_all"]
