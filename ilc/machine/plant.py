"""A machine as a plant that runs whole trials: what the runner calls for a cycle on a real machine.

:meth:`MachinePlant.shot` is one cycle ``j`` on the machine:

1. the feedforward ``u_j`` is checked (:func:`~ilc.machine.safety.check_feedforward`);
   with ``approve: true`` an operator approves it (a prompt, or ``nodes.approved``);
2. it is written (not with ``dry_run: true``: then the shot runs with the
   table the machine holds, read back, and the learning learns from that);
3. the shot is requested and awaited, at most ``timeouts.shot``;
4. the recorded shot is checked (:func:`~ilc.machine.shots.check_shot`); a
   refused one is kept in the run directory (``machine/rejected_<j>_<n>.json``
   with its reason) and the shot is asked for again, up to
   ``checks.max_rejected`` times in a row;
5. it is returned as the cycle's :class:`~ilc.loop.trial.TrialResult`.

A lost connection is retried with a doubling backoff (0.2 s up to 5 s) for
``timeouts.reconnect``; once back, the shot is asked for again (with a fresh
``timeouts.shot``).  If it does not come back, or the shot never comes, a
:class:`~ilc.errors.MachineError` stops the run with every completed cycle
on disk (``ilc run --resume DIR`` continues).  On any stop (Ctrl-C included) the machine keeps the last
checked feedforward, or gets zeros with ``on_stop: zero``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from ilc.campaign import Campaign
from ilc.errors import MachineError
from ilc.loop.controller import SwitchedController
from ilc.loop.reference import Reference
from ilc.loop.trial import TrialResult

from .safety import check_feedforward
from .shots import ShotRejected, check_shot


def open_machine(campaign: Campaign, ref: Reference, controller: SwitchedController, model,
                 store=None) -> "MachinePlant":
    """The machine of ``campaign.plant`` (kind opcua or folder), connected; ``model`` is the learning's FMU."""
    spec = campaign.plant
    if spec.kind == "opcua":
        from .opcua import OpcuaLink

        link = OpcuaLink(spec, ref.N)
    else:
        from .folder import FolderLink

        link = FolderLink(spec, ref)
    link.connect()
    try:
        return MachinePlant(campaign, ref, controller, model, link, store)
    except BaseException:
        link.close()
        raise


