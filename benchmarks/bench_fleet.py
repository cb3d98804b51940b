"""Fleet benchmarks: real agent processes over Zenoh on loopback (127.0.0.1 only, multicast off).

Sections (all in one invocation, same machine):
  1. state latency, ours vs raw zenoh-python. "Ours" is measured *inside a real agent loop*: one of
     the N agents is a probe, i.e. `agents.runtime.AgentRuntime` unchanged except that its
     `NeighbourTable.update` is wrapped to record time.time() - t_s when a neighbour's state enters
     the planner view (so the state callback, the lock, late ticks and the pydantic decode are all
     in it); "at cb" is the same up to the state callback's first line, before any code of ours
     runs on the sample. Two raw baselines:
     - a raw pair, in the same window on the same loaded machine: one plain zenoh-python process
       puts a msgpack dict of the same size at 20 Hz (DROP, DATA_HIGH, express) and another receives
       it (a) with a plain callback and (b) through a RingChannel drained every 10 ms;
     - a raw fleet, in a second window while our fleet still flies: N plain zenoh-python peers
       all-to-all at 20 Hz with the same payload and QoS, i.e. the fleet's traffic (each put fanned
       out to N - 1 peers) with nothing of ours in it, taken at the last peer started, against ours
       in the same window. CPU, memory and misses come from the first window only.
     The window is cut in chunks; medians over chunks are reported.
  2. CPU (cpu_times delta over the window, all threads) and RSS per plain `python -m agents`
     process for each fleet size, deadline misses (delta of the `deadline_misses` counter over the
     delta of ticks, 50 Hz) and inbound states per second (counted at the probe agent).
  3. start-up: spawn -> liveliness token, spawn -> first state, spawn -> first plan, numba cache
     cold (fresh NUMBA_CACHE_DIR) and warm (the same dir again), plus a phase breakdown measured
     inside a probe agent.

Run: python benchmarks/bench_fleet.py [--quick] [--sizes 3,10,20] [--seconds 20] [--repeats 3]
Writes benchmarks/results/bench_fleet.json. Every process started here is in its own process group
and is stopped by pid (SIGINT, then SIGKILL after a grace period), whatever happens.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

_T_MAIN = time.time()  # probe phase: the interpreter reached this script
_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(_ROOT))
RESULTS = _ROOT / "benchmarks" / "results" / "bench_fleet.json"
HOST = "127.0.0.1"
RING_PERIOD_S = 0.01002  # raw ring-drain loop period (see role_rawsub)
SPACING_M = 1.7  # grid spacing of the start positions (about dd_ij)


# ================================================================================================
# child roles (run as `python bench_fleet.py --role ...`)
# ================================================================================================
def _stop_event() -> threading.Event:
    stop = threading.Event()

    def _on(_s: int, _f: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, _on)
    signal.signal(signal.SIGTERM, _on)
    return stop


def _write_json(path: str, data: Any) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(data, f)
    os.replace(tmp, path)


def role_probe(a: argparse.Namespace) -> int:
    """A real agent (AgentRuntime) with timestamps around start-up phases and the planner view."""
    stop = _stop_event()
    phases: dict[str, float] = {"main": _T_MAIN}
    from agents.config import load_agent_config
    from agents.footprint import lean_zenoh_runtime
    from agents.runtime import AgentRuntime, LinkOptions

    lean_zenoh_runtime()  # as `swarm agent` does

    phases["imports"] = time.time()
    # (wall at planner view, latency s, sender, seq, latency s at the state callback's first line)
    rx: list[tuple[float, float, str, int, float]] = []
    entry = threading.local()  # when the callback began, on the thread that runs it

    class ProbeRuntime(AgentRuntime):
        def __init__(self, *args: Any) -> None:
            super().__init__(*args)
            phases["core_built"] = time.time()
            table = self.core.table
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
    link = LinkOptions(listen=[a.listen], connect=a.connect or None)
    rt = ProbeRuntime(cfg, stop, link)
    try:
        code = rt.run()
    finally:
        _write_json(a.out, {"phases": phases, "rx": rx, "ticks": rt.ticks, "misses": rt.core.deadline_misses})
    return code


def _raw_config(listen: str | None, connect: list[str]) -> Any:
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
    """A publisher with the agents' state QoS (CONTRACT): DROP, DATA_HIGH, express."""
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
    with zenoh.open(_raw_config(a.listen, [])) as s:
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
            _write_json(a.out, {"sent": seq, "payload_b": size})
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

    with zenoh.open(_raw_config(None, a.connect)) as s:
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
    _write_json(a.out, {"callback": cb_rx, "ring10ms": ring_rx})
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

    with zenoh.open(_raw_config(a.listen, a.connect)) as s:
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
                    _write_json(a.out + ".heard", heard)
                    report += 1.0
                nxt += period
                stop.wait(max(0.0, nxt - time.monotonic()))
        finally:
            sub.undeclare()
            pub.undeclare()
    with lock:
        _write_json(a.out, {"rx": rx, "sent": seq})
    return 0


