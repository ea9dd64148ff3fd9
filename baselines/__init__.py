"""baselines: the paper's QP visual servo and the evaluation that reproduces its Table I.

Modules: ``qp`` (each objective of eqs 6-20 as ``(H, c)``, each limit as ``(G, h)``, solver
objects), ``servo`` (``QPVisualServo``, Algorithm 1, SB3-style ``predict``), ``evaluate``
(seeded episodes, metrics, Table I), ``figures`` (fig 4 / fig 6 style plots).
"""