class MachinePlant:
    """A connected machine; :meth:`shot` runs cycle ``j``, :meth:`close` leaves it as ``on_stop`` says."""

    def __init__(self, campaign: Campaign, ref: Reference, controller: SwitchedController, model, link, store=None):
        self.campaign, self.spec, self.ref, self.controller, self.model = campaign, campaign.plant, ref, controller, model
        self.link, self.store = link, store
        #: the model's parameters the safety check predicts with: the learner's (fitted with model.fit), set by
        #: the runner; None: the campaign's
        self.model_parameters: dict | None = None
        self.rejected: list[dict] = []              #: every refused shot: cycle, counter, reason
        self.between: list[float] = []              #: s from a received shot to the next feedforward written
        self._received_at: float | None = None
        self._written = False
        self._reconnected = False
        self.last_counter = self._last_learned_counter()

    def _last_learned_counter(self) -> int:
        """The counter of the last shot learned from (a resumed run does not learn a stale one again)."""
        if self.store is None or getattr(self.store, "path", None) is None:
            return -1
        if not (Path(self.store.path) / "machine" / "last_shot.json").is_file():
            return -1
        return int(self.store.read_json("machine/last_shot.json")["counter"])

    # -- one cycle --------------------------------------------------------------------------
    def shot(self, j: int, u_ff: np.ndarray) -> TrialResult:
        spec = self.spec
        u_ff = np.asarray(u_ff, float)
        check_feedforward(u_ff, j, self.campaign, self.ref, self.controller, self.model, self.model_parameters)
        if spec.approve and not spec.dry_run:
            self._approve(j)
        refused = 0
        while True:
            before = self._retry(self.link.counter)
            if spec.dry_run:
                applied = self._retry(self.link.read_feedforward)
            else:
                self._retry(lambda: self.link.write_feedforward(u_ff, j))
                self._written = True
                applied = u_ff
                if self._received_at is not None:
                    self.between.append(time.perf_counter() - self._received_at)
            request = self._retry(lambda: self.link.request(j))
            counter, request = self._wait(j, before, u_ff, request)
            shot = None
            try:
                shot = self._retry(lambda: self.link.read_shot(counter, applied))
                self._received_at = time.perf_counter()
                if counter < before:
                    raise ShotRejected(f"shot_counter: went back from {before} to {counter} (was the controller "
                                       "restarted?)")
                if counter <= self.last_counter:
                    raise ShotRejected(f"shot_counter: {counter} was learned from already (stale or repeated shot)")
                trial = check_shot(shot, self.ref, self.controller, spec.checks, request)
            except ShotRejected as exc:
                refused += 1
                self._keep_rejected(j, refused, counter, str(exc), shot)
                self.link.discard(j)
                if refused >= spec.checks.max_rejected:
                    raise MachineError(f"cycle {j}: {refused} shots in a row refused (checks.max_rejected), the "
                                       f"last because {exc}; the run stops here") from None
                continue
            self.last_counter = counter
            if self.store is not None and getattr(self.store, "path", None) is not None:
                self.store.write_json("machine/last_shot.json", {"cycle": j, "counter": counter})
            return trial

    def _wait(self, j: int, before: int, u_ff: np.ndarray, request: int) -> tuple[int, int]:
        """The new shot counter and the request it answers; a request lost with the connection is made again."""
        limit = self.spec.timeouts.shot
        end = time.monotonic() + limit
        while True:
            left = end - time.monotonic()
            if left <= 0:
                break
            self._reconnected = False
            counter = self._retry(lambda: self.link.wait_shot(before, left), again=False)
            if self._reconnected:
                # the controller may have restarted and lost the request: ask again (same table)
                before = self._retry(self.link.counter)
                if not self.spec.dry_run:
                    self._retry(lambda: self.link.write_feedforward(u_ff, j))
                request = self._retry(lambda: self.link.request(j))
                end = time.monotonic() + limit       # a new request: its own time limit
                continue
            if counter is not None:
                return counter, request
        raise MachineError(f"cycle {j}: no shot within {limit:g} s (plant.timeouts.shot); the machine keeps the "
                           "last checked feedforward; every completed cycle is kept (continue with "
                           "`ilc run --resume DIR`)")

    def _approve(self, j: int) -> None:
        if self.spec.kind == "opcua" and self.spec.nodes.approved is not None:
            end = time.monotonic() + self.spec.timeouts.shot
            while time.monotonic() < end:
                if self._retry(self.link.approved) == j:
                    return
                time.sleep(0.05)
            raise MachineError(f"cycle {j}: the feedforward was not approved (nodes.approved did not become {j} "
                               f"within {self.spec.timeouts.shot:g} s); nothing was written")
        if not sys.stdin.isatty():
            raise MachineError(f"cycle {j}: approve: true asks in the terminal, and there is none (or map "
                               "nodes.approved for an operator to set)")
        answer = input(f"cycle {j}: write the checked feedforward to the machine? [y/N] ").strip().lower()
        if answer not in ("y", "yes"):
            raise MachineError(f"cycle {j}: the feedforward was not approved; nothing was written")

    def _keep_rejected(self, j: int, n: int, counter: int, reason: str, shot) -> None:
        entry = {"cycle": j, "attempt": n, "counter": counter, "reason": reason}
        self.rejected.append(entry)
        if self.store is not None and getattr(self.store, "path", None) is not None:
            self.store.write_json(f"machine/rejected_{j:04d}_{n}.json",
                                  entry | {"shot": shot.to_json() if shot is not None else None})
        print(f"cycle {j}: shot {counter} refused, not learned from: {reason}", file=sys.stderr)

    # -- connection -------------------------------------------------------------------------
    def _retry(self, call, again: bool = True):
        """``call()``, reconnecting with backoff while the link is lost, for timeouts.reconnect;
        ``again=False``: once reconnected, return None instead of calling again."""
        from .opcua import LinkLost

        try:
            return call()
        except LinkLost as first:
            lost = first
        limit = self.spec.timeouts.reconnect
        end, delay = time.monotonic() + limit, 0.2
        while time.monotonic() < end:
            time.sleep(min(delay, max(0.0, end - time.monotonic())))
            delay = min(2 * delay, 5.0)
            try:
                self.link.reconnect()
                self._reconnected = True
                return call() if again else None
            except (LinkLost, MachineError) as exc:
                lost = exc
        raise MachineError(f"{getattr(self.spec, 'endpoint', self.spec.kind)}: the connection was lost and did not "
                           f"come back within {limit:g} s (plant.timeouts.reconnect; last: {lost}); every completed "
                           "cycle is kept (continue with `ilc run --resume DIR`)")

    def close(self) -> None:
        """Leave the machine as ``on_stop`` says and close the connection (never raises)."""
        try:
            if self.spec.on_stop == "zero" and self._written and not self.spec.dry_run:
                self.link.write_feedforward(np.zeros(self.ref.N))
        except Exception:
            pass
        finally:
            self.link.close()
