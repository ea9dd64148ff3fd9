"""Native batched ``OCTScan-v0`` / ``OCTScanBacklash-v0``: N envs stepped with array code.

``gym.make_vec("OCTScan-v0", num_envs=N, vectorization_mode="vector_entry_point")`` returns an
:class:`OCTScanVectorEnv`. Sub-env ``k`` reset with ``seed=s`` behaves as the single env reset
with ``seed=s + k``: each sub-env keeps its own ``numpy`` Generator and draws what the single env
draws, in the same order (per-episode draws at its reset, per-step noise in blocks of
:data:`~octscan_env.perception.NOISE_BLOCK` rows); the physics is the scalar model on arrays.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from octscan_env.envs import heap
from octscan_env.envs.observation import GAP_CAP
from octscan_env.envs.octscan import OCTScanEnv, check_composition
from octscan_env.envs.options import build_config
from octscan_env.envs.vector_perception import (
    _FEATURES,
    RngCalls,
    episode_draws,
    perceive,
    rng_calls,
)
from octscan_env.envs.vector_scenes import SceneBatch
from octscan_env.envs.vector_step import step_all
from octscan_env.envs.vector_task import BatchTask, SceneBatchTask
from octscan_env.errors import ActionError, ConfigError
from octscan_env.perception.model import NOISE_BLOCK, board_camera_noise
from octscan_env.sim.batch_kinematics import BatchKinematics
from octscan_env.sim.batch_sim import (
    BatchSurface,
    contact_state,
    instrument_contact,
    plane_contact,
    play_operator,
)

ROBOTS = ("ideal", "backlash")
MAX_NUM_ENVS = 2**20  # the largest num_envs accepted (more: several batched envs, processes)
# estimated peak bytes per env of the batch state (reset + step; measured 6 kB ideal, 11 kB
# backlash, ~31 kB with scenario="random"), checked against the machine's memory before allocating
_ENV_BYTES = 12_000
_SCENE_ENV_BYTES = 40_000
_CLIP_ROWS = 64  # rows of observation bounds per clipping block
_ONE_HOT = np.eye(3, dtype=np.float32)  # contact state -> its one-hot row
# the observation's leading keys, in its layout's order (target_px from the per-target table)
_HEAD_KEYS = ("q", "q_cmd", "probe_px", "target_px", "tip_px", "probe_dir", "normal")


class _ResetNeeded(gym.error.ResetNeeded, RuntimeError):
    """``step`` before ``reset``: gymnasium's ``ResetNeeded`` (the single env's error) that is
    still the ``RuntimeError`` the batched env raised before."""


class SeedError(ConfigError, gym.error.Error):
    """A ``reset`` seed is invalid (a :class:`ConfigError` and gymnasium's ``error.Error``, which
    the single env raises for the same seeds)."""


def check_num_envs(num_envs: Any) -> int:
    """``num_envs`` as an int; :class:`ConfigError` unless an integer (not bool) in
    [1, :data:`MAX_NUM_ENVS`]."""
    if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
        raise ConfigError(f"num_envs must be an integer >= 1, got {num_envs!r}")
    if num_envs > MAX_NUM_ENVS:
        raise ConfigError(
            f"num_envs must be at most MAX_NUM_ENVS = {MAX_NUM_ENVS}, got {num_envs}; "
            "split the batch over several batched envs (processes)"
        )
    return int(num_envs)


def _physical_memory() -> int | None:
    """This machine's physical memory [bytes], None where the OS does not tell."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):
        return None


def check_memory(num_envs: int, random_scenes: bool) -> None:
    """:class:`ConfigError` when the estimated batch state exceeds the physical memory."""
    per_env = _SCENE_ENV_BYTES if random_scenes else _ENV_BYTES
    need, have = num_envs * per_env, _physical_memory()
    if have is not None and need > have:
        raise ConfigError(
            f"num_envs={num_envs} needs about {need / 1e9:.3g} GB for the batch state "
            f"(~{per_env // 1000} kB per env), more than this machine's {have / 1e9:.3g} GB; "
            "use fewer envs"
        )


