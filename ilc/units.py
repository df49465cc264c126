"""Unit conversion factors between SI (inside) and engineering units (edges).

Multiply an SI value by ``TO_ENG[q]`` to get engineering units; divide to go
back.  Only the quantities the ILC cost and the plots use appear here;
campaign files and FMU unit definitions are read with pint, through the one
registry :func:`registry` and the one rule :func:`si_conversion`.

Angles count in revolutions (one revolution is 1): the speed command ``u``
is in revolutions per second, so ``1/min``, ``rpm`` and ``rev/min`` are all
1/60 1/s and ``rad/s`` is 1/(2 pi) 1/s, whether a campaign or an FMU's
``modelDescription.xml`` writes them.  (pint itself counts angles in radians.)
"""

import math
import sys
from functools import lru_cache

MM = 1e-3           # m per mm
BAR = 1e5           # Pa per bar
RPM = 1.0 / 60.0    # (rev/s) per (rev/min)

#: engineering unit of each signal role, and the factor SI -> engineering
ENG_UNIT = {"x": "mm", "p": "bar", "u": "1/min", "n": "1/min"}
TO_ENG = {"x": 1.0 / MM, "p": 1.0 / BAR, "u": 1.0 / RPM, "n": 1.0 / RPM}


def pint_module():
    """pint, imported (once) without its dask support, which the workbench does not use.

    pint's compatibility module imports dask when it is installed (about 0.2 s,
    a fifth of a run's imports on the way to its first cycle: docs/speed.md);
    with ``sys.modules["dask"] = None`` while pint loads, pint finds no dask
    (``importlib.util.find_spec`` answers None), and dask itself stays
    importable afterwards (the sweeps use it).
    """
    if "pint" not in sys.modules and "dask" not in sys.modules:
        sys.modules["dask"] = None
        try:
            import pint
        finally:
            if sys.modules.get("dask", 0) is None:
                del sys.modules["dask"]
    import pint

    return pint


@lru_cache(maxsize=1)
def registry():
    """The one pint unit registry of the workbench (campaign quantities, FMU units); never mutated.

    Built once per process, from pint's on-disk cache of its parsed
    definitions when the user cache folder is writable (about 5x faster to
    start); without it when it is not.
    """
    pint = pint_module()
    try:
        return pint.UnitRegistry(cache_folder=":auto:")
    except Exception:  # a read-only or broken cache folder must not stop a run
        return pint.UnitRegistry()


def revolutions_per_pint(q) -> float:
    """What a pint quantity ``q`` is worth in our units per what pint says: ``(2 pi)^-r`` for an
    angle exponent ``r`` (pint counts in radians, we count revolutions); 1 without angles."""
    rad = q.to_root_units().units._units.get("radian", 0)
    return (2 * math.pi) ** -rad if rad else 1.0


def si_conversion(unit) -> tuple[float, float]:
    """``(factor, offset)`` with ``SI = factor * value + offset`` for a value in ``unit`` (a pint unit
    or its text), by the workbench's one rule for angles (module docstring).  pint's errors go through."""
    reg = registry()
    q = reg.Quantity(1.0, unit)
    zero = reg.Quantity(0.0, unit).to_base_units().magnitude
    per = revolutions_per_pint(q)
    return float((q.to_base_units().magnitude - zero) * per), float(zero * per)
