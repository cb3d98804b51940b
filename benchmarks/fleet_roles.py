"""The processes a fleet benchmark starts: plain agents, the fleet's observer, and raw Zenoh peers.

The agents are plain `python -m agents` processes (`agent_cmd`), unchanged: nothing of the code under
test is wrapped or replaced, everything is measured from outside (the observer, /proc, the agents'
stats replies). The observer is `fleet_observer.py` (`observer_cmd`). The raw roles are run by
`bench_fleet.py` as `python benchmarks/fleet_roles.py ROLE ...` (`role_cmd`); each runs until SIGINT
or SIGTERM and then writes what it measured to the JSON file `--out` (atomically: the parent polls
for it).

- rawpub / rawsub: one plain zenoh-python publisher and subscriber of a msgpack dict of the size
  of a state, at 20 Hz with the agents' state QoS; the subscriber takes it with a plain callback
  and through a RingChannel drained every 10.02 ms.
- rawpeer: one of N plain zenoh-python peers all-to-all: the fleet's traffic with nothing of ours.

Every session listens and connects on 127.0.0.1 only, with multicast and gossip scouting off.
`tree` (a checkout of this repository, `compare.py`) makes an agent run that checkout's code:
`python -P -m agents` with PYTHONPATH set to it, so neither the working directory nor the installed
package comes first (`tree_env`).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from harness import write_json

RING_PERIOD_S = 0.01002  # raw ring-drain loop period (see role_rawsub)


def _stop_event() -> threading.Event:
    """An event set by SIGINT or SIGTERM: every role's loop ends on it and writes its figures."""
    stop = threading.Event()

    def _on(_s: int, _f: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, _on)
    signal.signal(signal.SIGTERM, _on)
    return stop


