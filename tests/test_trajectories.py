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
    np.testing.assert_allclose(rec["features"], REF[f"{key}/features"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(rec["rewards"], REF[f"{key}/rewards"], rtol=0, atol=1e-9)
    assert list(rec["hashes"]) == list(REF[f"{key}/hashes"]), "camera/B-scan images changed"
