"""A campaign run: cycles of trial, learning and storage, and what the run must show.

* :mod:`.runner` -- the loop: trial, learn, store (paper, Figure 3);
* :mod:`.session` -- opening a run for the CLI, the API and sweeps: prepare, start, resume, branch, the store;
* :mod:`.outcome` -- why a run stopped, decided once by the runner and recorded in the store;
* :mod:`.summary` -- the summary's columns, dtypes, units and meanings, declared once;
* :mod:`.store` -- the run directory (every completed cycle, atomically, checksummed) or a run in memory;
* :mod:`.expect` -- the campaign's ``expect:`` judged on the summary; JUnit XML for CI.
"""
