"""A fleet split over two "hosts" (network namespaces) forms one formation across them.

The test builds the hosts itself: two network namespaces joined by a veth pair on a private /24,
each with only `lo` and its veth end (no route anywhere else; multicast scouting is off in every
config), a `swarm router` in each (router B joins router A over the veth) and two agents in each,
clients of their own host's router. Nothing of the fleet is reachable from the test's own
namespace, so every query and command is made from inside the namespaces: by a small operator
process in each (a `swarm.Fleet` client of the local router, driven over a pipe) and by
`swarm target` run in host B.

What it proves: liveliness, state publications, stats queries and fleet commands cross the
router-to-router link both ways; an operator on either host sees the whole fleet; and the agents
of the two hosts plan *with each other*: 4 agents around one target at dd_ip = 1 m with
dd_ij = sqrt(2) m settle into the square inscribed in that circle, placed so that every side of
the square joins an agent of host A to one of host B (the two diagonals, 2 m, join agents of the
same host). With 4 agents every pair cannot be at dd_ij (paper 4.4's all-pairs formation error
is for 3), so the square is checked side by side, with paper 4.4's 0.1 m tolerance.

The second test cuts the link between the two routers (host A's veth down) for 5 s while the
agents fly to their target, then brings it up: each host's agents report the cut in their health
and the other host leaves liveliness; the separation of all 4 agents at every instant is taken from
every state both operators heard; after the cut the fleet is one again and the square re-forms.

Every router and agent is started through the package's pytest plugin (`swarm_fleet(0)`: an empty
fleet with a unique name whose `spawn` puts each process in its own group, stops them all by pid at
the end and attaches their log tails to a failing test's report), run in a namespace by `ip netns exec`.

Where the machine does not allow it (not root, no `ip`, namespaces or veth refused), it skips
with the reason.
"""

from __future__ import annotations

import bisect
import itertools
import json
import math
import os
import random
import select
import shutil
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from swarm.bus.zenoh_config import router_config
from swarm.run.process_groups import signal_group, stop_groups
from swarm.testing import SwarmFleet

pytestmark = [pytest.mark.integration]

PORT = 7447  # each namespace has its own port space: a fixed port cannot collide with anything
DD_IJ_M = math.sqrt(2.0)  # the side of the square inscribed in a circle of radius 1 m
RADIUS_M = 1.0
DIAGONAL_M = 2.0 * RADIUS_M
C_M = 0.8  # the planner's safety distance c (PlannerParams default)
TOL_M = 0.1  # paper 4.4's formation and target tolerance (test_fleet, launch of paper-4.4)
TARGET = (0.5, 0.3)
# Corners of a 2.4 m square, hosts alternating: each agent starts within range_m = 3 m of both agents
# of the other host (2.4 m) and out of range of its own host's other agent (3.4 m diagonal).
START = {
    "a": {"ua0": (-1.2, -1.2), "ua1": (1.2, 1.2)},
    "b": {"ub0": (1.2, -1.2), "ub1": (-1.2, 1.2)},
}
HOST_OF = {aid: host for host, agents in START.items() for aid in agents}
ALL = set(HOST_OF)

# The operator inside a namespace: a Fleet client of the local router answering one JSON line per
# request line on stdin (a process per query would cost a Python start-up each time). After "record"
# it keeps every state it hears (20 Hz per agent); "recorded" hands them over and forgets them.
OPERATOR = r"""
import json, sys, threading
from swarm.cli import state_row
from swarm.client.fleet import Fleet

fleet = Fleet.connect(fleet=sys.argv[1], connect=[sys.argv[2]])
rows, lock = [], threading.Lock()


def on_state(s):  # every state heard on this host: (t_s, id, x, y, mode, late, lost)
    h = s.health
    with lock:
        rows.append((s.t_s, s.id, s.pos_m[0], s.pos_m[1], s.mode, h.late if h else 0, h.lost if h else 0))


print(json.dumps("ready"), flush=True)
try:
    for line in sys.stdin:
        op = json.loads(line)
        if op == "members":
            out = fleet.members(timeout_s=1.0)
        elif op == "states":
            out = {a: state_row(s) for a, s in fleet.states(timeout_s=1.0).items()}
        elif op == "record":
            fleet.subscribe(on_state)
            out = "recording"
        elif op == "recorded":
            with lock:
                out, rows[:] = list(rows), []
        else:
            out = {a: {k: s[k] for k in ("members", "heard")} for a, s in fleet.stats(timeout_s=1.0).items()}
        print(json.dumps(out), flush=True)
except KeyboardInterrupt:  # the test's cleanup: SIGINT to the group
    pass
finally:
    fleet.close()
"""


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)


