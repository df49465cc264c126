"""The OPC UA link to a machine's controller (asyncua), driven synchronously from the runner.

One shot, the handshake the controller's program implements (docs/machine.md):

1. the workbench writes the feedforward table (``nodes.feedforward``, N doubles in its unit);
2. it writes the cycle number ``j`` to ``nodes.ready``: the request;
3. the controller runs the shot with that table, records ``x, p`` (and what
   else is mapped) at the sample time and then raises ``nodes.shot_counter``
   by one; with ``nodes.shot_cycle`` it says which request it answered;
4. the workbench, polling the counter, sees the new value and reads every
   recorded array in one request.

asyncua is asynchronous; the link runs its event loop in a thread of its own
and waits for each call with a time limit, so the runner stays plain and
Ctrl-C is seen between calls.  A lost connection surfaces as
:class:`LinkLost`; :class:`~ilc.machine.plant.MachinePlant` reconnects.
"""

from __future__ import annotations

import asyncio
import threading
import time
from concurrent.futures import TimeoutError as FutureTimeout
from pathlib import Path

import numpy as np

from ilc.campaign.resolved import NodeSpec, OpcuaPlantSpec
from ilc.errors import MachineError

from .security import application_uri, certificate_der, check_trusted, load_credentials, policy_class, trust_list
from .shots import RecordedShot

#: how often the shot counter is read while a shot runs (s)
POLL = 0.001


class LinkLost(Exception):
    """The connection broke during a call (the plant reconnects, within its time limit)."""


class _Loop:
    """An asyncio loop in a daemon thread; :meth:`run` waits for one coroutine with a time limit."""

    def __init__(self):
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, name="ilc-opcua", daemon=True)
        self.thread.start()

    def run(self, coro, timeout: float):
        fut = asyncio.run_coroutine_threadsafe(coro, self.loop)
        try:
            return fut.result(timeout)
        except FutureTimeout:
            fut.cancel()
            raise
        except BaseException:
            fut.cancel()
            raise

    def close(self) -> None:
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(5)
        if not self.thread.is_alive():
            self.loop.close()


def _lost(exc: BaseException) -> bool:
    """Whether ``exc`` means the connection is gone (as opposed to a refusal by the server)."""
    from asyncua import ua

    if isinstance(exc, (ConnectionError, OSError, asyncio.TimeoutError, asyncio.CancelledError, EOFError)):
        return True
    if isinstance(exc, ua.UaStatusCodeError):
        return exc.code in (ua.StatusCodes.BadConnectionClosed, ua.StatusCodes.BadSessionClosed,
                            ua.StatusCodes.BadSecureChannelClosed, ua.StatusCodes.BadSessionIdInvalid,
                            ua.StatusCodes.BadCommunicationError, ua.StatusCodes.BadServerNotConnected)
    return "connection" in str(exc).lower() and "closed" in str(exc).lower()