# ================================================================================================
# process management (parent)
# ================================================================================================
class Procs:
    """Every child process, each in its own process group; `close` stops all of them by pid."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.procs: list[subprocess.Popen[bytes]] = []

    def spawn(self, cmd: list[str], name: str, env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
        log = self.tmp / f"{name}-{len(self.procs)}.log"
        with open(log, "wb") as f:
            p = subprocess.Popen(
                cmd,
                stdin=subprocess.DEVNULL,
                stdout=f,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                env={**os.environ, **(env or {})},
            )
        self.procs.append(p)
        return p

    @staticmethod
    def stop(p: subprocess.Popen[bytes], grace_s: float = 5.0) -> None:
        if p.poll() is not None:
            return
        for sig in (signal.SIGCONT, signal.SIGINT):
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                return
        try:
            p.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait(timeout=5.0)

    def close(self) -> None:
        live = [p for p in self.procs if p.poll() is None]
        for p in live:  # signal all first so they stop in parallel
            try:
                os.killpg(p.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
        for p in live:
            try:
                self.stop(p)
            except (OSError, subprocess.TimeoutExpired) as exc:  # one stuck child must not spare the others
                print(f"could not stop pid {p.pid}: {exc}", file=sys.stderr)
        self.procs.clear()


def wait_for(pred: Callable[[], Any], timeout_s: float, what: str, period_s: float = 0.05) -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        got = pred()
        if got:
            return got
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(period_s)


def wait_file(path: Path, timeout_s: float) -> Any:
    wait_for(path.exists, timeout_s, f"{path.name}")
    return json.loads(path.read_text())


def agent_cmd(fleet: str, aid: str, x: float, y: float, listen: str, connect: list[str], *extra: str) -> list[str]:
    cmd = [sys.executable, "-m", "agents", "--id", aid, "--fleet", fleet, "--x0", f"{x:.3f}", "--y0", f"{y:.3f}"]
    cmd += ["--listen", listen, *extra]
    for c in connect:
        cmd += ["--connect", c]
    return cmd


def probe_cmd(fleet: str, aid: str, x: float, y: float, listen: str, connect: list[str], out: Path) -> list[str]:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--role", "probe", "--id", aid, "--fleet", fleet]
    cmd += ["--x0", f"{x:.3f}", "--y0", f"{y:.3f}", "--listen", listen, "--out", str(out)]
    for c in connect:
        cmd += ["--connect", c]
    return cmd


def sched_ns(pid: int) -> int:
    """Run time of all threads of `pid` from /proc/<pid>/task/*/schedstat (ns, not tick-sampled)."""
    total = 0
    for f in Path(f"/proc/{pid}/task").glob("*/schedstat"):
        try:
            total += int(f.read_text().split()[0])
        except (OSError, ValueError, IndexError):  # a thread ended meanwhile
            pass
    return total


def pct(xs: list[float], q: float) -> float | None:
    if not xs:
        return None
    s = sorted(xs)
    return s[min(len(s) - 1, math.floor(q * len(s)))]


def ms(x: float | None) -> float | None:
    return None if x is None else round(x * 1e3, 3)


def chunked_stats(rows: list[list[Any]], t0: float, t1: float, chunks: int) -> dict[str, Any]:
    """p50/p99 per chunk of [t0, t1) and their medians; rows are (t_rx, latency, ...)."""
    inside = [r for r in rows if t0 <= r[0] < t1]
    per: list[dict[str, float | None]] = []
    w = (t1 - t0) / chunks
    for k in range(chunks):
        lat = [r[1] for r in inside if t0 + k * w <= r[0] < t0 + (k + 1) * w]
        per.append({"p50_ms": ms(pct(lat, 0.5)), "p99_ms": ms(pct(lat, 0.99)), "n": len(lat)})
    allat = [r[1] for r in inside]

    def med(k: str) -> float | None:
        v = [c[k] for c in per if c[k] is not None]
        return round(statistics.median(v), 3) if v else None

    return {
        "p50_ms": med("p50_ms"),
        "p99_ms": med("p99_ms"),
        "pooled": {
            "p50_ms": ms(pct(allat, 0.5)),
            "p99_ms": ms(pct(allat, 0.99)),
            "max_ms": ms(max(allat) if allat else None),
            "n": len(allat),
        },
        "chunks": per,
    }