@dataclass
class Host:
    ns: str
    addr: str
    veth: str

    @property
    def router(self) -> str:
        return f"tcp/{self.addr}:{PORT}"


@pytest.fixture
def hosts() -> Iterator[dict[str, Host]]:
    """Two namespaces `zs-<hex>-a` / `-b` joined by a veth pair; deleted whatever happens."""
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root (ip netns add)")
    if shutil.which("ip") is None:
        pytest.skip("no `ip` command (iproute2) to create network namespaces")
    tag = uuid.uuid4().hex[:8]
    subnet = f"10.213.{random.randint(1, 254)}"
    # interface names stop at 15 characters: zs<8 hex><a|b> is 11
    hs = {h: Host(f"zs-{tag}-{h}", f"{subnet}.{i}", f"zs{tag}{h}") for i, h in ((1, "a"), (2, "b"))}
    created: list[str] = []
    try:
        for h in hs.values():
            r = _ip("netns", "add", h.ns)
            if r.returncode != 0:
                pytest.skip(f"cannot create a network namespace: ip netns add: {r.stderr.strip()}")
            created.append(h.ns)
        a, b = hs["a"], hs["b"]
        r = _ip("link", "add", a.veth, "netns", a.ns, "type", "veth", "peer", "name", b.veth, "netns", b.ns)
        if r.returncode != 0:
            pytest.skip(f"cannot create a veth pair between namespaces: ip link add: {r.stderr.strip()}")
        for h in hs.values():
            for cmd in (
                ("addr", "add", f"{h.addr}/24", "dev", h.veth),
                ("link", "set", "lo", "up"),  # each router's agents and operator reach it on its host's address
                ("link", "set", h.veth, "up"),
            ):
                r = _ip("-n", h.ns, *cmd)
                assert r.returncode == 0, f"ip -n {h.ns} {' '.join(cmd)}: {r.stderr}"
        yield hs
    finally:
        for ns in created:  # the veth pair goes with its namespaces
            _ip("netns", "delete", ns)


class Operator:
    """The OPERATOR script in one namespace, asked over its pipes (with a deadline on every answer)."""

    def __init__(self, proc: subprocess.Popen[bytes]) -> None:
        self.proc = proc
        self._buf = b""

    def read(self, timeout_s: float) -> Any:
        deadline = time.monotonic() + timeout_s
        assert self.proc.stdout is not None
        fd = self.proc.stdout.fileno()
        while b"\n" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                pytest.fail(f"operator process gave no answer within {timeout_s:g} s")
            chunk = os.read(fd, 65536)
            if not chunk:
                pytest.fail(f"operator process ended (exit {self.proc.wait()})")
            self._buf += chunk
        line, self._buf = self._buf.split(b"\n", 1)
        return json.loads(line)

    def ask(self, op: str) -> Any:
        assert self.proc.stdin is not None
        self.proc.stdin.write(json.dumps(op).encode() + b"\n")
        self.proc.stdin.flush()
        return self.read(10.0)


