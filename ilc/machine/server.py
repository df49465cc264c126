"""The virtual machine: an OPC UA server whose shots are closed-loop trials of a campaign's plant FMU.

``ilc machine serve CAMPAIGN`` publishes the node map of
``campaigns/machine_opcua.yaml`` (EUROMAP 77/83-style names under
``InjectionUnit_1``, namespace :data:`NAMESPACE`) and behaves as the
controller program docs/machine.md asks of a real machine: when the
workbench writes a cycle number to ``IlcFeedforwardReady`` it runs one shot
with the table in ``IlcFeedforward`` -- the campaign's plant FMU with the
switched controller in the loop, the campaign's noise, mismatch and
disturbances of that cycle (:func:`ilc.loop.trial.run_trial`, exactly as
:func:`ilc.runs.runner.run_campaign` simulates it) -- writes the recorded
arrays and then raises ``ActShotCounter``.  ``realtime`` paces each shot
at the cycle's own duration.

It signs and encrypts with Basic256Sha256 by default (insecure only when
asked), and with ``users`` it accepts those user names and passwords only.
It is what the tests, a demo and a commissioning run talk to over real
sockets; it runs in a thread of its own (:meth:`VirtualMachine.start`) or
in the foreground (:meth:`VirtualMachine.serve_forever`).
"""

from __future__ import annotations

import asyncio
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from ilc.errors import MachineError

from .security import SERVER_URI

#: the namespace of the virtual machine's nodes
NAMESPACE = "urn:ilc:virtual-machine"
#: every node: name → (kind, unit, length: "N", "N+1" or None for a scalar)
NODES = {
    "InjectionUnit_1.IlcFeedforward": ("feedforward", "1/min", "N"),
    "InjectionUnit_1.IlcFeedforwardReady": ("ready", None, None),
    "InjectionUnit_1.IlcCycle": ("cycle", None, None),
    "InjectionUnit_1.IlcApproved": ("approved", None, None),
    "InjectionUnit_1.ActShotCounter": ("shot_counter", None, None),
    "InjectionUnit_1.IlcShotCycle": ("shot_cycle", None, None),
    "InjectionUnit_1.ActStatus": ("status", None, None),
    "InjectionUnit_1.Recorder.ActTime": ("time", "s", "N+1"),
    "InjectionUnit_1.Recorder.ActScrewPosition": ("x", "mm", "N+1"),
    "InjectionUnit_1.Recorder.ActHydraulicPressure": ("p", "bar", "N+1"),
    "InjectionUnit_1.Recorder.ActSpeedCommand": ("u", "1/min", "N"),
    "InjectionUnit_1.Recorder.ActFeedbackCommand": ("u_r", "1/min", "N"),
    "InjectionUnit_1.Recorder.ActMotorSpeed": ("n", "1/min", "N+1"),
}
#: SI value / unit value of each unit above
_SCALE = {"1/min": 1 / 60, "s": 1.0, "mm": 1e-3, "bar": 1e5, None: 1.0, "1/s": 1.0, "m": 1.0, "Pa": 1.0}
#: UNECE codes of the units (OPC UA Part 8, EUInformation.UnitId)
_UNECE = {"1/min": "C94", "s": "SEC", "mm": "MMT", "bar": "BAR", "1/s": "C97", "m": "MTR", "Pa": "PAL"}
#: the SI unit of each engineering unit: ``si=True`` publishes these (no rounding in a unit conversion,
#: so that a run against the virtual machine equals the simulated run to the last bit)
_SI = {"1/min": "1/s", "mm": "m", "bar": "Pa", "s": "s", None: None}


def _unit(unit: str | None, si: bool) -> str | None:
    return _SI[unit] if si else unit

#: a shot: (cycle j, feedforward in SI) → the recorded arrays in SI (x, p, u, u_r, time, n), or None: no shot
Shot = Callable[[int, np.ndarray], Mapping[str, np.ndarray] | None]