# ================================================================================================
# sections 1 + 2: one fleet of N
# ================================================================================================
def run_fleet(n: int, seconds: float, chunks: int, tmp: Path, stagger_s: float) -> dict[str, Any]:
    import psutil

    from swarm.fleet import Fleet
    from swarm.transport import free_port

    fleet = f"bench-{uuid.uuid4().hex[:8]}"
    procs = Procs(tmp)
    cols = math.ceil(math.sqrt(n))
    ids = [f"uav{i}" for i in range(n)]
    probe_id = ids[-1]
    probe_out = tmp / f"probe-{fleet}.json"
    raw_out = tmp / f"rawsub-{fleet}.json"
    rawpub_out = tmp / f"rawpub-{fleet}.json"
    seeds: list[str] = []
    agents: dict[str, subprocess.Popen[bytes]] = {}
    client: Any = None
    try:
        for i, aid in enumerate(ids):
            ep = f"tcp/{HOST}:{free_port()}"
            x, y = (i % cols) * SPACING_M, (i // cols) * SPACING_M
            if aid == probe_id:
                cmd = probe_cmd(fleet, aid, x, y, ep, seeds, probe_out)
            else:
                cmd = agent_cmd(fleet, aid, x, y, ep, seeds)
            agents[aid] = procs.spawn(cmd, aid)
            if len(seeds) < 2:
                seeds.append(ep)
            time.sleep(stagger_s)
        raw_ep = f"tcp/{HOST}:{free_port()}"
        raw_key = f"rawbench/{fleet}/state"
        here = str(Path(__file__).resolve())
        rawpub = procs.spawn(
            [sys.executable, here, "--role", "rawpub", "--listen", raw_ep, "--key", raw_key, "--out", str(rawpub_out)],
            "rawpub",
        )
        rawsub = procs.spawn(
            [sys.executable, here, "--role", "rawsub", "--connect", raw_ep, "--key", raw_key, "--out", str(raw_out)],
            "rawsub",
        )

        def try_client() -> Any:
            try:
                return Fleet.connect(fleet=fleet, connect=seeds[:1])
            except Exception:
                return None

        t_spawned = time.monotonic()
        client = wait_for(try_client, 30.0, "a client session")
        want = set(ids)

        def everyone() -> bool:
            for aid, p in agents.items():
                if p.poll() is not None:
                    raise RuntimeError(f"{aid} exited with {p.returncode}; see {tmp}")
            return set(client.members(timeout_s=0.5)) == want

        wait_for(everyone, 60.0, f"{n} members")
        t_members = time.monotonic() - t_spawned

        def flying() -> dict[str, Any] | None:
            st = client.states(timeout_s=0.5)
            return st if want <= set(st) and all(s.mode == "flying" for s in st.values()) else None

        wait_for(flying, 30.0, "all flying")
        # Full stats are ~30 kB an agent; 20 agents at 50 Hz fill both cores, so give the replies time.
        wait_for(lambda: len(client.stats(timeout_s=3.0)) == n, 30.0, "stats from all")
        time.sleep(2.0)  # settle: takeoff transients, raw pair connected

        ps = {aid: psutil.Process(p.pid) for aid, p in agents.items()}
        ps_raw = {"rawpub": psutil.Process(rawpub.pid), "rawsub": psutil.Process(rawsub.pid)}
        allps = {**ps, **ps_raw}
        stats0 = client.stats(timeout_s=2.0)
        cpu0 = {k: p.cpu_times() for k, p in allps.items()}
        sch0 = {k: sched_ns(p.pid) for k, p in allps.items()}
        w0, m0 = time.time(), time.monotonic()
        rss: dict[str, list[int]] = {k: [] for k in allps}
        sys_cpu0 = psutil.cpu_times()
        while time.monotonic() - m0 < seconds:
            for k, p in allps.items():
                rss[k].append(p.memory_info().rss)
            time.sleep(min(2.0, max(0.0, seconds - (time.monotonic() - m0))))
        cpu1 = {k: p.cpu_times() for k, p in allps.items()}
        sch1 = {k: sched_ns(p.pid) for k, p in allps.items()}
        w1, m1 = time.time(), time.monotonic()
        sys_cpu1 = psutil.cpu_times()
        stats1 = client.stats(timeout_s=2.0)
        for k, p in allps.items():
            rss[k].append(p.memory_info().rss)
        threads = {k: p.num_threads() for k, p in allps.items()}
        full = {k: p.memory_full_info() for k, p in allps.items()}  # uss/pss: smaps, once
        elapsed = m1 - m0
        # Second window: the raw fleet next to ours (the CPU and misses above are of ours alone).
        print(f"raw fleet of {n} next to it ...", flush=True)
        raw_fleet = run_raw_fleet(n, seconds, chunks, tmp, 0.02)

        per_agent: dict[str, Any] = {}
        for aid in ids:
            c0, c1 = cpu0[aid], cpu1[aid]
            s0, s1 = stats0.get(aid), stats1.get(aid)
            d_ticks = (s1["ticks"] - s0["ticks"]) if s0 and s1 else None
            d_miss = (s1["deadline_misses"] - s0["deadline_misses"]) if s0 and s1 else None
            plans = (s1["plans"] - s0["plans"]) if s0 and s1 else None
            per_agent[aid] = {
                "probe": aid == probe_id,
                "cpu_pct": round(100 * ((c1.user + c1.system) - (c0.user + c0.system)) / elapsed, 2),
                "cpu_pct_schedstat": round(100 * (sch1[aid] - sch0[aid]) / 1e9 / elapsed, 2),
                "cpu_user_pct": round(100 * (c1.user - c0.user) / elapsed, 2),
                "cpu_sys_pct": round(100 * (c1.system - c0.system) / elapsed, 2),
                "rss_mib_max": round(max(rss[aid]) / 2**20, 1),
                "uss_mib": round(full[aid].uss / 2**20, 1),
                "pss_mib": round(full[aid].pss / 2**20, 1),
                "threads": threads[aid],
                "ticks": d_ticks,
                "ticks_expected": round(elapsed * 50),  # the agent loop runs at 50 Hz
                "deadline_misses": d_miss,
                "miss_ratio": (d_miss / d_ticks) if d_ticks else None,
                "plans_per_s": round(plans / elapsed, 1) if plans is not None else None,
                "plan_p50_us": s1["plan_time_us"]["p50"] if s1 else None,
                "plan_p99_us": s1["plan_time_us"]["p99"] if s1 else None,
            }
        raw_cpu = {
            k: round(100 * ((cpu1[k].user + cpu1[k].system) - (cpu0[k].user + cpu0[k].system)) / elapsed, 2)
            for k in ps_raw
        }
        busy = sum((getattr(sys_cpu1, f) - getattr(sys_cpu0, f)) for f in ("user", "system", "nice", "irq", "softirq"))
        machine_cpu = round(100 * busy / elapsed, 1)
    finally:
        if client is not None:
            client.close()
        procs.close()

    probe = wait_file(probe_out, 10.0)
    raw = wait_file(raw_out, 10.0)
    rawpub_info = wait_file(rawpub_out, 10.0)
    ours = chunked_stats(probe["rx"], w0, w1, chunks)
    ours_next_to_raw_fleet = chunked_stats(probe["rx"], *raw_fleet.pop("window"), chunks)
    ours_at_callback = chunked_stats([(r[0], r[4]) for r in probe["rx"]], w0, w1, chunks)
    raw_cb = chunked_stats(raw["callback"], w0, w1, chunks)
    raw_ring = chunked_stats(raw["ring10ms"], w0, w1, chunks)
    # inbound at the probe: per sender, count and seq span (loss = span - count)
    inside = [r for r in probe["rx"] if w0 <= r[0] < w1]
    by_sender: dict[str, list[int]] = {}
    for r in inside:
        by_sender.setdefault(r[2], []).append(r[3])
    expected_span = sum(max(v) - min(v) + 1 for v in by_sender.values())
    sender_med = sorted(statistics.median([r[1] for r in inside if r[2] == snd]) * 1e3 for snd in by_sender)
    ours["per_sender_median_ms"] = {
        "min": _r(sender_med[0], 3) if sender_med else None,
        "max": _r(sender_med[-1], 3) if sender_med else None,
    }
    plain = [v for v in per_agent.values() if not v["probe"]]

    def agg(key: str, f: Callable[[list[float]], float]) -> float | None:
        v = [a[key] for a in plain if a[key] is not None]
        return f(v) if v else None

    misses = sum(a["deadline_misses"] or 0 for a in per_agent.values())
    ticks = sum(a["ticks"] or 0 for a in per_agent.values())
    return {
        "n": n,
        "fleet": fleet,
        "window_s": round(elapsed, 2),
        "membership_s": round(t_members, 2),
        "machine_cpu_pct": machine_cpu,
        "latency": {
            "ours": ours,
            "ours_at_callback": ours_at_callback,
            "raw_callback": raw_cb,
            "raw_ring10ms": raw_ring,
            "ratio_p50": _ratio(ours["p50_ms"], raw_cb["p50_ms"]),
            "ratio_p99": _ratio(ours["p99_ms"], raw_cb["p99_ms"]),
            "ratio_p99_vs_ring10ms": _ratio(ours["p99_ms"], raw_ring["p99_ms"]),
            "ours_next_to_raw_fleet": ours_next_to_raw_fleet,
            "raw_fleet": raw_fleet,
            "ratio_p50_vs_raw_fleet": _ratio(ours_next_to_raw_fleet["p50_ms"], raw_fleet["p50_ms"]),
            "ratio_p99_vs_raw_fleet": _ratio(ours_next_to_raw_fleet["p99_ms"], raw_fleet["p99_ms"]),
            "raw_payload_b": rawpub_info.get("payload_b"),
        },
        "inbound_at_probe": {
            "per_s": round(len(inside) / elapsed, 1),
            "expected_per_s": (n - 1) * 20,
            "senders": len(by_sender),
            "lost": expected_span - len(inside),
        },
        "cpu_pct_mean": _r(agg("cpu_pct", statistics.mean)),
        "cpu_pct_max": _r(agg("cpu_pct", max)),
        "cpu_pct_schedstat_mean": _r(agg("cpu_pct_schedstat", statistics.mean)),
        "cpu_pct_total_agents": round(sum(a["cpu_pct"] for a in per_agent.values()), 1),
        "rss_mib_mean": _r(agg("rss_mib_max", statistics.mean)),
        "rss_mib_max": _r(agg("rss_mib_max", max)),
        "uss_mib_mean": _r(agg("uss_mib", statistics.mean)),
        "pss_mib_mean": _r(agg("pss_mib", statistics.mean)),
        "threads": _r(agg("threads", statistics.median)),
        "deadline_misses": misses,
        "ticks": ticks,
        "miss_ratio": misses / ticks if ticks else None,
        "miss_ratio_worst_agent": max((a["miss_ratio"] or 0.0) for a in per_agent.values()),
        "plans_per_s_mean": _r(agg("plans_per_s", statistics.mean)),
        "plan_p50_us_median": _r(agg("plan_p50_us", statistics.median)),
        "plan_p99_us_max": _r(agg("plan_p99_us", max)),
        "raw_cpu_pct": raw_cpu,
        "probe_ticks_total": probe["ticks"],
        "agents": per_agent,
    }


def run_raw_fleet(n: int, seconds: float, chunks: int, tmp: Path, stagger_s: float) -> dict[str, Any]:
    """N plain zenoh-python peers, all-to-all at 20 Hz (`role_rawpeer`), for a window of `seconds`.

    The same traffic as a fleet of N agents (N publishers, each fanned out to N - 1 subscribers, the
    same payload and QoS), with nothing of ours in it: no vehicle, no planner, no validation, no loop.
    `run_fleet` runs it while its agents still fly, so that both see the same loaded machine; the
    latency is taken at the last peer started, as ours is at the last agent. Returns the stats and
    the window (wall clock).
    """
    from swarm.transport import free_port

    tag = uuid.uuid4().hex[:8]
    procs = Procs(tmp)
    key = f"rawfleet/{tag}/state"
    here = str(Path(__file__).resolve())
    outs: list[Path] = []
    eps: list[str] = []
    try:
        for i in range(n):
            ep = f"tcp/{HOST}:{free_port()}"
            out = tmp / f"rawpeer-{tag}-{i}.json"
            cmd = [sys.executable, here, "--role", "rawpeer", "--id", f"raw{i}", "--listen", ep, "--key", key]
            cmd += ["--out", str(out)]
            for c in eps:
                cmd += ["--connect", c]
            procs.spawn(cmd, f"rawpeer{i}")
            eps.append(ep)
            outs.append(out)
            time.sleep(stagger_s)

        def whole() -> bool:  # every peer hears all the others: the whole mesh is up, not only the last peer's links
            for p in procs.procs:
                if p.poll() is not None:
                    raise RuntimeError(f"a raw peer exited with {p.returncode}; see {tmp}")
            try:
                return all(json.loads(o.with_name(o.name + ".heard").read_text()) >= n - 1 for o in outs)
            except (OSError, ValueError):
                return False

        wait_for(whole, 60.0, f"the raw mesh of {n}")
        time.sleep(2.0)  # settle, as for ours
        w0 = time.time()
        time.sleep(seconds)
        w1 = time.time()
    finally:
        procs.close()
    rows = wait_file(outs[-1], 10.0)["rx"]
    got = chunked_stats(rows, w0, w1, chunks)
    got["inbound_per_s"] = round(len([r for r in rows if w0 <= r[0] < w1]) / (w1 - w0), 1)
    got["window"] = [w0, w1]
    return got


def _r(x: float | None, nd: int = 2) -> float | None:
    return None if x is None else round(x, nd)


def _ratio(a: float | None, b: float | None) -> float | None:
    return round(a / b, 2) if a is not None and b else None


# ================================================================================================
# section 3: start-up
# ================================================================================================
def startup_once(tmp: Path, numba_dir: Path, variant: str, probe: bool = False) -> dict[str, Any]:
    """One agent into an empty fleet watched by a peer session here; times from just before Popen."""
    import msgpack
    import zenoh

    from swarm.transport import free_port

    fleet = f"bench-{uuid.uuid4().hex[:8]}"
    watch_ep = f"tcp/{HOST}:{free_port()}"
    ep = f"tcp/{HOST}:{free_port()}"
    ev: dict[str, float] = {}
    lock = threading.Lock()

    def on_alive(smp: Any) -> None:
        if smp.kind == zenoh.SampleKind.PUT:
            with lock:
                ev.setdefault("token", time.time())

    def on_state(smp: Any) -> None:
        d = msgpack.unpackb(smp.payload.to_bytes())
        with lock:
            ev.setdefault("first_state", d["t_s"])
            ev.setdefault("first_state_rx", time.time())
            if d["mode"] == "flying":
                ev.setdefault("first_flying_state", d["t_s"])

    extra: list[str] = []
    if variant == "no-climb":
        cfg = tmp / "noclimb.toml"
        cfg.write_text("takeoff_z_m = 0.05\n")  # within TAKEOFF_TOL of z=0: flying, and planning, from tick 1
        extra = ["--config", str(cfg)]
    procs = Procs(tmp)
    out = tmp / f"startup-probe-{fleet}.json"
    with zenoh.open(_raw_config(watch_ep, [])) as s:
        subs = [
            s.liveliness().declare_subscriber(f"swarm/{fleet}/alive/*", on_alive, history=True),
            s.declare_subscriber(f"swarm/{fleet}/state/**", on_state),
        ]
        try:
            env = {"NUMBA_CACHE_DIR": str(numba_dir)}
            if probe:
                cmd = probe_cmd(fleet, "uav0", 0.0, 0.0, ep, [watch_ep], out)
                if extra:
                    cmd += extra
            else:
                cmd = agent_cmd(fleet, "uav0", 0.0, 0.0, ep, [watch_ep], *extra)
            t_spawn = time.time()
            p = procs.spawn(cmd, "startup", env=env)
            key = "first_flying_state"
            wait_for(lambda: key in ev or p.poll() is not None, 120.0, "first flying state", period_s=0.005)
            if p.poll() is not None:
                raise RuntimeError(f"start-up agent exited with {p.returncode}; see {tmp}")
        finally:
            procs.close()
            for sub in subs:
                sub.undeclare()
    res = {k: round(v - t_spawn, 4) for k, v in ev.items()}
    if probe:
        try:
            ph = wait_file(out, 10.0)["phases"]
        except TimeoutError:  # the probe was killed before it wrote its phases: report the gap, go on
            res["phases"] = None
            return res
        res["phases"] = {k: round(v - t_spawn, 4) for k, v in sorted(ph.items(), key=lambda kv: kv[1])}
    return res


def run_startup(tmp: Path, warm_runs: int) -> dict[str, Any]:
    numba_dir = Path(tempfile.mkdtemp(prefix="numba-bench-", dir=tmp))
    out: dict[str, Any] = {"definitions": STARTUP_DEFS}
    out["cold"] = startup_once(tmp, numba_dir, "no-climb", probe=True)  # fills numba_dir
    warm: dict[str, list[dict[str, Any]]] = {"default": [], "no-climb": [], "no-climb-probe": []}
    for _ in range(warm_runs):  # interleaved
        warm["default"].append(startup_once(tmp, numba_dir, "default"))
        warm["no-climb"].append(startup_once(tmp, numba_dir, "no-climb"))
        warm["no-climb-probe"].append(startup_once(tmp, numba_dir, "no-climb", probe=True))
    out["warm_runs"] = warm
    out["warm_median"] = {v: _median_dicts(rs) for v, rs in warm.items()}
    return out


def _median_dicts(rs: list[dict[str, Any]]) -> dict[str, Any]:
    keys = {k for r in rs for k, v in r.items() if isinstance(v, int | float)}
    med = {k: round(statistics.median([r[k] for r in rs if k in r]), 4) for k in sorted(keys)}
    if any(r.get("phases") for r in rs):
        pk = {k for r in rs for k in (r.get("phases") or {})}
        ph = {k: round(statistics.median([r["phases"][k] for r in rs if k in (r.get("phases") or {})]), 4) for k in pk}
        med["phases"] = dict(sorted(ph.items(), key=lambda kv: kv[1]))
    return med


STARTUP_DEFS = {
    "t0": "time.time() in the benchmark just before subprocess.Popen of the agent",
    "token": "the benchmark's liveliness subscriber sees the agent's token (receipt time)",
    "first_state": "t_s (sender clock, same host) of the first state received",
    "first_plan": "'no-climb': t_s of the first state with mode 'flying' (takeoff_z_m = 0.05 so the agent "
    "is flying at tick 1 and plans in that tick; the state is put up to 50 ms later). 'default': the "
    "same with the default 1 m takeoff, so it includes the simulated climb",
    "phases": "inside a probe agent (AgentRuntime + timestamps): main = interpreter reached the script, "
    "imports, core_built (AgentCore + PSO planner), session_open, late_join_start/end, first_publish, first_plan",
    "cold": "NUMBA_CACHE_DIR = a fresh empty dir (numba compiles); warm = that dir again",
}


# ================================================================================================
# printing
# ================================================================================================
def _fmt(v: Any, w: int) -> str:
    if v is None:
        s = "-"
    elif isinstance(v, float):
        s = f"{v:.3g}" if abs(v) < 1e-2 and v != 0 else f"{v:.2f}"
    else:
        s = str(v)
    return s.rjust(w)


def table(title: str, head: list[str], rows: list[list[Any]]) -> None:
    w = [max(len(h), *(len(_fmt(r[i], 0).strip()) for r in rows)) + 1 for i, h in enumerate(head)]
    print(f"\n## {title}")
    print(" ".join(h.rjust(w[i]) for i, h in enumerate(head)))
    for r in rows:
        print(" ".join(_fmt(v, w[i]) for i, v in enumerate(r)))


MEDIAN_KEYS = {  # what the summary over runs reports: a path into a fleet's result
    "ours_p99_ms": ("latency", "ours", "p99_ms"),
    "at_callback_p99_ms": ("latency", "ours_at_callback", "p99_ms"),
    "raw_pair_p99_ms": ("latency", "raw_callback", "p99_ms"),
    "ratio_p99_vs_raw_pair": ("latency", "ratio_p99"),
    "ours_p99_next_to_raw_fleet_ms": ("latency", "ours_next_to_raw_fleet", "p99_ms"),
    "raw_fleet_p99_ms": ("latency", "raw_fleet", "p99_ms"),
    "ratio_p99_vs_raw_fleet": ("latency", "ratio_p99_vs_raw_fleet"),
    "cpu_pct_mean": ("cpu_pct_mean",),
    "miss_ratio": ("miss_ratio",),
}


def median_over_runs(fleets: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per fleet size: the median of each MEDIAN_KEYS figure over the runs, and the runs' values."""
    out: dict[str, dict[str, Any]] = {}
    for n in sorted({f["n"] for f in fleets}):
        runs = [f for f in fleets if f["n"] == n]
        row: dict[str, Any] = {"runs": len(runs)}
        for name, path in MEDIAN_KEYS.items():
            vals = []
            for f in runs:
                v: Any = f
                for k in path:
                    v = v.get(k) if isinstance(v, dict) else None
                if v is not None:
                    vals.append(v)
            row[name] = {"median": _r(statistics.median(vals), 6) if vals else None, "runs": vals}
        out[str(n)] = row
    return out


def print_report(res: dict[str, Any]) -> None:
    fl = res["fleets"]
    rows = []
    for f in fl:
        lat = f["latency"]
        o, c, g, rf = lat["ours"], lat["raw_callback"], lat["raw_ring10ms"], lat.get("raw_fleet", {})
        rows.append(
            [
                f["n"],
                f.get("run"),
                o["p50_ms"],
                o["p99_ms"],
                lat.get("ours_at_callback", {}).get("p50_ms"),
                lat.get("ours_at_callback", {}).get("p99_ms"),
                c["p50_ms"],
                c["p99_ms"],
                g["p50_ms"],
                g["p99_ms"],
                lat.get("ours_next_to_raw_fleet", {}).get("p99_ms"),
                rf.get("p50_ms"),
                rf.get("p99_ms"),
                lat["ratio_p50"],
                lat["ratio_p99"],
                lat["ratio_p99_vs_ring10ms"],
                lat.get("ratio_p99_vs_raw_fleet"),
                o["pooled"]["n"],
                o["per_sender_median_ms"]["min"],
                o["per_sender_median_ms"]["max"],
            ]
        )
    table(
        "1. state latency [ms], medians over chunks: ours (probe agent's planner view) vs raw zenoh-python",
        [
            "N",
            "run",
            "ours p50",
            "ours p99",
            "at cb p50",
            "at cb p99",
            "raw-cb p50",
            "raw-cb p99",
            "ring10 p50",
            "ring10 p99",
            "ours p99 (2)",
            "rawfleet p50",
            "rawfleet p99",
            "p50 ratio",
            "p99 ratio",
            "p99/ring10",
            "p99/rawfleet",
            "samples",
            "snd med min",
            "snd med max",
        ],
        rows,
    )
    print("   at cb: ours up to the first line of the agent's state callback (Zenoh, the OS and the GIL)")
    print("   raw-cb, ring10: one raw publisher and subscriber in our window; rawfleet: N raw peers all-to-all")
    print("   (the fleet's traffic) in a second window, next to ours, where ours is 'ours p99 (2)'; p99/rawfleet")
    print("   is ours (2) over rawfleet, the other ratios are ours over raw in the first window")
    rows = []
    for f in fl:
        ib = f["inbound_at_probe"]
        rows.append(
            [
                f["n"],
                f.get("run"),
                f["cpu_pct_mean"],
                f["cpu_pct_max"],
                f["cpu_pct_schedstat_mean"],
                f["cpu_pct_total_agents"],
                f["machine_cpu_pct"],
                f["rss_mib_mean"],
                f["rss_mib_max"],
                f["uss_mib_mean"],
                f["pss_mib_mean"],
                f["threads"],
                f["deadline_misses"],
                f["ticks"],
                round(100 * f["miss_ratio"], 3) if f["miss_ratio"] is not None else None,
                round(100 * f["miss_ratio_worst_agent"], 3),
                ib["per_s"],
                f["latency"].get("raw_fleet", {}).get("inbound_per_s"),
                ib["expected_per_s"],
                ib["lost"],
                f["plans_per_s_mean"],
                f["membership_s"],
            ]
        )
    table(
        "2. per agent process (plain `python -m agents`; CPU in % of one core, over the window)",
        [
            "N",
            "run",
            "cpu mean",
            "cpu max",
            "cpu sched",
            "cpu all",
            "machine*",
            "rss MiB",
            "rss max",
            "uss MiB",
            "pss MiB",
            "thr",
            "misses",
            "ticks",
            "miss %",
            "worst %",
            "in/s",
            "raw in/s",
            "exp/s",
            "lost",
            "plans/s",
            "join s",
        ],
        rows,
    )
    print("   * machine: /proc/stat busy time over the window (tick-sampled; % of one core, 2 cores = 200)")
    print("   cpu sched: from /proc/<pid>/task/*/schedstat (ns); in/s, lost: states entering the probe's table")
    print("   raw in/s: states the raw fleet's last peer took (all-to-all; ours are filtered by cell, so from")
    print("   20 agents on the raw fleet carries more than ours)")
    med = res.get("medians", {})
    if med and max(m["runs"] for m in med.values()) > 1:
        keys = ["ours_p99_ms", "raw_pair_p99_ms", "ratio_p99_vs_raw_pair"]
        keys += ["ours_p99_next_to_raw_fleet_ms", "raw_fleet_p99_ms", "ratio_p99_vs_raw_fleet"]
        table(
            "1b. medians over runs (ours vs raw pair from window 1, ours (2) vs raw fleet from window 2)",
            ["N", "runs", "ours p99", "raw pair p99", "p99 ratio", "ours p99 (2)", "rawfleet p99", "p99/rawfleet"],
            [[int(n), m["runs"], *(m[k]["median"] for k in keys)] for n, m in med.items()],
        )
    su = res.get("startup")
    if su:
        wm = su["warm_median"]
        rows = [
            [
                "cold (no-climb, probe)",
                su["cold"].get("token"),
                su["cold"].get("first_state"),
                su["cold"].get("first_flying_state"),
            ]
        ]
        for v in ("default", "no-climb", "no-climb-probe"):
            rows.append(
                [f"warm {v} (median)", wm[v].get("token"), wm[v].get("first_state"), wm[v].get("first_flying_state")]
            )
        table("3. start-up [s from spawn]", ["run", "token", "first state", "first plan*"], rows)
        print("   * first state with mode 'flying'; 'default' includes the simulated 1 m climb")
        ph_c = su["cold"].get("phases", {})
        ph_w = wm["no-climb-probe"].get("phases", {})
        names = sorted(set(ph_c) | set(ph_w), key=lambda k: ph_w.get(k, ph_c.get(k, 0)))
        table(
            "3b. start-up phases inside a probe agent [s from spawn]",
            ["phase", "cold", "warm (median)"],
            [[k, ph_c.get(k), ph_w.get(k)] for k in names],
        )


# ================================================================================================
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="sizes 3,10, 6 s windows, 2 warm start-ups")
    ap.add_argument("--sizes", default=None, help="fleet sizes, e.g. 3,10,20")
    ap.add_argument("--seconds", type=float, default=None, help="measurement window per size [s]")
    ap.add_argument("--chunks", type=int, default=None, help="latency chunks per window (repeats)")
    ap.add_argument("--warm-runs", type=int, default=None)
    ap.add_argument("--repeats", type=int, default=1, help="runs of every size; medians over them are printed")
    ap.add_argument("--stagger", type=float, default=0.1, help="delay between agent starts [s]")
    ap.add_argument("--no-startup", action="store_true")
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--keep-tmp", action="store_true", help="keep the logs and per-sample data")
    # internal roles
    ap.add_argument("--role", choices=["probe", "rawpub", "rawsub", "rawpeer"], help=argparse.SUPPRESS)
    for f in ("--id", "--fleet", "--listen", "--key", "--config"):
        ap.add_argument(f, help=argparse.SUPPRESS)
    ap.add_argument("--connect", action="append", default=[], help=argparse.SUPPRESS)
    ap.add_argument("--x0", type=float, default=0.0, help=argparse.SUPPRESS)
    ap.add_argument("--y0", type=float, default=0.0, help=argparse.SUPPRESS)
    ap.add_argument("--hz", type=float, default=20.0, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.repeats < 1:
        ap.error("--repeats must be at least 1")
    if a.role == "probe":
        return role_probe(a)
    if a.role == "rawpub":
        return role_rawpub(a)
    if a.role == "rawsub":
        return role_rawsub(a)
    if a.role == "rawpeer":
        return role_rawpeer(a)

    sizes = [int(s) for s in (a.sizes or ("3,10" if a.quick else "3,10,20")).split(",")]
    seconds = a.seconds if a.seconds is not None else (6.0 if a.quick else 30.0)
    chunks = a.chunks or (2 if a.quick else 4)
    warm_runs = a.warm_runs or (2 if a.quick else 5)
    import numba
    import psutil
    import zenoh  # noqa: F401  (fail early if missing)

    res: dict[str, Any] = {
        "meta": {
            "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "host": platform.node(),
            "cpus": os.cpu_count(),
            "cpu_model": _cpu_model(),
            "python": platform.python_version(),
            "zenoh": _dist_version("eclipse-zenoh"),
            "numba": numba.__version__,
            "psutil": psutil.__version__,
            "argv": sys.argv,
            "sizes": sizes,
            "seconds": seconds,
            "chunks": chunks,
            "latency_definition": "ours: time.time() when a neighbour's state enters the probe agent's "
            "NeighbourTable (planner view) minus its t_s; raw-cb: time.time() in a plain zenoh callback "
            "minus t_s; ring10: a RingChannel drained every 10.02 ms in a plain loop "
            "(its phase to the publisher sweeps); raw fleet: N plain zenoh-python peers all-to-all at 20 Hz "
            "with callbacks, in a second window next to ours, taken at the last peer started",
        },
        "fleets": [],
    }
    t_all = time.monotonic()
    tmp = Path(tempfile.mkdtemp(prefix="bench-fleet-"))
    ok = False
    try:
        for rep in range(a.repeats):  # sizes interleaved: a slow spell of the machine hits every size
            for n in sizes:
                print(f"fleet of {n} (run {rep + 1} of {a.repeats}) ...", flush=True)
                res["fleets"].append({**run_fleet(n, seconds, chunks, tmp, a.stagger), "run": rep + 1})
        res["medians"] = median_over_runs(res["fleets"])
        if not a.no_startup:
            print("start-up ...", flush=True)
            res["startup"] = run_startup(tmp, warm_runs)
        ok = True
    finally:
        if not ok:
            print(f"logs kept in {tmp}", file=sys.stderr)
    res["meta"]["total_s"] = round(time.monotonic() - t_all, 1)
    print_report(res)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1))
    print(f"\nwrote {out} ({res['meta']['total_s']} s)")
    if a.keep_tmp:
        print(f"raw data kept in {tmp}")
    else:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def _dist_version(name: str) -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(name)
    except PackageNotFoundError:
        return None


if __name__ == "__main__":
    sys.exit(main())