@dataclass
class Cluster:
    """Every process the test starts, each in its own process group; all stopped by pid at the end.

    Routers and agents belong to `fleet` (the plugin's harness); the operators and the short-lived
    commands, which the test talks to over pipes, are in `procs`.
    """

    hosts: dict[str, Host]
    fleet: SwarmFleet
    procs: list[subprocess.Popen[bytes]] = field(default_factory=list)
    t0: float = 0.0  # when the first router was started (time.monotonic)

    @property
    def tmp(self) -> Path:
        return self.fleet.tmp_dir

    def in_ns(self, host: str, *argv: str) -> list[str]:
        return ["ip", "netns", "exec", self.hosts[host].ns, *argv]  # ip execs argv: same pid, same group

    def spawn(self, host: str, name: str, *argv: str) -> Path:
        self.fleet.spawn(name, self.in_ns(host, sys.executable, *argv))
        return self.tmp / f"{name}.log"

    def router(self, host: str, *connect: str, lease_ms: int | None = None) -> Path:
        # --insecure: a router without keys listens only on loopback unless told; the veth is the test's own
        argv = ["-m", "swarm.cli", "router", "--listen", self.hosts[host].router, "--insecure"]
        if lease_ms is not None:
            argv += ["--lease-ms", str(lease_ms)]
        for ep in connect:
            argv += ["--connect", ep]
        return self.spawn(host, f"router-{host}", *argv)

    def agent(self, host: str, aid: str, x0: float, y0: float, config: Path) -> None:
        argv = ["-m", "agents", "--id", aid, "--fleet", self.fleet.fleet_name, "--x0", str(x0), "--y0", str(y0)]
        argv += ["--mode", "client", "--connect", self.hosts[host].router, "--config", str(config), "-v"]
        self.spawn(host, aid, *argv)

    def operator(self, host: str) -> Operator:
        with open(self.tmp / f"operator-{host}.log", "wb") as err:
            proc = subprocess.Popen(
                self.in_ns(host, sys.executable, "-c", OPERATOR, self.fleet.fleet_name, self.hosts[host].router),
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=err,
                start_new_session=True,
            )
        self.procs.append(proc)
        op = Operator(proc)
        assert op.read(30.0) == "ready"
        return op

    def run(self, host: str, *argv: str, timeout_s: float = 30.0) -> tuple[int, str, str]:
        """A short-lived command in `host`, in its own group too (killed as a group on timeout)."""
        proc = subprocess.Popen(
            self.in_ns(host, sys.executable, *argv),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            start_new_session=True,
        )
        self.procs.append(proc)
        try:
            out, err = proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            signal_group(proc, signal.SIGKILL)
            out, err = proc.communicate()
            pytest.fail(f"{' '.join(argv)} in host {host} took over {timeout_s:g} s: {err.decode()[-2000:]}")
        return proc.returncode, out.decode(), err.decode()

    def wait_log(self, log: Path, text: str, what: str) -> None:
        self.fleet.wait_until(lambda: log.exists() and text in log.read_text(errors="replace"), 30.0, what)

    def close(self) -> None:
        """The operators first (they are clients of the routers), then the fleet's routers and agents.

        An operator ends at the end of its input; SIGTERM, then SIGKILL, is for one that does not
        (SIGINT would not do: a process started in the background inherits it ignored).
        """
        for p in self.procs:
            if p.stdin is not None:
                p.stdin.close()
        deadline = time.monotonic() + 2.0
        for p in self.procs:
            try:
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        stop_groups(self.procs, 3.0)  # what did not end with its input
        for p in self.procs:
            for pipe in (p.stdout, p.stderr):
                if pipe is not None:
                    pipe.close()
        self.fleet.close()

    def operator_logs(self) -> str:
        return "\n".join(
            f"----- {p.name}\n{p.read_text(errors='replace')[-3000:]}" for p in sorted(self.tmp.glob("operator-*.log"))
        )


@pytest.fixture
def cluster(hosts: dict[str, Host], swarm_fleet: Callable[..., SwarmFleet]) -> Iterator[Cluster]:
    c = Cluster(hosts, swarm_fleet(0))  # an empty fleet: a unique name, a log folder, process-group cleanup
    try:
        yield c
    finally:
        c.close()  # before `hosts` deletes the namespaces the processes live in
        print(c.operator_logs())  # shown only when the test failed (the plugin attaches the fleet's logs)


def _veth_bytes(h: Host) -> tuple[int, int]:
    """(rx, tx) bytes of the host's veth end so far."""
    r = _ip("-n", h.ns, "-s", "-j", "link", "show", "dev", h.veth)
    assert r.returncode == 0, r.stderr
    st = json.loads(r.stdout)[0]["stats64"]
    return st["rx"]["bytes"], st["tx"]["bytes"]


