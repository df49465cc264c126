"""A campaign run: cycles of trial, learning and storage, and what the run must show.

* :mod:`.store` -- the run directory (every completed cycle, atomically, checksummed) or a run in memory;
* :mod:`.runner` -- the loop: trial, learn, store; resume and branch;
* :mod:`.expect` -- the campaign's ``expect:`` judged on the summary; JUnit XML for CI.
"""