def model_robot(robot: str | None, env_kwargs: Mapping[str, Any]) -> str:
    """The robot model the single env builds from ``robot`` and its keywords (``robot=None``:
    the config's), validated as :class:`OCTScanEnv` validates it; model sensing only."""
    keywords = {k: v for k, v in env_kwargs.items() if k not in ("config", "render_mode")}
    cfg = build_config(env_kwargs.get("config"), **keywords, robot=robot)
    check_composition(cfg)  # the single env's check of the names
    if cfg.sensing != "model":
        raise ConfigError("the batched env is for model sensing; use gym.make for vision")
    if cfg.robot_model not in ROBOTS:
        raise ConfigError(
            f"the batched env has the robots {ROBOTS}; use gym.make for {cfg.robot_model!r}"
        )
    return cfg.robot_model


def _check_seed(seed: Any, where: str = "") -> None:
    """:class:`SeedError` (gymnasium's messages, plus ``where``) unless an int >= 0."""
    if not isinstance(seed, int):
        raise SeedError(f"Seed must be a python integer, actual type: {type(seed)}{where}")
    if seed < 0:
        raise SeedError(f"Seed must be greater or equal to zero, actual value: {seed}{where}")


def reset_seeds(seed: Any, num_envs: int) -> list[int | None]:
    """Per-env seeds of ``reset(seed=...)``: None, an int s >= 0 (env k gets s + k) or a
    sequence of ``num_envs`` such ints or Nones; :class:`SeedError` otherwise."""
    if seed is None:
        return [None] * num_envs
    if isinstance(seed, int):
        _check_seed(seed)
        return [seed + k for k in range(num_envs)]
    if not isinstance(seed, Sequence) or isinstance(seed, str | bytes):
        raise SeedError(
            f"Seed must be a python integer >= 0 (env k gets seed + k), None or a list of "
            f"{num_envs} of them, actual type: {type(seed)}"
        )
    seeds = list(seed)
    if len(seeds) != num_envs:
        raise SeedError(
            f"seed as a list must have one entry per env ({num_envs}), got {len(seeds)}; or "
            "pass one int s (env k gets s + k)"
        )
    for k, s in enumerate(seeds):
        if s is not None:
            _check_seed(s, f" (seed[{k}], for env {k})")
    return seeds


def _action_array(actions: Any, num_envs: int) -> np.ndarray:
    """``actions`` as a real array (any shape); :class:`ActionError` if not real numbers."""
    try:
        arr = np.asarray(actions)
    except (ValueError, TypeError) as exc:  # ragged nested sequences
        raise ActionError(
            f"actions must be a ({num_envs}, 5) array of real numbers, got {type(actions).__name__} "
            f"({exc})"
        ) from None
    if arr.dtype.kind not in "fiub":  # complex, strings, objects: not real numbers
        raise ActionError(
            f"actions must be a ({num_envs}, 5) array of real numbers, one [d_alpha, d_beta, d_d, "
            f"d_q_x, d_q_y] row per env, got dtype {arr.dtype}"
        )
    return arr