def _square_errors(states: dict[str, dict[str, Any]], target: tuple[float, float]) -> tuple[float, float]:
    """(formation error, target error): the worst side/diagonal deviation, the worst |d_ip - dd_ip|."""
    pos = {a: s["pos_m"][:2] for a, s in states.items()}
    form = 0.0
    for i, j in itertools.combinations(sorted(pos), 2):
        want = DD_IJ_M if HOST_OF[i] != HOST_OF[j] else DIAGONAL_M  # sides cross hosts, diagonals do not
        form = max(form, abs(math.dist(pos[i], pos[j]) - want))
    tgt = max(abs(math.dist(p, target) - RADIUS_M) for p in pos.values())
    return form, tgt


def _min_separation(states: dict[str, dict[str, Any]]) -> float:
    return min(math.dist(s["pos_m"][:2], t["pos_m"][:2]) for s, t in itertools.combinations(states.values(), 2))


def _bring_up(cluster: Cluster, tmp_path: Path, lease_ms: int | None = None) -> dict[str, Operator]:
    """Routers, agents and operators of both hosts up: every member seen from both, all 4 flying.

    `lease_ms`: the routers' lease (how long one waits for the other over the veth before it drops it).
    """
    a = cluster.hosts["a"]
    config = tmp_path / "agent.toml"
    config.write_text(f"[params]\ndd_ij_m = {DD_IJ_M!r}\n")
    cluster.t0 = time.monotonic()
    cluster.wait_log(cluster.router("a", lease_ms=lease_ms), "listening on", "router A to listen")
    log_b = cluster.router("b", a.router, lease_ms=lease_ms)  # B joins A over the veth
    for aid, (x, y) in START["a"].items():
        cluster.agent("a", aid, x, y, config)
    cluster.wait_log(log_b, "listening on", "router B to listen")
    for aid, (x, y) in START["b"].items():
        cluster.agent("b", aid, x, y, config)
    ops = {"a": cluster.operator("a"), "b": cluster.operator("b")}

    # Every member visible from both hosts, and every agent knowing the 3 others (its own host's and the other's).
    for h, op in ops.items():
        cluster.fleet.wait_until(
            lambda op=op: set(op.ask("members")) == ALL, 40.0, f"the operator in host {h} to see {sorted(ALL)}"
        )
    _wait_whole(cluster, ops["b"], 20.0)
    cluster.fleet.wait_until(
        lambda: (st := ops["a"].ask("states")).keys() == ALL and all(s["mode"] == "flying" for s in st.values()),
        30.0,
        "all 4 agents flying",
    )
    return ops


def _wait_whole(cluster: Cluster, op: Operator, timeout_s: float) -> None:
    """Until every agent (asked through `op`) has the 3 others as members."""
    cluster.fleet.wait_until(
        lambda: (st := op.ask("stats")).keys() == ALL and all(set(s["members"]) == ALL - {i} for i, s in st.items()),
        timeout_s,
        "every agent to know the 3 others",
    )


def _target(cluster: Cluster, host: str, target: tuple[float, float]) -> None:
    """`swarm target` from inside `host`; every agent of both hosts must accept it."""
    argv = ["target", str(target[0]), str(target[1]), "--radius", str(RADIUS_M), "--wait", "5", "--json"]
    rc, out, err = cluster.run(
        host, "-m", "swarm.cli", *argv, "--connect", cluster.hosts[host].router, "--fleet", cluster.fleet.fleet_name
    )
    assert rc == 0, err
    assert json.loads(out)["accepted"] == sorted(ALL)


def _wait_square(cluster: Cluster, op: Operator, target: tuple[float, float], timeout_s: float) -> dict[str, Any]:
    """Poll through `op` until the square around `target` holds in 3 polls in a row.

    The separation is checked at every poll (a few per second: a close pass between two polls could
    be missed, a collision could not). Returns {"min_sep", "streak", "last" (the last states)}.
    """
    seen: dict[str, Any] = {"min_sep": math.inf, "streak": 0, "last": {}}

    def formed() -> bool:
        st = op.ask("states")
        if st.keys() != ALL:
            seen["streak"] = 0
            return False
        seen["min_sep"] = min(seen["min_sep"], _min_separation(st))
        ok = max(_square_errors(st, target)) < TOL_M
        seen["streak"] = seen["streak"] + 1 if ok else 0
        seen["last"] = st
        return seen["streak"] >= 3

    cluster.fleet.wait_until(formed, timeout_s, f"the square around {target} (errors < {TOL_M} m)")
    return seen


