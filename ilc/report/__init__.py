"""What a person looks at: the paper's figures and the reports of runs.

* :mod:`.figures` -- Figures 5 and 7 (tracking, transition, sums of squared errors, feedforward);
* :mod:`.pages` -- the report of one run and the comparison of several (Markdown and self-contained HTML).
"""
