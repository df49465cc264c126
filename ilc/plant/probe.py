"""Vendor FMUs probed before a run, in a child process (:func:`probe_fmu`).

A vendor FMU can fool the learner in ways its ``modelDescription.xml`` does
not show, or shows only in passing.  ``ilc validate`` (and so ``ilc run``)
loads the FMU's binary in a child process (``python -m ilc.plant.probe``),
so that a binary that crashes while it is loaded or instantiated ends the
child, not validate, and asks it three things:

* **it loads**: the shared library opens and instantiates (a missing
  dependency, a wrong architecture or a crash in its constructor is one line
  at validate, not a traceback or a dead process in the run, which would
  leave a run folder without a cycle);
* **no direct feedthrough**: the outputs bound to the roles ``x`` and ``p``
  do not change when only the input ``u`` changes (same time, same state).
  The workbench's loop samples the output and then sets the input of the
  same sample (:mod:`ilc.loop.trial`): an output that depends on the input at
  the same instant forms an algebraic loop with the feedback controller,
  which the loop does not solve.  The model description's ``dependencies``
  are read too (a declared dependency is refused without probing);
* **get/set state restores the state**: for a co-simulation FMU that
  declares ``canGetAndSetFMUstate`` (its linearisation restores a saved
  state and replays one sample for each column), restore-then-replay must
  give the same outputs as the original step (to :data:`REPLAY_RTOL`).  An
  FMU that restores only part of its state makes every column of the
  learning model the same and learning silently stalls.

The child writes one JSON document on stdout: ``{"problems": [...]}``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

#: the time limit of the child process, in seconds
PROBE_TIMEOUT = 60.0
#: how closely a replayed sample must agree with the original step (relative to the output's size)
REPLAY_RTOL = 1e-9
#: how much an output may change with the input alone before it is called a direct feedthrough
FEEDTHROUGH_RTOL = 1e-12
#: samples stepped before the state is saved (so that the saved state is not the initial one)
WARMUP_STEPS = 10


def probe_fmu(fmu: Path | str, u: str | None, outputs: list[str], T_a: float,
              timeout: float = PROBE_TIMEOUT) -> list[str]:
    """What the child process found wrong with ``fmu`` (the module docstring), each a sentence
    naming the FMU; [] if nothing.  ``u`` and ``outputs`` are the FMU's variable names of the
    roles (names the FMU does not have are skipped: validate names them)."""
    return Probe(fmu, u, outputs, T_a, timeout).result()


class Probe:
    """:func:`probe_fmu` started: the child loads the binary while the caller goes on (validate checks
    the names meanwhile); :meth:`result` waits for its answer, :meth:`cancel` ends it unasked.

    The child is a fork of this process where it has no other thread (it has numpy and the
    workbench's modules already: a fifth of a second less than a new interpreter), else
    ``python -m ilc.plant.probe``; either way its stdout and stderr are the binary's, read here.
    """

    def __init__(self, fmu: Path | str, u: str | None, outputs: list[str], T_a: float,
                 timeout: float = PROBE_TIMEOUT):
        import threading

        self.fmu, self.timeout = Path(fmu), timeout
        args = json.dumps({"fmu": str(self.fmu), "u": u, "outputs": outputs, "T_a": float(T_a)})
        self._started = time.monotonic()
        self._proc: subprocess.Popen | None = None
        self._pid: int | None = None
        if hasattr(os, "fork") and threading.active_count() == 1:
            self._fork(args)
        else:
            self._proc = subprocess.Popen([sys.executable, "-m", "ilc.plant.probe", args], stdout=subprocess.PIPE,
                                          stderr=subprocess.PIPE, text=True)

    def _fork(self, args: str) -> None:
        out_r, out_w = os.pipe()
        err_r, err_w = os.pipe()
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:                       # the child: the probe, its words on the pipes, then gone
            try:
                os.dup2(out_w, 1)
                os.dup2(err_w, 2)
                for fd in (out_r, out_w, err_r, err_w):
                    os.close(fd)
                # the pipes, whatever this process's sys.stdout was (a terminal, a test's capture)
                sys.stdout = open(1, "w", encoding="utf-8", closefd=False)
                sys.stderr = open(2, "w", encoding="utf-8", closefd=False)
                signal.signal(signal.SIGINT, signal.SIG_DFL)
                main([args])
                sys.stdout.flush()
            finally:
                os._exit(0)
        os.close(out_w)
        os.close(err_w)
        self._pid, self._pipes = pid, {out_r: bytearray(), err_r: bytearray()}

    def _communicate(self, timeout: float) -> tuple[str, str, int]:
        """The child's stdout, stderr and exit status (negative: the signal that ended it)."""
        if self._proc is not None:
            out, err = self._proc.communicate(timeout=timeout)
            return out, err, self._proc.returncode
        import selectors

        deadline = time.monotonic() + timeout
        with selectors.DefaultSelector() as sel:
            for fd in self._pipes:
                sel.register(fd, selectors.EVENT_READ)
            while sel.get_map():
                left = deadline - time.monotonic()
                if left <= 0:
                    raise subprocess.TimeoutExpired("ilc.plant.probe", timeout)
                for key, _ in sel.select(left):
                    data = os.read(key.fd, 65536)
                    if data:
                        self._pipes[key.fd] += data
                    else:
                        sel.unregister(key.fd)
        pid, self._pid = self._pid, None
        status = os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])
        out, err = (bytes(b).decode("utf-8", "replace") for b in self._pipes.values())
        self._close_pipes()
        return out, err, status

    def _close_pipes(self) -> None:
        for fd in getattr(self, "_pipes", {}):
            try:
                os.close(fd)
            except OSError:
                pass
        self._pipes = {}

    def result(self) -> list[str]:
        fmu = self.fmu
        try:
            out, err, code = self._communicate(max(self.timeout - (time.monotonic() - self._started), 0.0))
        except subprocess.TimeoutExpired:
            self.cancel()
            return [f"{fmu}: loading and stepping it did not finish within {self.timeout:g} s (a hanging binary?)"]
        if code < 0:
            try:
                name = signal.Signals(-code).name
            except ValueError:
                name = f"signal {-code}"
            return [f"{fmu}: its binary crashed ({name}) while it was loaded, instantiated or stepped; "
                    "the FMU cannot run here (ask its vendor for a build for this platform)"]
        try:
            return list(json.loads(out.strip().splitlines()[-1])["problems"])
        except (ValueError, KeyError, IndexError):
            last = (err.strip().splitlines() or ["no output"])[-1]
            return [f"{fmu}: probing its binary failed (exit {code}): {last[:200]}"]

    def cancel(self) -> None:
        if self._proc is not None:
            if self._proc.poll() is None:
                self._proc.kill()
            self._proc.communicate()
            return
        if self._pid is not None:
            pid, self._pid = self._pid, None
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            os.waitpid(pid, 0)
        self._close_pipes()


