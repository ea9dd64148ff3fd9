"""agents: stable-baselines3 agents that learn residual corrections on top of the QP servo.

Modules: ``residual`` (``ResidualWrapper``, ``ResidualPolicy``, ``load_policy``), ``train``
(SB3 training with vector envs, callbacks and checkpoints), ``results`` (held-out table), ``cli``
(the ``octscan`` command line).
"""