def campaign_shot(campaign) -> tuple[Shot, Callable[[], None], int, float]:
    """The shot of ``campaign``'s plant FMU, as the simulated run would run cycle j; (shot, close, N, duration)."""
    from ilc.loop.controller import SwitchedController
    from ilc.loop.reference import references
    from ilc.loop.trial import run_trial
    from ilc.plant.factory import open_plant
    from ilc.runs.runner import noise_for, plant_parameters

    if campaign.plant.kind != "fmu":
        raise MachineError(f"{campaign.source}: expected a campaign whose plant is an FMU (the machine to "
                           f"simulate), found plant.kind {campaign.plant.kind}")
    ref = references(campaign)
    c = campaign.controller
    ctl = SwitchedController(c.K_px, c.K_pp, campaign.switch.sp, c.u_min, c.u_max)
    plant = open_plant(campaign.plant, ref.T_a)
    motor = "n" if "n" in plant.record_names else None

    def shot(j: int, u_ff: np.ndarray):
        trial = run_trial(plant, ctl, ref.t, ref.w_x, ref.w_p, u_ff, parameters=plant_parameters(campaign, j),
                          noise=noise_for(campaign, j), cycle=j)
        out = {"x": trial.x, "p": trial.p, "u": trial.u, "u_r": trial.u_r, "time": ref.t,
               "status": 0 if trial.ok else 1}
        if motor:
            out["n"] = trial.extras[motor]
        return out

    return shot, plant.close, ref.N, campaign.trajectories.duration


@dataclass
class ServerSecurity:
    """How the virtual machine secures its endpoint."""

    certificate: Path | None = None      #: its certificate (DER)
    private_key: Path | None = None      #: its key (PEM)
    policy: str = "Basic256Sha256"       #: or "None" (insecure: tests of the refusal only)
    users: dict[str, str] = field(default_factory=dict)   #: user → password; empty = anonymous allowed


