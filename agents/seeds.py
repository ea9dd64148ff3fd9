"""Env-seed ranges that keep training, validation and held-out evaluation apart (light import).

Training episodes use env seeds in ``TRAIN_SEEDS``, the EvalCallback's validation episodes
``VALID_SEEDS``; held-out evaluation uses seeds >= ``HELD_OUT_SEED``. ``agents.train`` holds the
same values (a test checks they agree); this module imports nothing, so the command line can show
them without importing SB3's side of the package.
"""

from __future__ import annotations

TRAIN_SEEDS = (0, 9_000)  # env seeds of training episodes [low, high)
VALID_SEEDS = (9_000, 10_000)  # env seeds of the EvalCallback episodes
HELD_OUT_SEED = 10_000  # evaluation seeds start here
ALGOS = ("ppo", "sac", "td3")  # agents.train.ALGO_DEFAULTS

__all__ = ["ALGOS", "HELD_OUT_SEED", "TRAIN_SEEDS", "VALID_SEEDS"]
