"""ilc: norm-optimal iterative learning control of injection-moulding machines.

Conventions used throughout (see docs in each module, and CONVENTIONS below):

* Sample index ``k``, trial (cycle) index ``j``; sample time ``T_a``.
* Signals have time on axis 0.
* The input ``u(k)`` is held over ``[t_k, t_{k+1})``; the sampled plant is
  strictly proper, so ``u(k)`` first acts on ``y(k+1)``.  A trial of ``N``
  samples has inputs ``u(0..N-1)`` and outputs ``y(0..N)``.  The lifted
  matrix maps ``u(0..N-1)`` to the shifted outputs ``y(1..N)`` and is lower
  triangular with a non-zero diagonal.
* SI units inside (m, Pa, 1/s for speeds as revolutions per second, s).
  Engineering units (mm, bar, 1/min) only at the edges: campaign files,
  the ILC cost (the paper's weights are in mm, bar and 1/min), plots and
  reports.  Conversion factors live in :mod:`ilc.units`.
"""

__version__ = "0.1.0"