class OpcuaLink:
    """A connected session to the controller with the campaign's node map resolved and its units checked."""

    def __init__(self, spec: OpcuaPlantSpec, N: int):
        self.spec, self.N = spec, N
        sec = spec.security
        self.secure = sec.policy != "None"
        self.trusted = trust_list(sec.trust) if self.secure else {}
        self.login = load_credentials(sec.credentials)
        self.client = None
        self.nodes: dict[str, object] = {}
        self.types: dict[str, object] = {}
        self._ready: int | None = None      #: the last request written (read once, then counted here)
        self._cycle_written: int | None = None
        self._loop = _Loop()

    # -- connection -------------------------------------------------------------------------
    def connect(self) -> None:
        """Open the session (a one-line :class:`MachineError` when the server is not there or refuses)."""
        t = self.spec.timeouts.connect
        try:
            self._loop.run(self._connect(), t + 1.0)
        except MachineError:
            self._drop()
            raise
        except (FutureTimeout, asyncio.TimeoutError):
            self._drop()
            raise MachineError(f"{self.spec.endpoint}: no answer within {t:g} s (plant.timeouts.connect); "
                               "is the machine's OPC UA server running and reachable?") from None
        except (ConnectionError, OSError) as exc:
            self._drop()
            reason = exc.strerror or type(exc).__name__ if isinstance(exc, OSError) else type(exc).__name__
            raise MachineError(f"{self.spec.endpoint}: not reachable ({reason}); is the machine's OPC UA "
                               "server running, and the endpoint right?") from None
        except Exception as exc:  # asyncua's refusals: bad user, rejected certificate, ...
            self._drop()
            raise MachineError(f"{self.spec.endpoint}: the server refused the session: {_reason(exc)}") from None

    async def _connect(self) -> None:
        from asyncua import Client, ua

        sec, t = self.spec.security, self.spec.timeouts.connect
        client = Client(self.spec.endpoint, timeout=t)
        client.session_timeout = 600_000   # 10 min: a lost client's session does not linger for an hour
        if self.secure:
            mode = getattr(ua.MessageSecurityMode, sec.mode)
            policy = policy_class(sec.policy)
            endpoints = await client.connect_and_get_server_endpoints()
            offered = [e for e in endpoints if e.SecurityPolicyUri == policy.URI and e.SecurityMode == mode]
            if not offered:
                have = sorted({f"{e.SecurityPolicyUri.rsplit('#', 1)[-1]}/{e.SecurityMode.name}" for e in endpoints})
                raise MachineError(f"{self.spec.endpoint}: expected an endpoint with {sec.policy} {sec.mode}, "
                                   f"found {', '.join(have)}")
            server_der = offered[0].ServerCertificate
            check_trusted(server_der, self.trusted, self.spec.endpoint)
            own = certificate_der(Path(sec.certificate))
            client.application_uri = application_uri(own) or client.application_uri
            await client.set_security(policy, own, Path(sec.private_key), server_certificate=server_der, mode=mode)
        if self.login is not None:
            client.set_user(self.login.user)
            client.set_password(self.login.password.reveal())
        await client.connect()
        self.client = client
        try:
            await self._resolve()
        except BaseException:
            await self._close_client()
            raise

    async def _resolve(self) -> None:
        """The node map's NodeIds on this server, each node's data type, and its units checked."""
        from asyncua import ua

        nm = self.spec.nodes
        ns = await self.client.get_namespace_array()
        specs = {k: getattr(nm, k) for k in ("feedforward", "ready", "cycle", "shot_counter", "x", "p", "u", "u_r", "time",
                                             "status", "shot_cycle", "approved") if getattr(nm, k) is not None}
        specs |= {f"record.{k}": v for k, v in nm.record.items()}
        problems = []
        for key, spec in specs.items():
            node = self.client.get_node(_node_id(spec.node, ns, key))
            try:
                self.types[key] = await node.read_data_type_as_variant_type()
            except ua.UaStatusCodeError as exc:
                problems.append(f"nodes.{key}: expected a variable {spec.node} on the server, found {_reason(exc)}")
                continue
            self.nodes[key] = node
            if spec.unit is not None:
                declared = await _engineering_unit(node)
                if declared is not None and not _same_unit(declared, spec.unit, key):
                    problems.append(f"nodes.{key}: the node map says {spec.unit}, the server declares "
                                    f"EngineeringUnits {declared!r} for {spec.node}")
        if problems:
            raise MachineError(f"{self.spec.endpoint}: " + "; ".join(problems))

    def reconnect(self) -> None:
        self._drop()
        self._ready = None        # read again: the controller may have restarted
        self.connect()

    def _drop(self) -> None:
        if self.client is not None:
            try:
                self._loop.run(self._close_client(), 3.0)
            except BaseException:
                pass
        self.client = None

    async def _close_client(self) -> None:
        client, self.client = self.client, None
        if client is None:
            return
        try:
            await asyncio.wait_for(client.disconnect(), 2.0)
        except BaseException:
            client.disconnect_socket()

    def close(self) -> None:
        self._drop()
        self._loop.close()

    # -- one shot ---------------------------------------------------------------------------
    def _call(self, coro, timeout: float | None = None):
        if self.client is None:
            coro.close()
            raise LinkLost("not connected")
        try:
            return self._loop.run(coro, timeout or self.spec.timeouts.connect + 1.0)
        except MachineError:
            raise
        except Exception as exc:
            if _lost(exc) or isinstance(exc, FutureTimeout):
                raise LinkLost(_reason(exc)) from None
            raise MachineError(f"{self.spec.endpoint}: {_reason(exc)}") from None

    def counter(self) -> int:
        return int(self._call(self.nodes["shot_counter"].read_value()))

    def write_feedforward(self, u_si: np.ndarray, j: int | None = None) -> None:
        """Write the table, and the cycle number ``j`` with it (one Write request: their order does not matter)."""
        from asyncua import ua

        nodes, values = [self.nodes["feedforward"]], [self._table(u_si)]
        if j is not None and "cycle" in self.nodes:
            nodes.append(self.nodes["cycle"])
            values.append(ua.Variant(int(j), self.types["cycle"]))
        self._call(self.client.write_values(nodes, values))
        self._cycle_written = j

    def _table(self, u_si):
        from asyncua import ua

        values = (np.asarray(u_si, float) / self.spec.nodes.feedforward.scale).tolist()
        return ua.Variant(values, ua.VariantType.Double)

    def read_feedforward(self) -> np.ndarray:
        """The table the controller holds (a dry run learns from what the machine actually ran)."""
        return np.asarray(self._call(self.nodes["feedforward"].read_value()), float) * self.spec.nodes.feedforward.scale

    def request(self, j: int) -> int:
        """Ask for the shot of cycle ``j``: ``cycle`` = j, then ``ready`` = its value + 1; the request number."""
        from asyncua import ua

        if "cycle" in self.nodes and self._cycle_written != j:     # a dry run wrote no table, nor the cycle
            self._call(self.client.write_values([self.nodes["cycle"]], [ua.Variant(int(j), self.types["cycle"])]))
        if self._ready is None:
            self._ready = int(self._call(self.nodes["ready"].read_value()))
        n = self._ready + 1
        self._call(self.client.write_values([self.nodes["ready"]], [ua.Variant(n, self.types["ready"])]))
        self._ready = n
        return n

    def discard(self, counter: int) -> None:
        """A refused shot needs no clean-up here: the next request asks for a new one."""

    def approved(self) -> int:
        return int(self._call(self.nodes["approved"].read_value()))

    def wait_shot(self, last: int, timeout: float) -> int | None:
        """Poll the shot counter until it differs from ``last``; the new value, or None after ``timeout``."""
        return self._call(self._wait(last, timeout), timeout + self.spec.timeouts.connect + 1.0)

    async def _wait(self, last: int, timeout: float) -> int | None:
        node, end = self.nodes["shot_counter"], time.monotonic() + timeout
        while True:
            c = int(await node.read_value())
            if c != last:
                return c
            if time.monotonic() > end:
                return None
            await asyncio.sleep(POLL)

    def read_shot(self, counter: int, u_ff: np.ndarray) -> RecordedShot:
        """Every recorded array in one Read request, scaled to SI."""
        nm = self.spec.nodes
        keys = [k for k in self.nodes if k not in ("feedforward", "ready", "cycle", "shot_counter", "approved")]
        values = self._call(self.client.read_values([self.nodes[k] for k in keys]))
        got = dict(zip(keys, values))

        def arr(key: str, spec: NodeSpec | None):
            return None if spec is None else np.asarray(got[key], float) * spec.scale

        return RecordedShot(
            x=arr("x", nm.x), p=arr("p", nm.p), u_ff=np.asarray(u_ff, float), counter=counter,
            u=arr("u", nm.u), u_r=arr("u_r", nm.u_r), time=arr("time", nm.time),
            status=None if nm.status is None else int(got["status"]),
            cycle=None if nm.shot_cycle is None else int(got["shot_cycle"]),
            record={k: np.asarray(got[f"record.{k}"], float) * v.scale for k, v in nm.record.items()})


