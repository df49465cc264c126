"""The machine in the loop: a real controller runs the shots, the model FMU learns (paper, section 6).

A machine is a plant that only runs whole trials: per cycle ``j`` the
workbench checks the feedforward ``u_j`` (:mod:`.safety`), writes it, asks
for a shot, waits for it and reads the recorded arrays back, which are
checked before anything learns from them (:mod:`.shots`).  The campaign's
``model:`` FMU is what the learning linearises, as in the paper.

* :mod:`.shots` -- a recorded shot checked and turned into a :class:`~ilc.loop.trial.TrialResult`;
* :mod:`.safety` -- every feedforward against the input limits, the rate limit and the model's peak pressure;
* :mod:`.security` -- certificates, the trust list and the session's credentials (never printed);
* :mod:`.opcua` -- the OPC UA link (asyncua): node map, units, handshake, reconnect;
* :mod:`.folder` -- the folder exchange: ``feedforward_<j>`` out, ``shot_<j>`` in;
* :mod:`.plant` -- :class:`MachinePlant`, what the runner calls for a whole trial;
* :mod:`.server` -- the virtual machine (``ilc machine serve``): shots as closed-loop trials of the plant FMU.

docs/machine.md walks through it.
"""
