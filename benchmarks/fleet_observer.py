"""An observer of a fleet from outside: one plain zenoh-python session, nothing of the package imported.

    python benchmarks/fleet_observer.py --fleet F --connect tcp/127.0.0.1:P1 [--connect ...] --out FILE
                                        [--link-json FILE] [--status-every 0.25]

It connects to every endpoint given (the agents' own listen endpoints: in a peer mesh each agent
sends its states straight to it), subscribes to `swarm/<fleet>/state/**` with a plain callback and to
the fleet's liveliness tokens `swarm/<fleet>/alive/*`, as any Zenoh client may (docs/contract.md, "Keys"). It
declares nothing and is no member. For every state it keeps `(t_rx, t_rx - t_s, id, seq)`: `t_rx` is
`time.time()` at the callback's first line and `t_s` the sender's own clock in the state (same
host), so the latency is the agent's publication path (from the state's time stamp through its put,
Zenoh and the kernel) to a raw subscriber's callback, under the load of the fleet. It also keeps,
per agent, each change of the state's `deadline_misses` counter with its receipt time.

Every `--status-every` s it writes `FILE.status` (atomically): the members (liveliness) and when
each first joined, each agent's last mode and how many of its states were heard, so that a parent
can wait until the fleet flies without a client of its own. On SIGINT or SIGTERM it writes `FILE`
({"rx", "misses", "members"}) before it closes its session. With `--link-json` (a JSON object of Zenoh
config paths and values, e.g. the `transport/link` block of an observer identity) it joins a secure
fleet the same way.

Only the standard library, zenoh and msgpack are imported, so the same observer watches the agents
of any version of the repository (`benchmarks/compare.py`).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import msgpack
import zenoh


def write_atomic(path: Path, data: Any) -> None:
    """`data` as JSON at `path` through a temporary file and a rename (a polling reader never sees half)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data))
    os.replace(tmp, path)


class Observed:
    """What the callbacks saw, under one lock (the callbacks run on Zenoh's threads)."""

    def __init__(self) -> None:
        """Nothing seen yet."""
        self.lock = threading.Lock()
        self.rx: list[tuple[float, float, str, int]] = []
        self.misses: dict[str, list[tuple[float, int]]] = {}  # id -> (t_rx, deadline_misses) at each change
        self.modes: dict[str, str] = {}
        self.heard: dict[str, int] = {}
        self.members: set[str] = set()
        self.joined: dict[str, float] = {}  # id -> when its token first came (time.time())
        self.bad = 0  # payloads that were not a state map

    def on_state(self, sample: Any) -> None:
        """A state: its latency first, then what it says."""
        t = time.time()
        try:
            d = msgpack.unpackb(sample.payload.to_bytes())
            aid, seq, t_s = d["id"], d["seq"], d["t_s"]
        except Exception:  # noqa: BLE001 (anything on the key that is not a state: counted, never fatal)
            with self.lock:
                self.bad += 1
            return
        with self.lock:
            self.rx.append((t, t - t_s, aid, seq))
            self.modes[aid] = d.get("mode", "?")
            self.heard[aid] = self.heard.get(aid, 0) + 1
            dm = d.get("deadline_misses")
            seen = self.misses.setdefault(aid, [])
            if isinstance(dm, int) and (not seen or seen[-1][1] != dm):
                seen.append((t, dm))

    def on_alive(self, sample: Any) -> None:
        """A liveliness token came (PUT) or went (DELETE)."""
        aid = str(sample.key_expr).rsplit("/", 1)[-1]
        with self.lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.members.add(aid)
                self.joined.setdefault(aid, time.time())
            else:
                self.members.discard(aid)

    def status(self) -> dict[str, Any]:
        """The members (and when each first joined), each agent's last mode and states heard, the states so far."""
        with self.lock:
            return {"members": sorted(self.members), "joined": dict(self.joined), "modes": dict(self.modes),
                    "heard": dict(self.heard),
                    "states": len(self.rx), "bad": self.bad, "t": time.time()}

    def result(self) -> dict[str, Any]:
        """Everything kept, for the parent (written once, when the observer stops)."""
        with self.lock:
            return {"rx": list(self.rx), "misses": {k: list(v) for k, v in self.misses.items()},
                    "members": sorted(self.members), "bad": self.bad}


def config(connect: list[str], link_json: Path | None) -> Any:
    """A peer session connecting to `connect`, listening nowhere, multicast and gossip scouting off."""
    cfg = zenoh.Config.from_json5(json.dumps({
        "mode": "peer",
        "connect": {"endpoints": connect},
        "listen": {"endpoints": []},  # none: a peer's default would be tcp/[::]:0, every interface
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }))
    if link_json is not None:
        for path, value in json.loads(link_json.read_text()).items():
            cfg.insert_json5(path, json.dumps(value))
    return cfg


def main(argv: list[str] | None = None) -> int:
    """Observe the fleet until SIGINT or SIGTERM, then write what was seen (see the module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fleet", required=True)
    ap.add_argument("--connect", action="append", default=[], required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--link-json", type=Path, default=None)
    ap.add_argument("--status-every", type=float, default=0.25)
    a = ap.parse_args(argv)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda _s, _f: stop.set())
    zenoh.init_log_from_env_or("error")
    seen = Observed()
    status = a.out.with_name(a.out.name + ".status")
    with zenoh.open(config(a.connect, a.link_json)) as s:
        subs = [
            s.declare_subscriber(f"swarm/{a.fleet}/state/**", seen.on_state),
            s.liveliness().declare_subscriber(f"swarm/{a.fleet}/alive/*", seen.on_alive, history=True),
        ]
        try:
            while not stop.wait(a.status_every):
                write_atomic(status, seen.status())
        finally:
            # The file first: undeclaring and closing the session can take seconds on a loaded host, and
            # the parent waits for the file, not for the process.
            write_atomic(a.out, seen.result())
            for sub in subs:
                sub.undeclare()
    return 0


if __name__ == "__main__":
    sys.exit(main())