class OCTScanVectorEnv(VectorEnv):
    """``num_envs`` copies of the model-mode env (``robot`` "ideal" or "backlash") in arrays.

    Takes the single env's keyword arguments (``config``, ``path``, ``schedule``, ``backlash``...),
    plus ``max_episode_steps`` (truncation, as gymnasium's ``TimeLimit``) and ``autoreset_mode``
    (``NEXT_STEP``, gymnasium's default, or ``SAME_STEP`` with ``infos["final_obs"]``), and
    ``keep_heap`` (raise glibc's mmap/trim thresholds process-wide, :mod:`octscan_env.envs.heap`:
    the step's arrays reuse heap memory instead of page-faulting on fresh pages, ~20 % of a step).
    ``infos`` holds (N,) arrays (``errors`` and ``reward_terms`` are dicts of them), each with a
    ``_name`` mask of the envs it is valid for (envs autoreset in this step are excluded).

    ``scenario="random"`` (any :class:`~octscan_env.config.ScenarioConfig`): each reset of
    sub-env k draws its scene from its own Generator as the single env (on the template env,
    copied into per-env surfaces, path tables, start poses: :mod:`.vector_scenes`; reset infos
    add ``scene``, the single env's ``info["scene"]``, and ``surface_kind``), at the single
    env's cost: its feasibility sweep, ~0.4-0.8 s per reset in Python, one env at a time
    (``benchmarks/vector_random.py``: on random scenes the autoresets dominate the rate).
    """

    # over 60 lines: the batch state mirrors every part of the single env's set-up
    def __init__(
        self,
        num_envs: int = 1,
        robot: str | None = "ideal",
        max_episode_steps: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        keep_heap: bool = True,
        **env_kwargs: Any,
    ) -> None:
        N = check_num_envs(num_envs)
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ConfigError(
                f"autoreset_mode must be NEXT_STEP or SAME_STEP (gymnasium.vector.AutoresetMode), "
                f"got {autoreset_mode!r}"
            ) from None
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ConfigError(f"autoreset_mode must be NEXT_STEP or SAME_STEP, got {mode}")
        if env_kwargs.get("render_mode") is not None:
            raise ConfigError(
                "the batched env does not render; record one env with gym.make(ID, "
                "render_mode='rgb_array') (or octscan record), or use "
                "gym.make_vec(ID, N, vectorization_mode='sync', render_mode='rgb_array')"
            )
        robot = model_robot(robot, env_kwargs)
        env_kwargs = {k: v for k, v in env_kwargs.items() if k != "sensing"}
        # configuration, start pose, task and spaces
        self.template = OCTScanEnv(robot=robot, sensing="model", **env_kwargs)
        self.cfg = cfg = self.template.cfg
        check_memory(N, cfg.scenario.kind != "fixed")
        self.robot = robot
        self.num_envs = N
        self.max_episode_steps = max_episode_steps
        self.metadata = {"autoreset_mode": mode, "render_modes": []}
        self.render_mode = None
        self.single_observation_space = self.template.observation_space
        self.single_action_space = self.template.action_space
        self.observation_space = batch_space(self.single_observation_space, N)
        self.action_space = batch_space(self.single_action_space, N)
        self.bkin = BatchKinematics(cfg.robot, cfg.camera)
        self.surface = BatchSurface(self.template.sim.surface)
        # random scenes: per-env surfaces, paths and start poses (None: one shared scene)
        self.scenes = SceneBatch(self.template, N) if cfg.scenario.kind != "fixed" else None
        self.task = (BatchTask if self.scenes is None else SceneBatchTask)(self.template.task, N)
        fo = self.template.features_obs
        self._layout = fo.layout
        self._flat_low, self._flat_high = fo.low, fo.high
        # the bounds of _CLIP_ROWS rows, flat: clipping (N / R, R F) views of the observation
        # against them runs long loops and reads 23 kB, not (N, F) tiles (1.5 MB at N=4096)
        self._low_rows = np.tile(fo.low, _CLIP_ROWS)  # (R F,) float32
        self._high_rows = np.tile(fo.high, _CLIP_ROWS)
        rob = cfg.robot
        # the joint and rate limits tiled over R rows: (N, 5) arrays are viewed as (N / R, 5 R)
        # against (5 R,) rows (long loops, 2.5 kB of constants instead of (N, 5) tiles)
        self._lim_rows = R = math.gcd(N, _CLIP_ROWS)
        self._q_min = np.tile(np.asarray(rob.q_min, dtype=float), R)  # (5 R,)
        self._q_max = np.tile(np.asarray(rob.q_max, dtype=float), R)
        self._dq_max = np.tile(np.asarray(rob.dq_max, dtype=float), R)
        self._neg_dq_max = -self._dq_max
        self._weights = cfg.reward.as_dict()  # reward weights by term name
        dmm, drad = cfg.task.start_noise
        self._start_scale = np.array([drad, drad, dmm, 0.0, 0.0])
        pc = cfg.perception
        self._q_noise = np.asarray(pc.q_noise, dtype=float)
        # (N, 9) the noise blocks' scales: pixel noise (4 columns), joint noise (5)
        self._z_scale_rows = np.tile(np.concatenate([[pc.pixel_noise] * 4, self._q_noise]), (N, 1))
        self._noisy_q = bool(np.any(self._q_noise > 0))
        # which halves of the noise blocks the perception reads (the others are only drawn)
        self._z_used = self._noisy_q or pc.pixel_noise > 0
        self._u_used = pc.dropout_prob > 0 or pc.half_angle > 0 or pc.contact_flip_prob > 0
        # unread uniforms: advance PCG64 streams past them (not with scene draws: advance drops
        # the half of a 64-bit draw that Generator.integers buffers for its next 32-bit draw)
        self._u_advance = not self._u_used and cfg.scenario.kind == "fixed"
        self._backlash = robot == "backlash"
        tmpl = self.template
        self._commanded = tmpl.cfg.perception.camera_estimate == "commanded"
        self._board = board_camera_noise(tmpl.cfg.perception)
        self._latency = tmpl.cfg.backlash.sensing_latency == 1
        # the gate's direction, normal and probe pixel are the true ones (the errors' terms)
        noisy = self._noisy_q or self._commanded or self._board or self._latency
        self._exact_gate = not (noisy or pc.pixel_noise or pc.dropout_prob or pc.half_angle)
        if keep_heap:
            heap.keep_heap()
        self.env_index = np.arange(N)  # (N,)
        self.rngs: list[np.random.Generator | None] = [None] * N  # set by reset() only
        self.draws: list[RngCalls] = [None] * N  # type: ignore[list-item]  # their rng_calls
        self._alloc(N)

    # ------------------------------------------------------------------ state
    def _alloc(self, N: int) -> None:
        rob = self.cfg.robot
        # the observation's leading float64 features side by side in one (N, H) table, so
        # that they are cast into it in one copy (q_cmd and the target pixels are not kept there)
        L = self._layout
        head = _HEAD_KEYS
        if [L[k].start for k in head[1:]] != [L[k].stop for k in head[:-1]] or L[head[0]].start:
            raise ConfigError(f"observation layout must start with {head}")
        self._head = np.zeros((N, L[head[-1]].stop))  # (N, H)
        self.q_cmd = np.zeros((N, 5))  # (N, 5) commanded configuration (contiguous: fast ops)
        self.x_true = np.zeros((N, 5))  # (N, 5) true joints (backlash output)
        self.widths = np.zeros((N, 5))  # (N, 5) backlash band widths
        self.half_widths = np.zeros((N, 5))  # (N, 5) half of them
        self.offset0 = np.zeros((N, 5))  # (N, 5) initial x_true - x_cmd
        self.bend_length = np.full(N, rob.bend_length)  # (N,) [mm] true s
        self.probe_length = np.full(N, rob.probe_length)  # (N,) [mm] true L_p
        self.jc = np.broadcast_to(self.bkin.J_c, (N, 3, 2)).copy()  # (N, 3, 2) true J_c
        self.model_u = np.zeros((N, 11))  # (N, 11) uniforms of the per-episode model draw
        self.prev_action = np.zeros((N, 5))
        self.elapsed = np.zeros(N, dtype=np.int64)
        self.autoreset = np.zeros(N, dtype=bool)
        # (N, B + 1, .) pre-drawn uniforms and normals in rows [:B]; the spare row breaks the
        # cache-set aliasing of a 4.6 kB per-env stride when the envs read the same row
        self._u_pad = np.zeros((N, NOISE_BLOCK + 1, 5))
        # unread normals are still drawn (the streams advance as the single env's), into one
        # shared scratch block that stays in cache (drawn one env at a time)
        self._z_pad = np.zeros((N if self._z_used else 1, NOISE_BLOCK + 1, 9))
        self.u_block = self._u_pad[:, :NOISE_BLOCK]  # (N, B, 5) view
        self.z_block = self._z_pad[:, :NOISE_BLOCK]  # (N or 1, B, 9) view
        self.z_rows = [self.z_block[k if self._z_used else 0] for k in range(N)]  # (B, 9) views
        self.u_rows = list(self.u_block)  # (B, 5) views
        self.row = np.full(N, NOISE_BLOCK, dtype=np.int64)
        self.last_px = np.zeros((N, 2))
        self.last_tip_px = np.zeros((N, 2))
        self.has_last = np.zeros(N, dtype=bool)
        self._ready = False  # reset() was called
        self.feats = {k: self._head[:, L[k]] for k in _HEAD_KEYS if k in _FEATURES}  # views
        self.feats["contact"] = np.zeros(N, dtype=np.int64)
        self.feats["gap"] = np.zeros(N)  # [mm] estimated d_OCT
        self.feats["detected"] = np.ones(N, dtype=bool)
        self.delayed = {k: v.copy() for k, v in self.feats.items()}

    # ------------------------------------------------------------------ physics
    def _simulate(self, q_cmd: np.ndarray, y: np.ndarray, idx: Any) -> dict[str, np.ndarray]:
        """True state of the envs ``idx`` (slice or indices) at commanded q (n, 5), previous y."""
        cfg = self.cfg
        x_cmd = self.bkin.q_to_x(q_cmd)
        x = play_operator(x_cmd, y, self.half_widths[idx]) if self._backlash else x_cmd
        x3, x4 = x[:, 3], x[:, 4]
        camera = np.empty((len(x), 3))  # (n, 3) [mm] J_c x_c, column by column
        if self._backlash:
            jc = self.jc[idx]  # (n, 3, 2) per-env true J_c
            for i in range(3):
                np.multiply(jc[:, i, 0], x3, out=camera[:, i])
                camera[:, i] += jc[:, i, 1] * x4
            bend = self.bend_length[idx]
            pose = self.bkin.instrument_pose(
                x[:, :3], bend, self.probe_length[idx], jacobians=False
            )
        else:
            J = self.bkin.J_c
            for i in range(3):
                np.multiply(J[i, 0], x3, out=camera[:, i])
                camera[:, i] += J[i, 1] * x4
            bend = None
            pose = self.bkin.instrument_pose(x[:, :3], jacobians=False)
        q_true = x.copy()  # (n, 5) joints, camera translation
        q_true[:, 3:5] = camera[:, :2]
        tip_kin = pose.tip + camera
        r, cc = cfg.robot.sheath_radius, cfg.contact
        surface = self.surface if self.scenes is None else self.scenes.surfaces.rows(idx)
        if surface.is_plane:
            c = plane_contact(
                surface, self.bkin, x[:, :3], pose, camera, tip_kin, bend, r, cc.kappa,
                cc.whole_probe,
            )  # fmt: skip
        else:
            xyz = self.bkin.centre_line(x[:, :3], pose, bend)  # (3, M, n) F_ck
            xyz += camera.T[:, None, :]  # F_c0
            c = instrument_contact(surface, xyz, tip_kin, r, cc.kappa, cc.whole_probe)
        delta, shift = c["indentation"], c["shift"]
        tip = tip_kin + shift
        gap = surface.oct_gap(tip, pose.direction, r, cfg.oct.n_alines)
        return {
            "q_cmd": q_cmd,
            "x_cmd": x_cmd,
            "x_true": x,
            "q_true": q_true,
            "tip": tip,
            "tip_ck": pose.tip + shift,
            "direction": pose.direction,
            "indentation": delta,
            "force": cc.k_tissue * delta,
            "shaft_penetration": c["shaft"],
            "commanded_penetration": c["commanded"],
            "gap": gap,
            "contact": contact_state(gap, cfg.oct.range_mm, cfg.oct.contact_tol),
        }

    # ------------------------------------------------------------------ reset
    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Reset all envs (or ``options["reset_mask"]``); ``seed=s`` seeds env k with ``s + k``."""
        N = self.num_envs
        mask = np.ones(N, dtype=bool)
        if options is not None and not isinstance(options, Mapping):
            raise ConfigError(
                f"reset options must be a dict or None (e.g. {{'reset_mask': mask}}), got "
                f"{type(options).__name__}"
            )
        unknown = sorted(set(options or {}) - {"reset_mask"})
        if unknown:
            raise ConfigError(f"reset options must be only 'reset_mask', got keys {unknown}")
        if options is not None and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"])
            if mask.shape != (N,) or mask.dtype != np.bool_:
                raise ConfigError(
                    f"options['reset_mask'] must be a bool array of shape ({N},), got "
                    f"{mask.dtype} {mask.shape}"
                )
        seeds = reset_seeds(seed, N)
        for k in np.flatnonzero(mask):
            if seeds[k] is not None or self.rngs[k] is None:
                rng = self.rngs[k] = seeding.np_random(seeds[k])[0]
                self.draws[k] = rng_calls(rng)
        idx = np.flatnonzero(mask)
        self._reset_envs(idx)
        self.autoreset[idx] = False
        return self._observation(), self._reset_info(idx)

    def _reset_envs(self, idx: np.ndarray) -> None:
        """New episodes for the envs ``idx``: per-env draws in the single env's order."""
        q0, y0 = self.begin_reset(idx)
        s = self._simulate(q0, y0, idx)
        self._store(s, idx)
        perceive(self, s, self.task.first_normals(idx), idx)
        self.end_reset(idx)

    def begin_reset(self, idx: np.ndarray, blocks: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """The per-episode draws and counters of the envs ``idx``; their start commands
        q0 (n, 5) and previous joints y0 (n, 5) for :meth:`_simulate` (the step simulates and
        perceives the envs it resets with the others, from these, and submits their first
        noise blocks itself: ``blocks=False``)."""
        start_q = self.template.start_q
        if self.scenes is not None:  # each env's scene draw comes first from its RNG
            start_q = self.scenes.draw(self, idx)  # (n, 5)
        start_u, off = episode_draws(self, idx, blocks)
        q0 = start_q + start_u * self._start_scale  # (n, 5)
        q0 = np.clip(q0, self._q_min[:5], self._q_max[:5])
        self.offset0[idx] = off
        self.has_last[idx] = False
        self.prev_action[idx] = 0.0
        self.elapsed[idx] = 0
        self.task.reset(idx)
        return q0, self.bkin.q_to_x(q0) + off

    def end_reset(self, idx: np.ndarray) -> None:
        """After the reset envs' first perception: with latency they observe it at once."""
        if self._latency:  # nothing older than the reset: observe the current features
            for k in _FEATURES:
                self.feats[k][idx] = self.delayed[k][idx]

    def _set_models(self, idx: np.ndarray, u: np.ndarray) -> None:
        """True robots of :func:`octscan_env.backlash.sample_episode_model` from its uniforms u (n, 11)."""
        bc, rob = self.cfg.backlash, self.cfg.robot
        lo, hi = np.asarray(bc.width_low), np.asarray(bc.width_high)
        w = lo + (hi - lo) * u[:, :5]  # (n, 5)
        self.widths[idx] = w
        self.half_widths[idx] = 0.5 * w  # the play operator's half bands

        def lerp(r: tuple[float, float], t: np.ndarray) -> np.ndarray:
            return r[0] + (r[1] - r[0]) * t

        self.bend_length[idx] = rob.bend_length * lerp(bc.bend_length_scale, u[:, 5])
        self.probe_length[idx] = rob.probe_length * lerp(bc.probe_length_scale, u[:, 6])
        gains = (lerp(bc.jc_gain_scale, u[:, 7]), lerp(bc.jc_gain_scale, u[:, 8]))
        rot = lerp(bc.jc_rotation, u[:, 9])
        c, s = np.cos(rot), np.sin(rot)
        J = self.bkin.J_c  # (3, 2) nominal; true J_c = [R(rot) J_c[:2]; J_c[2]] diag(gains)
        jc = np.empty((len(u), 3, 2))
        for j in range(2):
            jc[:, 0, j] = (c * J[0, j] - s * J[1, j]) * gains[j]
            jc[:, 1, j] = (s * J[0, j] + c * J[1, j]) * gains[j]
            jc[:, 2, j] = J[2, j] * gains[j]
        self.jc[idx] = jc
        self.model_u[idx] = u

    def _store(self, s: dict[str, np.ndarray], idx: Any) -> None:
        """Keep what the next step starts from (the rest of ``s`` lives in that step's info)."""
        self.q_cmd[idx] = s["q_cmd"]
        self.x_true[idx] = s["x_true"]
        self._ready = True

    def _reset_info(self, idx: np.ndarray) -> dict[str, Any]:
        info: dict[str, Any] = {"target_index": np.zeros(self.num_envs, dtype=np.int64)}
        if self._backlash:
            info["backlash_offset0"] = self.offset0.copy()
            info["backlash_widths"] = self.widths.copy()
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[idx] = True
        if self.scenes is not None:
            info.update(self.scenes.reset_info(idx))
        for k in list(info):
            info["_" + k] = mask
        return info

    # ------------------------------------------------------------------ observation
    def _observation(self) -> dict[str, np.ndarray]:
        """Batched Dict observation: the single env's flat layout, filled column block by block
        into float32 and clipped there (casting then clipping to float32 bounds equals the single
        env's clipping then casting)."""
        f, t, L = self.feats, self.task, self._layout
        N = self.num_envs
        flat = np.empty((N, len(self._flat_low)), dtype=np.float32)
        flat[:, : self._head.shape[1]] = self._head  # q, pixels, directions
        flat[:, L["q_cmd"]] = self.q_cmd
        by_index = t.by_index()  # (N, 2 + 2k + 1)
        flat[:, L["target_px"]] = by_index[:, :2]
        flat[:, L["contact"]] = _ONE_HOT.take(f["contact"], axis=0)  # (N, 3)
        flat[:, L["camera_mm"]] = f["q"][:, 3:5]
        flat[:, L["path_preview"]] = by_index[:, 2:-1]
        flat[:, L["prev_action"]] = self.prev_action
        flat[:, L["progress"]] = by_index[:, -1:]
        flat[:, L["oct_gap"]] = np.minimum(f["gap"], GAP_CAP)[:, None]
        flat[:, L["detected"]] = f["detected"][:, None]
        F, R = flat.shape[1], _CLIP_ROWS
        m = N // R * R
        for part, k in ((flat[:m].reshape(-1, R * F), R * F), (flat[m:], F)):
            np.maximum(part, self._low_rows[:k], out=part)
            np.minimum(part, self._high_rows[:k], out=part)
        return {name: flat[:, sl] for name, sl in L.items()}

    # ------------------------------------------------------------------ step
    def step(
        self, actions: np.ndarray
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._ready:
            # what the single env (gymnasium's OrderEnforcing) raises; a RuntimeError as before
            raise _ResetNeeded("call reset() before step()")
        a = actions
        if type(a) is not np.ndarray or a.dtype.kind not in "fiub":
            a = _action_array(actions, self.num_envs)
        a = np.asarray(a, dtype=float)
        if a.shape != (self.num_envs, 5):
            raise ActionError(f"actions must have shape ({self.num_envs}, 5), got {a.shape}")
        if not np.isfinite(a).all():
            raise ActionError("actions must be finite")
        return step_all(self, a)

    def close_extras(self, **kwargs: Any) -> None:
        self.template.close()


class OCTScanBacklashVectorEnv(OCTScanVectorEnv):
    """``OCTScanBacklash-v0`` batched (``OCTScanVectorEnv`` with ``robot="backlash"``; a
    ``robot=`` keyword overrides the preset's, as in ``gym.make``)."""

    def __init__(self, num_envs: int = 1, robot: str | None = "backlash", **kwargs: Any) -> None:
        super().__init__(num_envs, robot=robot, **kwargs)


__all__ = ["MAX_NUM_ENVS", "OCTScanBacklashVectorEnv", "OCTScanVectorEnv", "SeedError"]
