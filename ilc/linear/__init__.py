"""The closed loop linearised along a trial: the time-varying model of eq. (2) and its lifted matrices (eq. 9).

* :mod:`.lifted` -- the time-varying linear model of a trial and its lifted matrices;
* :mod:`.linearise` -- that model by finite perturbation of the closed loop along a trial.
"""
