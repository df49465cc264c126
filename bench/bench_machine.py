"""The machine in the loop: the OPC UA exchange of one shot, and the learner's time between shots.

* ``machine_exchange_s_N4000``: over localhost OPC UA with SignAndEncrypt
  (Basic256Sha256) to the virtual machine, one shot's exchange as the
  runner does it -- write the 4000-sample feedforward, the handshake
  (request, poll the shot counter), read the recorded arrays (x, p, u, u_r,
  time, n: 4001 or 4000 doubles each) -- with a shot that takes no time, so
  that only the protocol is measured.  Baseline in the same process: one
  read of the shot counter (a single round trip).  Target <= 0.01 s.
  ``machine_exchange_xp_s_N4000``: the same with a controller that records
  only x and p (2 arrays instead of 6).
* ``machine_learning_between_shots_s``: campaigns/paper_auto.yaml (eta auto,
  N = 4000) on the virtual machine: from a received shot to the next
  feedforward written (learning, its checks, the write), the median over
  its cycles; against the cycle's 4 s.

    .venv/bin/python bench/bench_machine.py [--repeat 30] [--cycles 4]
"""

from __future__ import annotations

import argparse
import json
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from measure import RESULTS, ROOT  # noqa: E402


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _campaign(d: Path, base: Path, pki, port: int, cycles: int, only_xp: bool = False) -> Path:
    from ilc.machine.server import node_map

    nodes = node_map()
    if only_xp:     # the least a controller records: x and p (u, u_r are then computed from them)
        nodes = {k: v for k, v in nodes.items() if k not in ("u", "u_r", "time", "record", "approved")}
    spec = {"kind": "opcua", "endpoint": f"opc.tcp://127.0.0.1:{port}/ilc", "nodes": nodes,
            "security": {"certificate": str(pki["client_cert"]), "private_key": str(pki["client_key"]),
                         "trust": [str(pki["server_cert"])]}}
    path = d / "machine.yaml"
    path.write_text(yaml.safe_dump({"name": "bench_machine", "extends": str(base), "plant": spec,
                                    "model": {"fmu": "default"}, "ilc": {"cycles": cycles}, "expect": None}))
    return path


def exchange(pki, d: Path, repeat: int, only_xp: bool = False) -> dict:
    from ilc.campaign import load_campaign
    from ilc.machine.opcua import OpcuaLink
    from ilc.machine.server import ServerSecurity, VirtualMachine

    N = 4000
    rng = np.random.default_rng(0)
    recorded = {"x": rng.random(N + 1) * 0.1, "p": rng.random(N + 1) * 1e7, "u": rng.random(N), "u_r": rng.random(N),
                "time": np.arange(N + 1) * 1e-3, "n": rng.random(N + 1), "status": 0}
    port = _port()
    vm = VirtualMachine(lambda j, u: recorded, N, f"opc.tcp://127.0.0.1:{port}/ilc",
                        ServerSecurity(pki["server_cert"], pki["server_key"])).start()
    try:
        c = load_campaign(_campaign(d, ROOT / "campaigns" / "paper.yaml", pki, port, 1, only_xp))
        link = OpcuaLink(c.plant, N)
        link.connect()
        try:
            u = rng.random(N)

            def one():
                before = link.counter()
                link.write_feedforward(u, 1)
                link.request(1)
                counter = link.wait_shot(before, 5.0)
                return link.read_shot(counter, u)

            for _ in range(3):
                one()
            times, rt = [], []
            for _ in range(repeat):
                t0 = time.perf_counter()
                shot = one()
                times.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                link.counter()
                rt.append(time.perf_counter() - t0)
            assert len(shot.x) == N + 1 and np.allclose(shot.p, recorded["p"])
        finally:
            link.close()
    finally:
        vm.close()
    med, base = statistics.median(times), statistics.median(rt)
    return {"machine_exchange_s_N4000": med, "machine_exchange_min_s": min(times), "machine_exchange_all_s": times,
            "machine_round_trip_s": base, "machine_exchange_over_round_trip": med / base,
            "machine_exchange_security": "Basic256Sha256 SignAndEncrypt"}


def between_shots(pki, d: Path, cycles: int) -> dict:
    import ilc.machine.plant as machine_plant
    from ilc.campaign import load_campaign
    from ilc.machine.server import ServerSecurity, VirtualMachine, campaign_shot
    from ilc.runs.runner import run_campaign

    base = ROOT / "campaigns" / "paper_auto.yaml"
    shot, close, N, duration = campaign_shot(load_campaign(base))
    port = _port()
    vm = VirtualMachine(shot, N, f"opc.tcp://127.0.0.1:{port}/ilc",
                        ServerSecurity(pki["server_cert"], pki["server_key"])).start()
    opened = []
    original = machine_plant.open_machine

    def keep(*a, **k):
        opened.append(original(*a, **k))
        return opened[-1]

    machine_plant.open_machine = keep
    try:
        result = run_campaign(load_campaign(_campaign(d, base, pki, port, cycles)))
    finally:
        machine_plant.open_machine = original
        vm.close()
        close()
    between = opened[0].between
    med = statistics.median(between)
    return {"machine_learning_between_shots_s": med, "machine_learning_between_shots_all_s": between,
            "machine_learning_between_shots_over_cycle": med / duration,
            "machine_learning_campaign": "campaigns/paper_auto.yaml (eta auto, N = 4000)",
            "machine_learning_stopped": result.stopped}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=30)
    ap.add_argument("--cycles", type=int, default=4)
    a = ap.parse_args()
    import logging

    logging.getLogger("asyncua").setLevel(logging.ERROR)
    from ilc.machine.security import make_pki

    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        pki = make_pki(d / "pki")
        out = exchange(pki, d, max(a.repeat, 10))
        print(f"machine_exchange_s_N4000 {out['machine_exchange_s_N4000'] * 1e3:.2f} ms "
              f"({out['machine_exchange_over_round_trip']:.1f} round trips)", flush=True)
        xp = exchange(pki, d, max(a.repeat, 10), only_xp=True)
        out |= {"machine_exchange_xp_s_N4000": xp["machine_exchange_s_N4000"],
                "machine_exchange_xp_over_round_trip": xp["machine_exchange_over_round_trip"]}
        print(f"machine_exchange_xp_s_N4000 {xp['machine_exchange_s_N4000'] * 1e3:.2f} ms (x and p recorded only)",
              flush=True)
        import os

        out["load_average"] = os.getloadavg()
        out |= between_shots(pki, d, a.cycles)
        print(f"machine_learning_between_shots_s {out['machine_learning_between_shots_s']:.3f} s", flush=True)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "machine_loop.json").write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