@pytest.mark.timeout(120)
def test_fleet_split_over_two_hosts_forms_its_formation_across_them(cluster: Cluster, tmp_path: Path) -> None:
    a, b = cluster.hosts["a"], cluster.hosts["b"]
    # The router config the CLI uses: scouting by multicast stays off, so nothing is sent beyond the veth.
    assert router_config(listen=[b.router], connect=[a.router])["scouting"]["multicast"]["enabled"] is False
    ops = _bring_up(cluster, tmp_path)
    t_up = time.monotonic() - cluster.t0
    rx0, tx0 = _veth_bytes(a)

    # The command goes out from host B and must be accepted by the agents of both hosts.
    _target(cluster, "b", TARGET)

    t1 = time.monotonic()
    seen = _wait_square(cluster, ops["a"], TARGET, 30.0)
    st = seen["last"]
    form, tgt = _square_errors(st, TARGET)
    print(f"up in {t_up:.1f} s, formed {time.monotonic() - t1:.1f} s after the target: errors {form:.3f} / {tgt:.3f} m")
    assert seen["min_sep"] > C_M, f"two agents came within {seen['min_sep']:.3f} m (c = {C_M} m)"
    # The agents' states went over the veth, both ways (2 agents x 20 Hz x ~250 B is ~10 kB/s each way).
    rx, tx = _veth_bytes(a)
    assert rx - rx0 > 5000 and tx - tx0 > 5000, f"veth of host A: {rx - rx0} B in, {tx - tx0} B out"
    # Each agent plans with the agents of the other host (its neighbours) and hears their states.
    stats = ops["a"].ask("stats")
    for aid, s in st.items():
        other = {j for j in ALL if HOST_OF[j] != HOST_OF[aid]}
        assert other <= set(s["neighbours"]), f"{aid} plans with {s['neighbours']}, not with {sorted(other)}"
        assert other <= set(stats[aid]["heard"]), f"{aid} hears {stats[aid]['heard']}"


# The partition: routers whose lease is the agents' 3 s, a cut longer than that.
ROUTER_LEASE_MS = 3000
CUT_S = 5.0  # the veth is down this long: each router drops the other, liveliness of the other host goes
MAX_GAP_S = 0.25  # a track is interpolated only between states at most this far apart (20 Hz: 0.05 s)
STEP_S = 0.05


def _tracks(rows: list[list[Any]]) -> dict[str, list[tuple[float, float, float]]]:
    """Each agent's (t_s, x, y), sorted and deduplicated, from the states both operators heard."""
    out: dict[str, set[tuple[float, float, float]]] = {}
    for t, aid, x, y, *_ in rows:
        out.setdefault(aid, set()).add((t, x, y))
    return {aid: sorted(v) for aid, v in out.items()}


def _at(track: list[tuple[float, float, float]], t: float) -> tuple[float, float] | None:
    """The position at `t`, interpolated between the two states around it (None if they are far apart)."""
    k = bisect.bisect_left(track, (t, -math.inf, -math.inf))
    if k == 0 or k == len(track):
        return None
    (t0, x0, y0), (t1, x1, y1) = track[k - 1], track[k]
    if t1 - t0 > MAX_GAP_S:
        return None
    f = (t - t0) / (t1 - t0) if t1 > t0 else 0.0
    return x0 + f * (x1 - x0), y0 + f * (y1 - y0)


def _min_separation_over(
    tracks: dict[str, list[tuple[float, float, float]]], t0: float, t1: float
) -> tuple[float, float, float, tuple[str, ...]]:
    """On [t0, t1]: the smallest distance between two agents, when and which pair, and the share of
    instants at which all 4 positions are known."""
    closest, when, pair, full, n = math.inf, math.nan, (), 0, 0
    t = t0
    while t <= t1:
        pos = {aid: p for aid, tr in tracks.items() if (p := _at(tr, t)) is not None}
        full += len(pos) == len(ALL)
        n += 1
        for (i, p), (j, q) in itertools.combinations(sorted(pos.items()), 2):
            if math.dist(p, q) < closest:
                closest, when, pair = math.dist(p, q), t, (i, j)
        t += STEP_S
    return closest, when, pair, full / max(n, 1)