# ----------------------------------------------------------------- in the child

def _declared_feedthrough(md, u: str | None, outputs: list[str]) -> list[str]:
    """Outputs whose ModelStructure dependencies name the input ``u``."""
    found = []
    for unknown in getattr(md, "outputs", []) or []:
        var = unknown.variable
        deps = getattr(unknown, "dependencies", None) or []
        if var.name in outputs and any(d.name == u for d in deps):
            found.append(var.name)
    return found


def _step_size(var) -> float:
    """A change of the input that moves a model noticeably: a tenth of its nominal or range, else 1."""
    nominal = getattr(var, "nominal", None)
    if nominal not in (None, ""):
        return 0.1 * abs(float(nominal)) or 1.0
    lo, hi = getattr(var, "min", None), getattr(var, "max", None)
    if lo not in (None, "") and hi not in (None, ""):
        return 0.1 * (float(hi) - float(lo)) or 1.0
    return 1.0


def _close(a: list[float], b: list[float], rtol: float) -> bool:
    return all(abs(x - y) <= rtol * (1.0 + max(abs(x), abs(y))) for x, y in zip(a, b))


def _probe(fmu: Path, u: str | None, outputs: list[str], T_a: float) -> list[str]:
    from fmpy import instantiate_fmu

    from ilc.errors import FmuError
    from ilc.plant.description import read_model_description
    from ilc.plant.instance import unpacked

    try:
        md = read_model_description(fmu, require_model_exchange=False)
        unzipdir = unpacked(fmu)
    except FmuError as exc:
        return [str(exc)]
    interface = md.coSimulation if md.modelExchange is None else md.modelExchange
    kind = "CoSimulation" if md.modelExchange is None else "ModelExchange"
    try:
        inst = instantiate_fmu(str(unzipdir), md, fmi_type=kind)
    except Exception as exc:                    # fmpy/ctypes: OSError from dlopen, plain Exception otherwise
        why = str(exc).strip().replace(f"{unzipdir}/", "")       # the cache folder means nothing to the user
        return [f"{fmu}: its binary does not load or instantiate here: {why[:300]}; "
                "ask its vendor for a build for this platform"]
    problems = []
    declared = _declared_feedthrough(md, u, outputs)
    if declared:
        problems.append(_feedthrough_text(fmu, u, declared, "its modelDescription.xml declares it"))
    if not md.fmiVersion.startswith("2"):
        inst.freeInstance()
        return problems
    by_name = {v.name: v for v in md.modelVariables}
    vr_out = [by_name[n].valueReference for n in outputs if n in by_name and by_name[n].type == "Real"]
    names_out = [n for n in outputs if n in by_name and by_name[n].type == "Real"]
    var_u = by_name.get(u) if u else None
    try:
        inst.setupExperiment(startTime=0.0)
        inst.enterInitializationMode()
        inst.exitInitializationMode()
        if var_u is None or not vr_out or declared:
            return problems
        vr_u = [var_u.valueReference]
        u0 = float(var_u.start or 0.0)
        du = _step_size(var_u)
        y0 = list(inst.getReal(vr_out))
        inst.setReal(vr_u, [u0 + du])
        y1 = list(inst.getReal(vr_out))
        moved = [n for n, a, b in zip(names_out, y0, y1) if not _close([a], [b], FEEDTHROUGH_RTOL)]
        if moved:
            problems.append(_feedthrough_text(fmu, u, moved, f"a probe: {moved[0]} moved with {u} alone"))
            return problems
        can_state = str(getattr(interface, "canGetAndSetFMUstate", False)).lower() in ("true", "1")
        if kind == "CoSimulation" and can_state:
            problems += _replay(inst, fmu, vr_u, u0, du, vr_out, names_out, T_a)
    except Exception as exc:                    # an FMI call failed: the run would fail the same way
        problems.append(f"{fmu}: its binary loads, but initialising or stepping it at its start values failed: "
                        f"{str(exc).strip()[:300]}")
    finally:
        try:
            inst.freeInstance()
        except Exception:
            pass
    return problems