class VirtualMachine:
    """The OPC UA server; :meth:`start` runs it in a thread, :meth:`stop` ends it (both return when done)."""

    def __init__(self, shot: Shot, N: int, endpoint: str = "opc.tcp://127.0.0.1:4840/ilc",
                 security: ServerSecurity | None = None, realtime: float | None = None,
                 on_shot: Callable[[int, int], None] | None = None, si: bool = False):
        self.shot, self.N, self.endpoint, self.si = shot, N, endpoint, si
        self.security = security or ServerSecurity()
        self.realtime = realtime          #: pace each shot at this duration (s), None = as fast as it computes
        self.on_shot = on_shot            #: called with (cycle, counter) after each shot
        self.counter = 0                  #: shots completed
        self.last_error: BaseException | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._server = None
        self._stopping: asyncio.Event | None = None
        self._ready = threading.Event()
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="ilc-shot")   # the FMU lives in one thread

    # -- life -------------------------------------------------------------------------------
    def start(self, timeout: float = 30.0) -> "VirtualMachine":
        self._ready.clear()
        self.last_error = None
        self._thread = threading.Thread(target=self._run_thread, name="ilc-virtual-machine", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            raise MachineError(f"{self.endpoint}: the virtual machine did not start within {timeout:g} s")
        if self.last_error is not None:
            raise MachineError(f"{self.endpoint}: the virtual machine did not start: {self.last_error}")
        return self

    def stop(self, timeout: float = 10.0) -> None:
        if self._loop is not None and self._stopping is not None and self._thread and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._stopping.set)
            self._thread.join(timeout)

    def close(self) -> None:
        self.stop()
        self._pool.shutdown(wait=True)

    def __enter__(self) -> "VirtualMachine":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def serve_forever(self, on_ready=None) -> None:
        """In the foreground until Ctrl-C; ``on_ready()`` once the server listens."""
        try:
            asyncio.run(self._main(on_ready))
        finally:
            self._pool.shutdown(wait=True)

    def _run_thread(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as exc:    # reported by start() or seen by the tests
            self.last_error = exc
            self._ready.set()

    # -- the server -------------------------------------------------------------------------
    async def _main(self, on_ready=None) -> None:
        server = await self._build()
        self._loop = asyncio.get_running_loop()
        self._stopping = asyncio.Event()
        async with server:
            self._ready.set()
            if on_ready is not None:
                on_ready()
            watcher = asyncio.create_task(self._watch())
            try:
                await self._stopping.wait()
            finally:
                watcher.cancel()
                try:
                    await watcher
                except (asyncio.CancelledError, Exception):
                    pass

    async def _build(self):
        from asyncua import Server, ua
        from asyncua.server.user_managers import UserManager

        server = Server()
        await server.init()
        server.set_endpoint(self.endpoint)
        server.set_server_name("ilc virtual machine")
        await server.set_application_uri(SERVER_URI)
        sec = self.security
        if sec.policy == "None":
            server.set_security_policy([ua.SecurityPolicyType.NoSecurity])
        else:
            await server.load_certificate(str(sec.certificate))
            await server.load_private_key(str(sec.private_key))
            server.set_security_policy([getattr(ua.SecurityPolicyType, f"{sec.policy}_SignAndEncrypt")])
        if sec.users:
            users = dict(sec.users)

            class _Users(UserManager):
                def get_user(self, iserver, username=None, password=None, certificate=None):
                    from asyncua.crypto.permission_rules import User, UserRole

                    if username in users and password == users[username]:
                        return User(role=UserRole.User)
                    return None

            server.iserver.user_manager = _Users()
            server.set_security_IDs(["Username"])
        idx = await server.register_namespace(NAMESPACE)
        parent = server.nodes.objects
        self.nodes = {}
        for name, (kind, unit, length) in NODES.items():
            unit = _unit(unit, self.si)
            n = {"N": self.N, "N+1": self.N + 1, None: 0}[length]
            start = self.counter if kind == "shot_counter" else 0     # the counter survives a restart
            value = ua.Variant([0.0] * n, ua.VariantType.Double) if length else ua.Variant(start, ua.VariantType.Int32)
            var = await parent.add_variable(ua.NodeId(name, idx), ua.QualifiedName(name, idx), value)
            if kind in ("feedforward", "ready", "cycle", "approved"):
                await var.set_writable()
            if unit is not None:
                eu = ua.EUInformation(NamespaceUri="http://www.opcfoundation.org/UA/units/un/cefact",
                                      UnitId=_unece_int(_UNECE[unit]), DisplayName=ua.LocalizedText(unit),
                                      Description=ua.LocalizedText(unit))
                await var.add_property(ua.NodeId(f"{name}.EngineeringUnits", idx),   # browse name 0:EngineeringUnits
                                       ua.QualifiedName("EngineeringUnits", 0), eu)
            self.nodes[kind] = var
        self._server = server
        return server

    async def _watch(self) -> None:
        """The controller program: a new request (IlcFeedforwardReady) → one shot."""
        from asyncua import ua

        from asyncua.common.callback import CallbackType

        loop = asyncio.get_running_loop()
        ready, seen = self.nodes["ready"], 0
        written = asyncio.Event()     # a client wrote a node: look at the request (no busy polling)
        self._server.subscribe_server_callback(CallbackType.PostWrite, lambda event, _: written.set())
        while True:
            j = int(await ready.read_value())
            if j == seen or j <= 0:
                try:
                    await asyncio.wait_for(written.wait(), 0.5)
                except asyncio.TimeoutError:
                    pass
                written.clear()
                continue
            seen, request = j, j
            j = int(await self.nodes["cycle"].read_value()) or request
            t0 = time.monotonic()
            u_ff = np.asarray(await self.nodes["feedforward"].read_value(), float) * _SCALE[_unit("1/min", self.si)]
            out = await loop.run_in_executor(self._pool, self.shot, j, u_ff)
            if out is None:      # a shot that never comes
                continue
            if self.realtime:
                await asyncio.sleep(max(0.0, self.realtime - (time.monotonic() - t0)))
            for key, values in out.items():
                node = self.nodes.get(key)
                if node is None or key == "status":
                    continue
                unit = _unit(next(u for k, u, _ in NODES.values() if k == key), self.si)
                # straight into the address space (no Write service on the server's own side)
                await self._server.write_attribute_value(node.nodeid, ua.DataValue(ua.Variant(
                    (np.asarray(values, float) / _SCALE[unit]).tolist(), ua.VariantType.Double)))
            await self.nodes["status"].write_value(ua.Variant(int(out.get("status", 0)), ua.VariantType.Int32))
            await self.nodes["shot_cycle"].write_value(ua.Variant(request, ua.VariantType.Int32))
            self.counter += 1
            await self.nodes["shot_counter"].write_value(ua.Variant(self.counter, ua.VariantType.Int32))
            if self.on_shot is not None:
                self.on_shot(j, self.counter)


def _unece_int(code: str) -> int:
    """The UNECE common code as OPC UA's UnitId integer (Part 8: the characters packed into 24 bits)."""
    out = 0
    for ch in code.upper():
        out = (out << 8) | ord(ch)
    return out


def node_map(si: bool = False, endpoint_namespace: str = NAMESPACE) -> dict:
    """The node map of the virtual machine, as a campaign's ``plant.nodes`` would write it."""
    nodes: dict = {"record": {}}
    for name, (kind, unit, _) in NODES.items():
        unit = _unit(unit, si)
        entry = {"node": f"nsu={endpoint_namespace};s={name}"} | ({"unit": unit} if unit else {})
        if kind == "n":
            nodes["record"]["n"] = entry
        else:
            nodes[kind] = entry
    return nodes


def serve(campaign_path: Path, endpoint: str, realtime: bool = False, pki: Path = Path("pki"),
          si: bool = False, users_env: str | None = None, say: Callable[[str], None] = print) -> None:
    """``ilc machine serve``: the campaign's plant FMU as a machine, in the foreground until Ctrl-C.

    The certificates are made in ``pki`` on first use (the server's, and one
    for the workbench to use); ``users_env`` = a prefix: the one user
    ``<PREFIX>_USER`` with ``<PREFIX>_PASSWORD`` (from the environment) is
    required instead of anonymous sessions.
    """
    import os

    from ilc.runs.session import prepare

    from .security import fingerprint, make_pki, certificate_der

    host = endpoint.split("//", 1)[-1].split(":", 1)[0].split("/", 1)[0]
    if host not in ("127.0.0.1", "localhost", "::1", "[::1]"):
        say(f"note: serving on {host}; anything on that network can reach the virtual machine")
    campaign = prepare(campaign_path)
    shot, close, N, duration = campaign_shot(campaign)
    files = make_pki(Path(pki))
    users = {}
    if users_env:
        names = (f"{users_env}_USER", f"{users_env}_PASSWORD")
        if not all(os.environ.get(n) for n in names):
            raise MachineError(f"--users-env {users_env}: expected {' and '.join(names)} in the environment")
        users = {os.environ[names[0]]: os.environ[names[1]]}
    vm = VirtualMachine(shot, N, endpoint, ServerSecurity(files["server_cert"], files["server_key"], users=users),
                        realtime=duration if realtime else None, si=si,
                        on_shot=lambda j, c: say(f"shot {c}: cycle {j} done"))

    def listening():     # said once the server listens: a client started on these words connects
        say(f"virtual machine of {campaign.name} ({N} samples, {duration:g} s per shot"
            f"{', paced in real time' if realtime else ''}) on {endpoint}")
        say(f"  server certificate {files['server_cert']} (sha256 {fingerprint(certificate_der(files['server_cert']))}): "
            "put it in the campaign's plant.security.trust")
        say(f"  a certificate for the workbench: {files['client_cert']}, key {files['client_key']}")
        say("  Ctrl-C stops it")

    try:
        vm.serve_forever(on_ready=listening)
    except KeyboardInterrupt:
        say("stopped")
    finally:
        close()