def _node_id(text: str, namespaces: list[str], key: str):
    """``nsu=URI;s=Name`` → ``ns=<index>;s=Name`` on this server (``ns=..`` as written)."""
    from asyncua import ua

    if text.startswith("nsu="):
        uri, _, rest = text[4:].partition(";")
        if uri not in namespaces:
            raise MachineError(f"nodes.{key}: expected the namespace {uri} on the server, found "
                               f"{', '.join(namespaces[1:]) or 'none besides the standard one'}")
        text = f"ns={namespaces.index(uri)};{rest}"
    try:
        return ua.NodeId.from_string(text)
    except Exception:
        raise MachineError(f"nodes.{key}: expected a NodeId such as ns=2;s=Name, found {text!r}") from None


async def _engineering_unit(node) -> str | None:
    """The unit a node declares (its EngineeringUnits property's display name), None if it declares none."""
    from asyncua import ua

    try:
        prop = await node.get_child("0:EngineeringUnits")
        eu = await prop.read_value()
    except ua.UaStatusCodeError:
        return None
    text = getattr(getattr(eu, "DisplayName", None), "Text", None)
    return text or None


def _same_unit(declared: str, mapped: str, key: str) -> bool:
    from ilc.campaign import unit_scale
    from ilc.campaign.quantities import UREG, QuantityProblem

    try:
        if not UREG.Quantity(1.0, declared).dimensionality == UREG.Quantity(1.0, mapped).dimensionality:
            return False
        a, b = unit_scale(declared, None), unit_scale(mapped, None)
    except (QuantityProblem, Exception):
        return False
    return abs(a - b) <= 1e-12 * max(abs(a), abs(b))


def _reason(exc: BaseException) -> str:
    from asyncua import ua

    if isinstance(exc, ua.UaStatusCodeError):
        try:
            return f"{ua.StatusCode(exc.code).name}"
        except Exception:
            return str(exc)
    return str(exc) or type(exc).__name__
