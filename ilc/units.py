"""Unit conversion factors between SI (inside) and engineering units (edges).

Multiply an SI value by ``TO_ENG[q]`` to get engineering units; divide to go
back.  Only the quantities the ILC cost and the plots use appear here;
campaign files and FMU unit definitions are read with pint, through the one
registry :func:`registry`.
"""

from functools import lru_cache

MM = 1e-3           # m per mm
BAR = 1e5           # Pa per bar
RPM = 1.0 / 60.0    # (rev/s) per (rev/min)

#: engineering unit of each signal role, and the factor SI -> engineering
ENG_UNIT = {"x": "mm", "p": "bar", "u": "1/min", "n": "1/min"}
TO_ENG = {"x": 1.0 / MM, "p": 1.0 / BAR, "u": 1.0 / RPM, "n": 1.0 / RPM}


@lru_cache(maxsize=1)
def registry():
    """The one pint unit registry of the workbench (campaign quantities, FMU units); never mutated.

    Built once per process, from pint's on-disk cache of its parsed
    definitions when the user cache folder is writable (about 5x faster to
    start); without it when it is not.
    """
    import pint

    try:
        return pint.UnitRegistry(cache_folder=":auto:")
    except Exception:  # a read-only or broken cache folder must not stop a run
        return pint.UnitRegistry()
