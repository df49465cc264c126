"""Learning between cycles: the linearised closed loop, the norm-optimal update and the policy (eqs. 1-14).

* :mod:`.metrics` -- how well a cycle tracked (``J_ex``, ``J_ep``, eq. 19) and how fast learning goes;
* :mod:`.lifted` -- the time-varying linear model of a trial and its lifted matrices (eqs. 2, 9);
* :mod:`.linearise` -- that model by finite perturbation of the closed loop along a trial;
* :mod:`.update` -- the norm-optimal step ``g_j`` (eqs. 11-14): Riccati (O(N)) or lifted (N x N);
* :mod:`.constrained` -- the same cost under input, rate and pressure limits (a sparse QP);
* :mod:`.solve` -- the one interface the policy asks for a step (errors and feedforward in, step out, SI
  outside), with the scaling to the cost's units (mm, bar, 1/min) in one adapter;
* :mod:`.stepsize` -- ``eta: auto``, the step chosen on the model before the machine sees it;
* :mod:`.policy` -- the :class:`Learner`: what the ILC does with a finished trial (eq. 10).
"""