def raw_config(listen: str | None, connect: list[str]) -> Any:
    """A plain peer's Zenoh config: the loopback endpoints given (no listener without one), scouting off."""
    import zenoh

    cfg: dict[str, Any] = {
        "mode": "peer",
        "connect": {"endpoints": connect},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    # No listen endpoint given: none at all (a peer's default is tcp/[::]:0, every interface).
    cfg["listen"] = {"endpoints": [listen] if listen else []}
    return zenoh.Config.from_json5(json.dumps(cfg))


def _raw_state(seq: int, sender: str = "raw0") -> dict[str, Any]:
    """A msgpack dict with the fields (and about the size) of the agents' StateMsg."""
    return {
        "v": 1,
        "id": sender,
        "seq": seq,
        "t_s": time.time(),
        "pos_m": [1.234567, -2.345678, 1.000123],
        "vel_mps": [0.012345, -0.023456, 0.000123],
        "quat_wxyz": [0.999999, 0.000123, -0.000456, 0.001234],
        "ref_m": [1.3, -2.3, 1.0],
        "target_m": None,
        "radius_m": 1.0,
        "mode": "flying",
        "neighbours": ["uav1", "uav2", "uav3"],
        "cost": 0.123456,
        "cmd_id": None,
        "rejected": 0,
        "deadline_misses": 0,
    }


def _raw_publisher(s: Any, key: str) -> Any:
    """A publisher with the agents' state QoS (docs/contract.md, "Keys"): DROP, DATA_HIGH, express."""
    import zenoh

    return s.declare_publisher(
        key,
        encoding=zenoh.Encoding("application/msgpack"),
        congestion_control=zenoh.CongestionControl.DROP,
        priority=zenoh.Priority.DATA_HIGH,
        express=True,
    )


def role_rawpub(a: argparse.Namespace) -> int:
    import msgpack
    import zenoh

    stop = _stop_event()
    zenoh.init_log_from_env_or("error")
    with zenoh.open(raw_config(a.listen, [])) as s:
        pub = _raw_publisher(s, a.key)
        period, seq, nxt = 1.0 / a.hz, 0, time.monotonic()
        size = 0
        try:
            while not stop.is_set():
                payload = msgpack.packb(_raw_state(seq))
                size = len(payload)
                pub.put(payload)
                seq += 1
                nxt += period
                stop.wait(max(0.0, nxt - time.monotonic()))
        finally:
            pub.undeclare()
        if a.out:
            write_json(a.out, {"sent": seq, "payload_b": size}, None)
    return 0


def role_rawsub(a: argparse.Namespace) -> int:
    import msgpack
    import zenoh
    from zenoh import handlers

    stop = _stop_event()
    zenoh.init_log_from_env_or("error")
    cb_rx: list[tuple[float, float, int]] = []
    ring_rx: list[tuple[float, float, int]] = []

    def on_sample(smp: Any) -> None:
        t = time.time()
        d = msgpack.unpackb(smp.payload.to_bytes())
        cb_rx.append((t, t - d["t_s"], d["seq"]))

    with zenoh.open(raw_config(None, a.connect)) as s:
        cb = s.declare_subscriber(a.key, on_sample)
        ring = s.declare_subscriber(a.key, handlers.RingChannel(1024))
        nxt = time.monotonic()
        try:
            while not stop.is_set():
                while (smp := ring.try_recv()) is not None:
                    t = time.time()
                    d = msgpack.unpackb(smp.payload.to_bytes())
                    ring_rx.append((t, t - d["t_s"], d["seq"]))
                # 10.02 ms, not 10: against the 50 ms publisher the drain phase sweeps all of
                # [0, 10) ms every 5 s, so the figure is not one lucky or unlucky fixed phase
                nxt += RING_PERIOD_S
                late = time.monotonic() - nxt
                if late > 0:
                    nxt += RING_PERIOD_S * math.ceil(late / RING_PERIOD_S)
                else:
                    stop.wait(-late)
        finally:
            cb.undeclare()
            ring.undeclare()
    write_json(a.out, {"callback": cb_rx, "ring10ms": ring_rx}, None)
    return 0


def role_rawpeer(a: argparse.Namespace) -> int:
    """One of N plain zenoh-python peers, all-to-all: the fleet's traffic with nothing of ours in it.

    It listens on its endpoint, connects to every peer started before it (a full mesh without gossip),
    puts the same msgpack state at 20 Hz on `<key>/<id>` (DROP, DATA_HIGH, express, like an agent)
    and takes every other peer's with a plain callback. Every second it writes how many senders it
    has heard, so that the parent can start the window once the mesh is whole.
    """
    import msgpack
    import zenoh

    stop = _stop_event()
    zenoh.init_log_from_env_or("error")
    rx: list[tuple[float, float, str, int]] = []
    lock = threading.Lock()

    def on_sample(smp: Any) -> None:
        t = time.time()
        d = msgpack.unpackb(smp.payload.to_bytes())
        with lock:
            rx.append((t, t - d["t_s"], d["id"], d["seq"]))

    with zenoh.open(raw_config(a.listen, a.connect)) as s:
        sub = s.declare_subscriber(f"{a.key}/*", on_sample, allowed_origin=zenoh.Locality.REMOTE)
        pub = _raw_publisher(s, f"{a.key}/{a.id}")
        period, seq, nxt, report = 1.0 / a.hz, 0, time.monotonic(), time.monotonic()
        try:
            while not stop.is_set():
                pub.put(msgpack.packb(_raw_state(seq, a.id)))
                seq += 1
                if time.monotonic() >= report:
                    with lock:
                        heard = len({r[2] for r in rx[-2000:]})
                    write_json(a.out + ".heard", heard, None)
                    report += 1.0
                nxt += period
                stop.wait(max(0.0, nxt - time.monotonic()))
        finally:
            sub.undeclare()
            pub.undeclare()
    with lock:
        write_json(a.out, {"rx": rx, "sent": seq}, None)
    return 0


# ---- the commands (parent side) ---------------------------------------------------------------
def role_cmd(role: str, *args: str) -> list[str]:
    """The command that runs `role` of this module with its options `args`."""
    return [sys.executable, str(Path(__file__).resolve()), role, *args]


def tree_env(tree: Path | None) -> dict[str, str]:
    """What an agent's environment adds to ours: PYTHONPATH = `tree` (None: the installed package)."""
    return {} if tree is None else {"PYTHONPATH": str(tree)}


def agent_cmd(fleet: str, aid: str, x: float, y: float, listen: str, connect: list[str], *extra: str) -> list[str]:
    """A plain agent, `python -P -m agents`, at (x, y) listening on `listen` and connecting to `connect`.

    `-P`: the working directory is not put first on sys.path, so the code is the installed package's,
    or that of the tree on PYTHONPATH (`tree_env`).
    """
    args = ["--id", aid, "--fleet", fleet, "--x0", f"{x:.3f}", "--y0", f"{y:.3f}", "--listen", listen]
    for c in connect:
        args += ["--connect", c]
    return [sys.executable, "-P", "-m", "agents", *args, *extra]


def observer_cmd(fleet: str, connect: list[str], out: Path, link_json: Path | None = None) -> list[str]:
    """The fleet's observer (`fleet_observer.py`), connecting to `connect`, writing to `out` when it stops."""
    cmd = [sys.executable, str(Path(__file__).resolve().with_name("fleet_observer.py")), "--fleet", fleet]
    for c in connect:
        cmd += ["--connect", c]
    cmd += ["--out", str(out), "--status-every", "0.1"]
    return cmd + (["--link-json", str(link_json)] if link_json else [])


def main(argv: list[str] | None = None) -> int:
    """Run the role named first on the command line until SIGINT or SIGTERM."""
    roles = {"rawpub": role_rawpub, "rawsub": role_rawsub, "rawpeer": role_rawpeer}
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("role", choices=sorted(roles))
    for f in ("--id", "--listen", "--key", "--out"):
        ap.add_argument(f)
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--hz", type=float, default=20.0)
    a = ap.parse_args(argv)
    return roles[a.role](a)


if __name__ == "__main__":
    sys.exit(main())
