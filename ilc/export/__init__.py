"""Modelica → FMI 3.0 model-exchange FMU, with pip-installable tools only.

Route (see ``fmus/README.md``)::

    .mo files ──parse (pymoca)──▶ implicit DAE
              ──explicit (block-triangular solve)──▶ ẋ = f(t,x,u,p), z = h(t,x,u,p)
              ──fmu (casadi DaeBuilder + gcc)──▶ .fmu
    build: source hash, rebuild only on change, atomic write

Every failure raises :class:`ilc.errors.ModelicaError`.
"""

from .build import build_fmu, fmu_source_hash, source_hash

__all__ = ["build_fmu", "fmu_source_hash", "source_hash"]
