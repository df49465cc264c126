"""The plant: an FMU (or, later, a machine) that runs trials, and what it says about itself.

Bottom to top:

* :mod:`.description` -- the model description: variables, units, capabilities (pure, nothing instantiated);
* :mod:`.instance` -- the raw FMI 2.0 / 3.0 C calls through ctypes;
* :mod:`.events` -- state, time and step events inside a sample (the Python reference of the kernel's);
* :mod:`.kernel` -- the compiled kernel: RK4 samples, Jacobians and whole closed-loop trials in C;
* :mod:`.model_exchange` -- a model-exchange FMU stepped sample by sample (:class:`Plant`);
* :mod:`.co_simulation` -- a co-simulation FMU stepped by ``doStep``;
* :mod:`.isolated` -- any of them in a worker process, so a crashing or hanging FMU cannot take a run down;
* :mod:`.inspection` -- ``ilc inspect``: what an FMU offers, and a ``plant:`` block to start from.
"""
