"""The processes a fleet benchmark starts besides plain agents: a probe agent and raw Zenoh peers.

Run by `bench_fleet.py` as `python benchmarks/fleet_roles.py ROLE ...` (the commands come from
`role_cmd`, `probe_cmd` and `agent_cmd` here); each role runs until SIGINT or SIGTERM and then
writes what it measured to the JSON file `--out` (atomically: the parent polls for it).

- probe: a real agent (`agents.live.runtime.AgentRuntime`) with timestamps around its start-up phases
  and at the moment a neighbour's state enters its planner view (`NeighbourTable.update`), and at
  the first line of its state callback, before any code of ours runs on the sample.
- rawpub / rawsub: one plain zenoh-python publisher and subscriber of a msgpack dict of the size
  of a state, at 20 Hz with the agents' state QoS; the subscriber takes it with a plain callback
  and through a RingChannel drained every 10.02 ms.
- rawpeer: one of N plain zenoh-python peers all-to-all: the fleet's traffic with nothing of ours.

Every session listens and connects on 127.0.0.1 only, with multicast and gossip scouting off.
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

T_MAIN = time.time()  # the probe's first phase: the interpreter reached this script
RING_PERIOD_S = 0.01002  # raw ring-drain loop period (see role_rawsub)


def _stop_event() -> threading.Event:
    """An event set by SIGINT or SIGTERM: every role's loop ends on it and writes its figures."""
    stop = threading.Event()

    def _on(_s: int, _f: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, _on)
    signal.signal(signal.SIGTERM, _on)
    return stop


def role_probe(a: argparse.Namespace) -> int:
    """A real agent (AgentRuntime) with timestamps around start-up phases and the planner view."""
    stop = _stop_event()
    phases: dict[str, float] = {"main": T_MAIN}
    from agents.config import load_agent_config
    from agents.live.footprint import lean_zenoh_runtime
    from agents.live.link import LinkOptions
    from agents.live.runtime import AgentRuntime

    lean_zenoh_runtime()  # as `swarm agent` does

    phases["imports"] = time.time()
    # (wall at planner view, latency s, sender, seq, latency s at the state callback's first line)
    rx: list[tuple[float, float, str, int, float]] = []
    entry = threading.local()  # when the callback began, on the thread that runs it

    class ProbeRuntime(AgentRuntime):
        def __init__(self, *args: Any) -> None:
            super().__init__(*args)
            phases["core_built"] = time.time()
            table = self.core.picture.table
            orig_update = table.update

            def update(msg: Any, now_s: float) -> bool:
                t = time.time()
                rx.append((t, t - msg.t_s, msg.id, msg.seq, getattr(entry, "t", t) - msg.t_s))
                return orig_update(msg, now_s)

            table.update = update  # type: ignore[method-assign]
            orig_plan = self.core._plan

            def plan(now_s: float, pos: Any) -> None:
                phases.setdefault("first_plan_start", time.time())
                orig_plan(now_s, pos)
                phases.setdefault("first_plan", time.time())

            self.core._plan = plan  # type: ignore[method-assign]

        def _on_state(self, sample: Any) -> None:
            entry.t = time.time()  # Zenoh's part (and the GIL's) ends here; decode and checks follow
            super()._on_state(sample)

        def start(self, s: Any) -> bool:
            phases["session_open"] = time.time()
            return super().start(s)

        def _late_join(self, s: Any) -> None:
            phases["late_join_start"] = time.time()
            super()._late_join(s)
            phases["late_join_end"] = time.time()

        def _declare_state_key(self, s: Any, cell: Any) -> None:
            super()._declare_state_key(s, cell)
            put = self._pub.put

            def first_put(payload: bytes) -> None:
                phases.setdefault("first_publish", time.time())
                put(payload)

            self._pub = type("Pub", (), {"put": staticmethod(first_put), "undeclare": self._pub.undeclare})()

    cfg = load_agent_config(a.config, id=a.id, fleet=a.fleet, x0_m=a.x0, y0_m=a.y0)
    link = LinkOptions(listen=[a.listen], connect=a.connect or None, keys=a.keys, identity=a.id if a.keys else None)
    rt = ProbeRuntime(cfg, stop, link)
    try:
        code = rt.run()
    finally:
        write_json(
            a.out, {"phases": phases, "rx": rx, "ticks": rt.ticks, "misses": rt.core.counters.deadline_misses}, None
        )
    return code


def raw_config(listen: str | None, connect: list[str]) -> Any:
    """A plain peer's Zenoh config: loopback endpoints given, multicast and gossip scouting off."""
    import zenoh

    cfg: dict[str, Any] = {
        "mode": "peer",
        "connect": {"endpoints": connect},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    if listen:
        cfg["listen"] = {"endpoints": [listen]}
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
    """A publisher with the agents' state QoS (docs/contract.md): DROP, DATA_HIGH, express."""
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


def _place(fleet: str, aid: str, x: float, y: float, listen: str, connect: list[str]) -> list[str]:
    args = ["--id", aid, "--fleet", fleet, "--x0", f"{x:.3f}", "--y0", f"{y:.3f}", "--listen", listen]
    for c in connect:
        args += ["--connect", c]
    return args


def agent_cmd(fleet: str, aid: str, x: float, y: float, listen: str, connect: list[str], *extra: str) -> list[str]:
    """A plain agent, `python -m agents`, at (x, y) listening on `listen` and connecting to `connect`."""
    return [sys.executable, "-m", "agents", *_place(fleet, aid, x, y, listen, connect), *extra]


def probe_cmd(
    fleet: str, aid: str, x: float, y: float, listen: str, connect: list[str], out: Path, *extra: str
) -> list[str]:
    """The probe agent (`role_probe`), as `agent_cmd` with its figures written to `out` when it stops."""
    return role_cmd("probe", *_place(fleet, aid, x, y, listen, connect), "--out", str(out), *extra)


def main(argv: list[str] | None = None) -> int:
    """Run the role named first on the command line until SIGINT or SIGTERM."""
    roles = {"probe": role_probe, "rawpub": role_rawpub, "rawsub": role_rawsub, "rawpeer": role_rawpeer}
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("role", choices=sorted(roles))
    for f in ("--id", "--fleet", "--listen", "--key", "--config", "--out", "--keys"):
        ap.add_argument(f)
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--x0", type=float, default=0.0)
    ap.add_argument("--y0", type=float, default=0.0)
    ap.add_argument("--hz", type=float, default=20.0)
    a = ap.parse_args(argv)
    return roles[a.role](a)


if __name__ == "__main__":
    sys.exit(main())
