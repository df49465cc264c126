"""The norm-optimal update (eqs. 11-14): the learning step along one linearisation.

* :mod:`.norm_optimal` -- the cost's weights (eq. 8) and the step ``g_j`` (eq. 13): Riccati (O(N)) or lifted (N x N);
* :mod:`.constrained` -- the same cost under input, rate and pressure limits (a sparse QP);
* :mod:`.solve` -- the one interface the learning policy asks for a step (errors and feedforward in, step out, SI
  outside), with the scaling to the cost's units (mm, bar, 1/min) in one adapter.
"""
