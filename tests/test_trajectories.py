"""Fixed-seed trajectories of every id are unchanged (recorded by ``trajectory_digest.py``)."""

from __future__ import annotations

import numpy as np
import pytest
from trajectory_digest import DATA, POLICIES, STEPS, record

REF = np.load(DATA)


@pytest.mark.parametrize("policy", POLICIES)
@pytest.mark.parametrize("env_id", sorted(STEPS))
def test_trajectory_unchanged(env_id: str, policy: str) -> None:
    rec = record(env_id, policy)
    key = f"{env_id}/{policy}"
    # Another CPU rounds differently in the last bits (measured against references recorded on
    # another machine: open loop up to 5e-10 relative in model mode and 8e-6 in a float32 feature
    # of the vision pipeline; closed loop, where the QP solver and
    # OpenCV's sub-pixel detections feed back, up to 4e-4 in a feature and 5e-5 in a reward over
    # the 150 steps). A change of behaviour moves them by orders of magnitude more.
    closed_loop = policy != "random"
    rtol, atol = (1e-5, 1e-3) if closed_loop else (1e-6, 1e-6)
    np.testing.assert_allclose(rec["features"], REF[f"{key}/features"], rtol=rtol, atol=atol)
    np.testing.assert_allclose(rec["rewards"], REF[f"{key}/rewards"], rtol=rtol, atol=atol)
    if not closed_loop:  # the images of a closed loop follow its last-bit differences
        assert list(rec["hashes"]) == list(REF[f"{key}/hashes"]), "camera/B-scan images changed"