def _feedthrough_text(fmu: Path, u: str | None, names: list[str], how: str) -> str:
    return (f"{fmu}: expected outputs without direct feedthrough, found {', '.join(names)} depending on the "
            f"input {u} at the same instant ({how}); the feedback loop samples the output and then sets the "
            "input, so it would close an algebraic loop it does not solve. Bind roles x and p to outputs of "
            "the FMU's states (or export it without the feedthrough)")


def _replay(inst, fmu: Path, vr_u, u0: float, du: float, vr_out, names_out, T_a: float) -> list[str]:
    """Restore-then-replay: a saved state, restored, must step to the outputs it stepped to first."""
    t = 0.0
    for _ in range(WARMUP_STEPS):
        inst.setReal(vr_u, [u0 + du])
        inst.doStep(currentCommunicationPoint=t, communicationStepSize=T_a)
        t += T_a
    state = inst.getFMUstate()
    inst.setReal(vr_u, [u0 + 2 * du])
    inst.doStep(currentCommunicationPoint=t, communicationStepSize=T_a)
    first = list(inst.getReal(vr_out))
    inst.setReal(vr_u, [u0])
    inst.doStep(currentCommunicationPoint=t + T_a, communicationStepSize=T_a)     # move on, then go back
    inst.setFMUstate(state)
    inst.setReal(vr_u, [u0 + 2 * du])
    inst.doStep(currentCommunicationPoint=t, communicationStepSize=T_a)
    again = list(inst.getReal(vr_out))
    inst.freeFMUstate(state)
    if _close(first, again, REPLAY_RTOL):
        return []
    k = next(i for i, (a, b) in enumerate(zip(first, again)) if not _close([a], [b], REPLAY_RTOL))
    return [f"{fmu}: expected fmi2SetFMUstate to restore the state fmi2GetFMUstate saved (the FMU declares "
            f"canGetAndSetFMUstate), found a replayed sample that differs: {names_out[k]} = {again[k]!r} after "
            f"restoring, {first[k]!r} the first time (relative tolerance {REPLAY_RTOL:g}); its state handling "
            "is incomplete, so the learning model's linearisation would be wrong. Ask its vendor for a fix, or "
            "give a model-exchange FMU under model.fmu"]


def main(argv: list[str]) -> int:
    args = json.loads(argv[0])
    problems = _probe(Path(args["fmu"]), args.get("u"), list(args.get("outputs") or []), float(args["T_a"]))
    sys.stdout.flush()
    print(json.dumps({"problems": problems}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
