"""Fixed-seed trajectories of every registered id, for regression checks across refactors.

``python tests/trajectory_digest.py --write`` records ``tests/data/trajectories.npz``; the test
``test_trajectories.py`` replays and compares (features within 1e-9, images bit-identical).
"""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path

import gymnasium as gym
import numpy as np

import octscan_env

DATA = Path(__file__).parent / "data" / "trajectories.npz"
STEPS = {
    "OCTScan-v0": 150,
    "OCTScanBacklash-v0": 150,
    "OCTScanVision-v0": 110,
    "OCTScanBacklashVision-v0": 110,
}
IMAGE_KEYS = ("camera", "oct")
# keys added after the recording: left out so the recorded trajectories stay comparable
LATER_KEYS = ("oct_gap", "detected")
POLICIES = ("random", "qp")


def _flat(obs: dict[str, np.ndarray]) -> np.ndarray:
    return np.concatenate(
        [
            np.asarray(obs[k], dtype=np.float64).ravel()
            for k in sorted(obs)
            if k not in IMAGE_KEYS + LATER_KEYS
        ]
    )


def _img_hash(obs: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for k in IMAGE_KEYS:
        if k in obs:
            h.update(np.ascontiguousarray(obs[k]).tobytes())
    return h.hexdigest()[:16]


def record(env_id: str, policy: str = "random", seed: int = 123) -> dict[str, np.ndarray]:
    """Random actions (half range) or the paper's QP servo (``safety=False``), ``STEPS[env_id]``
    steps with resets."""
    from baselines.servo import QPVisualServo

    env = gym.make(env_id)
    env.action_space.seed(seed)
    servo = QPVisualServo.from_env(env, safety=False) if policy == "qp" else None
    obs, _ = env.reset(seed=seed)
    feats, rewards, hashes = [_flat(obs)], [], [_img_hash(obs)]
    for _ in range(STEPS[env_id]):
        if servo is not None:
            action = servo.predict(obs)[0]
        else:
            action = 0.5 * env.action_space.sample()
        obs, r, term, trunc, _ = env.step(action)
        feats.append(_flat(obs))
        rewards.append(r)
        hashes.append(_img_hash(obs))
        if term or trunc:
            obs, _ = env.reset()
            if servo is not None:
                servo.reset()
            feats.append(_flat(obs))
            hashes.append(_img_hash(obs))
    env.close()
    return {"features": np.array(feats), "rewards": np.array(rewards), "hashes": np.array(hashes)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--write", action="store_true")
    args = ap.parse_args()
    out = {}
    for env_id in octscan_env.ENV_IDS:
        for policy in POLICIES:
            rec = record(env_id, policy)
            for k, v in rec.items():
                out[f"{env_id}/{policy}/{k}"] = v
            print(env_id, policy, rec["features"].shape, float(rec["rewards"].sum()))
    if args.write:
        DATA.parent.mkdir(exist_ok=True)
        np.savez_compressed(DATA, **out)
        print("wrote", DATA)


if __name__ == "__main__":
    main()