def _set_link(h: Host, state: str) -> None:
    r = subprocess.run(
        ["ip", "netns", "exec", h.ns, "ip", "link", "set", h.veth, state], capture_output=True, text=True, timeout=10
    )
    assert r.returncode == 0, f"ip link set {h.veth} {state} in {h.ns}: {r.stderr}"


class CloseApproach(Exception):
    """Two agents came within c during or after the partition."""


@pytest.mark.timeout(180)
def test_partition_between_hosts_is_reported_survived_and_healed(cluster: Cluster, tmp_path: Path) -> None:
    """The link between the hosts' routers goes down for 5 s while the fleet flies to a new target.

    Each side sees its own two agents only: their health reports the others late or lost, and once
    the routers' 3 s lease is out the other host's agents leave liveliness. The positions of all 4
    agents come from the states both operators heard (one clock: the namespaces share the kernel's),
    interpolated on a 50 ms grid: no two agents come within c at any instant, across the cut too.
    After the link is up the fleet is one again and the square re-forms around the target.
    """
    a = cluster.hosts["a"]
    ops = _bring_up(cluster, tmp_path, lease_ms=ROUTER_LEASE_MS)
    for op in ops.values():
        assert op.ask("record") == "recording"
    t_rec = time.time()
    # The agents leave their corners for the square around TARGET: they move while partitioned.
    _target(cluster, "a", TARGET)
    _set_link(a, "down")
    t_cut = time.time()
    split = {h: False for h in ops}
    whose = {h: {i for i in ALL if HOST_OF[i] == h} for h in ops}
    while time.time() - t_cut < CUT_S:  # watch each side through the cut
        for h, op in ops.items():
            if not split[h] and set(op.ask("members")) == whose[h]:
                st = op.ask("stats")  # and each agent's own view: its host's other agent only
                split[h] = st.keys() == whose[h] and all(set(s["members"]) == whose[h] - {i} for i, s in st.items())
    _set_link(a, "up")
    t_heal = time.time()
    assert all(split.values()), f"liveliness split by host during the cut: {split}"

    for h, op in ops.items():
        cluster.fleet.wait_until(lambda op=op: set(op.ask("members")) == ALL, 30.0, f"host {h} to see all 4 again")
    _wait_whole(cluster, ops["a"], 20.0)
    t_whole = time.time()
    seen = _wait_square(cluster, ops["b"], TARGET, 45.0)
    t_end = time.time()
    rows = [r for op in ops.values() for r in op.ask("recorded")]
    (tmp_path / "states.json").write_text(json.dumps({"cut": [t_cut, t_heal], "rows": rows}))  # for a post-mortem

    # Health during the cut, as each agent's own host heard it: the others late (then lost, or gone).
    for aid in sorted(ALL):
        mine = [r for r in rows if r[1] == aid and t_cut + 1.0 <= r[0] <= t_heal]
        assert mine, f"no state of {aid} heard on its own host during the cut"
        assert any(r[5] + r[6] > 0 for r in mine), f"{aid}'s health never reported the cut (late, lost)"
    closest, when, pair, coverage = _min_separation_over(_tracks(rows), t_rec, t_end)
    form, tgt = _square_errors(seen["last"], TARGET)
    print(
        f"cut {t_heal - t_cut:.1f} s; whole again {t_whole - t_heal:.1f} s and formed {t_end - t_heal:.1f} s after"
        f" the link came up (errors {form:.3f} / {tgt:.3f} m); min separation {closest:.3f} m over"
        f" {t_end - t_rec:.1f} s ({'-'.join(pair)}, {when - t_cut:+.1f} s from the cut), all 4 known at"
        f" {100 * coverage:.0f} % of the instants"
    )
    assert coverage > 0.9, f"all 4 positions known at only {100 * coverage:.0f} % of the instants"
    if closest <= C_M:
        raise CloseApproach(f"two agents came within {closest:.3f} m (c = {C_M} m): {'-'.join(pair)}")
