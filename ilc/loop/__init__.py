"""One closed-loop trial (paper, Figure 3): the references, the switched feedback controller, the trial.

* :mod:`.reference` -- the reference trajectories ``w_x``, ``w_p`` on the sample grid (Figure 2);
* :mod:`.controller` -- the switched P controller ``G_r`` (position, then pressure from ``sp`` on);
* :mod:`.trial` -- one cycle of the plant stepped with the controller in the loop: a :class:`TrialResult`.
"""
