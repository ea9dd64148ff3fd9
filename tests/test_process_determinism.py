"""Replays across processes: the servo on DAQP gives the same actions bit for bit in every process.

ProxQP's vectorised build (the default solver) can differ in the last bit of a solution between
processes (memory-alignment-dependent reductions; README, "Not reproducible run to run"), so
bit-for-bit replays across processes use ``solver="daqp"``; this checks that they hold.
"""

from __future__ import annotations

import subprocess
import sys

CODE = """
import hashlib
import gymnasium as gym
import numpy as np
import octscan_env
from baselines.servo import QPVisualServo
env = gym.make("OCTScanBacklashVision-v0")
servo = QPVisualServo.from_env(env, solver="daqp")
obs, _ = env.reset(seed=0)
servo.reset()
h = hashlib.sha256()
for _ in range(40):
    action, _ = servo.predict(obs)
    h.update(np.asarray(action, dtype=np.float64).tobytes())
    obs, *_ = env.step(action)
    h.update(np.asarray(obs["q"], dtype=np.float64).tobytes())
print(h.hexdigest())
"""


def test_daqp_servo_replays_bit_for_bit_across_processes() -> None:
    digests = {
        subprocess.run(
            [sys.executable, "-c", CODE], check=True, capture_output=True, text=True
        ).stdout.strip()
        for _ in range(3)
    }
    assert len(digests) == 1, digests
