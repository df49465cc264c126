"""Learning between cycles: how well a cycle tracked, and what the ILC does next (eqs. 1, 10, 19).

Below it: :mod:`ilc.linear` (the closed loop linearised along a trial) and :mod:`ilc.update` (the
norm-optimal step along it, eqs. 11-14).

* :mod:`.metrics` -- how well a cycle tracked (``J_ex``, ``J_ep``, eq. 19) and how fast learning goes;
* :mod:`.fit` -- the learning model fitted to the machine's first cycle (``model.fit``);
* :mod:`.correction` -- the model correction's pieces (gain, peak, noise, tolerance);
* :mod:`.predictor` -- what the machine will show for a candidate feedforward (``eta: auto``);
* :mod:`.stepcontrol` -- ``eta: auto``: judge, propose, select; one trust-region method;
* :mod:`.policy` -- the :class:`Learner`: what the ILC does with a finished trial (eq. 10).
"""
