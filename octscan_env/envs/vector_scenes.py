"""Random scenes of :class:`~octscan_env.envs.vector_env.OCTScanVectorEnv`: a scene per env.

At a reset, env ``k``'s scene is drawn exactly as the single env draws it
(:meth:`OCTScanEnv._draw_scene <octscan_env.envs.octscan.OCTScanEnv._draw_scene>` on the
template env, from env ``k``'s own Generator, feasibility sweep included), then its surface,
path tables and start pose are copied into the batch's per-env storage.
"""

from __future__ import annotations

import copy
from typing import TYPE_CHECKING, Any

import numpy as np

from octscan_env.envs.octscan import OCTScanEnv
from octscan_env.envs.vector_task import SceneBatchTask
from octscan_env.sim.batch_scenes import SceneSurfaces

if TYPE_CHECKING:
    from octscan_env.envs.vector_env import OCTScanVectorEnv


class SceneBatch:
    """Per-env surfaces, start poses and scene descriptions (``info["scene"]``)."""

    def __init__(self, template: OCTScanEnv, num_envs: int) -> None:
        self.surfaces = SceneSurfaces(num_envs, template.sim.surface)
        self.start_q = np.tile(template.start_q, (num_envs, 1))  # (N, 5) start branches
        self.info: list[dict[str, Any]] = [template.scene_info] * num_envs
        self.kinds = np.full(num_envs, _kind(template.scene_info), dtype=object)  # (N,)

    def draw(self, env: OCTScanVectorEnv, idx: np.ndarray) -> np.ndarray:
        """New scenes of the envs ``idx`` from their RNGs; their start poses (n, 5)."""
        tmpl, task = env.template, env.task
        assert isinstance(task, SceneBatchTask)
        for k in idx.tolist():
            rng = env.rngs[k]
            assert rng is not None
            tmpl._draw_scene(rng)  # rebuilds the template's scene (sim, task, start pose)
            self.surfaces.set(k, tmpl.sim.surface)
            task.set_path(k, tmpl.task)
            self.start_q[k] = tmpl.start_q
            self.info[k] = tmpl.scene_info
            self.kinds[k] = _kind(tmpl.scene_info)
        return self.start_q[idx]

    def reset_info(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        """(N,) object arrays: ``scene``, the single env's ``info["scene"]`` of the envs
        ``idx`` (else None), and ``surface_kind`` ("plane", "convex", "concave") of all."""
        out = np.full(len(self.info), None, dtype=object)
        for k in idx.tolist():
            out[k] = copy.deepcopy(self.info[k])
        return {"scene": out, "surface_kind": self.kinds.copy()}


def _kind(info: dict[str, Any]) -> str:
    """ "plane", "convex" or "concave" (the scenario's surface kinds) of a scene description."""
    s = info["surface"]
    if s["kind"] == "plane":
        return "plane"
    return "convex" if s["convex"] else "concave"


__all__ = ["SceneBatch"]
