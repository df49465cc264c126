"""The plant: an FMU (or, later, a machine) that runs trials, and what it says about itself.

What a plant must offer is written down in :mod:`.protocol` (:class:`~.protocol.TrialPlant`
for a trial, :class:`~.protocol.Plant` and its :class:`~.protocol.StatePlant` /
:class:`~.protocol.ColumnPlant` for the linearisation); :mod:`.factory` opens the
right kind (``open_fmu``, ``open_plant``).  Bottom to top:

* :mod:`.description` -- the model description: variables, units, capabilities (pure, nothing
  instantiated); :class:`~.description.VarSpec` (a variable asked for) and
  :class:`~.description.BoundVariable` (found: value reference and unit);
* :mod:`.instance` -- the raw FMI calls through ctypes, one class per version and interface
  (``FMU2Model``, ``FMU2Slave``, ``FMU3Model``, ``FMU3Slave``);
* :mod:`.events` -- state, time and step events inside a sample (the Python reference of the kernel's);
* :mod:`.kernel` -- the compiled kernel: RK4 samples, Jacobians and whole closed-loop trials in C,
  bound through a plant's public :class:`~.model_exchange.KernelView`;
* :mod:`.model_exchange` -- a model-exchange FMU stepped sample by sample;
* :mod:`.co_simulation` -- a co-simulation FMU stepped by ``doStep``;
* :mod:`.isolated` -- any of them in a worker process, so a crashing or hanging FMU cannot take a run down;
* :mod:`.inspection` -- ``ilc inspect``: what an FMU offers, and a ``plant:`` block to start from.

``tests/test_plant_conformance.py`` runs the same checks against every kind.
"""
