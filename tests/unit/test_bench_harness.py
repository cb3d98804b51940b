"""The benchmarks' shared harness (statistics, JSON writing, waiting, processes) and its /proc readers."""

from __future__ import annotations

import importlib
import json
import os
import sys
import threading
from pathlib import Path
from types import ModuleType, SimpleNamespace
from typing import Any

import pytest

from benchmarks import harness, procstat


def test_pct_is_by_rank_and_none_for_no_samples() -> None:
    xs = [float(x) for x in range(1, 101)]  # 1 .. 100, shuffled order must not matter
    assert harness.pct(list(reversed(xs)), 0.5) == 51.0  # floor(0.5 * 100) = index 50
    assert harness.pct(xs, 0.99) == 100.0
    assert harness.pct(xs, 1.0) == 100.0  # clamped to the last sample
    assert harness.pct(xs, 0.0) == 1.0
    assert harness.pct([], 0.5) is None


def test_median_skips_missing_values_and_rounds() -> None:
    assert harness.median([3.0, None, 1.0, 2.0]) == 2.0
    assert harness.median([1.0, 2.0], 1) == 1.5
    assert harness.median([1 / 3, 2 / 3], 3) == 0.5
    assert harness.median([None, None]) is None
    assert harness.median([]) is None


def test_small_helpers_pass_none_through() -> None:
    assert harness.ms(0.0012345) == 1.234  # rounded to the microsecond, in ms
    assert harness.ms(None) is None
    assert harness.rnd(1.23456, 3) == 1.235
    assert harness.rnd(None) is None
    assert harness.ratio(3.0, 2.0) == 1.5
    assert harness.ratio(3.0, 0.0) is None
    assert harness.ratio(None, 2.0) is None


def test_window_stats_cuts_the_window_in_chunks_and_takes_medians() -> None:
    # 4 chunks of 1 s; in chunk k every latency is k + 1 ms, samples outside [0, 4) are ignored
    rows = [(k + i / 10, (k + 1) * 1e-3, "uav1") for k in range(4) for i in range(10)]
    rows += [(-0.5, 1.0, "uav1"), (4.0, 1.0, "uav1")]
    st = harness.window_stats(rows, 0.0, 4.0, 4)
    assert [c["n"] for c in st["chunks"]] == [10, 10, 10, 10]
    assert [c["p50_ms"] for c in st["chunks"]] == [1.0, 2.0, 3.0, 4.0]
    assert st["p50_ms"] == 2.5 and st["p99_ms"] == 2.5  # medians over the chunks
    assert st["pooled"] == {"p50_ms": 3.0, "p99_ms": 4.0, "max_ms": 4.0, "n": 40}


def test_window_stats_of_an_empty_window() -> None:
    st = harness.window_stats([(10.0, 0.001)], 0.0, 1.0, 2)
    assert st["p50_ms"] is None and st["p99_ms"] is None
    assert st["pooled"] == {"p50_ms": None, "p99_ms": None, "max_ms": None, "n": 0}
    assert [c["n"] for c in st["chunks"]] == [0, 0]


def test_median_fields_reduces_numbers_and_phases_and_skips_the_rest() -> None:
    runs = [
        {"token": 1.0, "first_state": 2.0, "label": "a", "phases": {"main": 0.1, "imports": 0.9}},
        {"token": 3.0, "first_state": 4.0, "label": "b", "phases": {"main": 0.3, "imports": 0.5}},
        {"token": 2.0, "phases": None},
    ]
    med = harness.median_fields(runs)
    assert med["token"] == 2.0
    assert med["first_state"] == 3.0  # the run without it does not count
    assert "label" not in med
    assert med["phases"] == {"main": 0.2, "imports": 0.7}
    assert list(med["phases"]) == ["main", "imports"]  # ordered by time


def test_write_json_round_trips_makes_parents_and_leaves_no_temporary(tmp_path: Path) -> None:
    data = {"meta": {"cpus": 2}, "rows": [{"n": 3, "p99_ms": 1.5, "error": None}]}
    path = harness.write_json(tmp_path / "results" / "x.json", data)
    assert path == tmp_path / "results" / "x.json"
    assert json.loads(path.read_text()) == data
    harness.write_json(path, [1, 2], indent=None)  # replaces the file whole
    assert json.loads(path.read_text()) == [1, 2]
    assert [p.name for p in path.parent.iterdir()] == ["x.json"]


def test_result_path_is_under_benchmarks_results() -> None:
    p = harness.result_path("bench_fleet")
    assert p.name == "bench_fleet.json"
    assert p.parent == Path(harness.__file__).resolve().parent / "results"


def test_machine_describes_the_host() -> None:
    m = harness.machine()
    assert m["cpus"] and m["cpus"] >= 1
    assert m["python"].count(".") == 2
    assert {"host", "cpu_model", "platform", "load_1m"} <= set(m)
    assert harness.dist_version("pytest") == pytest.__version__
    assert harness.dist_version("no-such-distribution-here") is None


def test_run_meta_says_when_how_and_where() -> None:
    meta = harness.run_meta()
    assert meta["argv"] == sys.argv and meta["argv"] is not sys.argv  # a copy, as the command was
    assert meta["date"][:2] == "20" and "T" in meta["date"]
    assert set(harness.machine()) <= set(meta)


def test_wait_for_returns_the_first_truthy_value() -> None:
    calls = iter([None, 0, [], {"ready": True}])
    assert harness.wait_for(lambda: next(calls), 5.0, "ready", period_s=0.001) == {"ready": True}


def test_wait_for_names_what_it_waited_for_at_the_deadline() -> None:
    with pytest.raises(TimeoutError, match="waiting for the moon"):
        harness.wait_for(lambda: None, 0.05, "the moon", period_s=0.01)


def test_wait_for_sees_an_event_set_by_another_thread() -> None:
    ev = threading.Event()
    threading.Timer(0.05, ev.set).start()
    assert harness.wait_for(ev.is_set, 10.0, "the event", period_s=0.005) is True


@pytest.mark.timeout(30)
def test_a_child_that_exits_ends_the_wait_naming_it_with_its_logs_end(tmp_path: Path) -> None:
    procs = harness.Procs(tmp_path)
    try:
        procs.spawn([sys.executable, "-c", "print('bye'); raise SystemExit(3)"], "quitter")
        with pytest.raises(RuntimeError, match=r"quitter exited with 3; the end of .*quitter-0\.log:\nbye"):
            harness.wait_for(lambda: False, 20.0, "never", period_s=0.01, procs=procs)
    finally:
        procs.close()


@pytest.mark.timeout(30)
def test_a_router_that_dies_before_it_listens_ends_the_wait_with_its_log(tmp_path: Path) -> None:
    procs = harness.Procs(tmp_path)
    try:
        with pytest.raises(RuntimeError, match=r"router exited with 2; the end of .*router-0\.log:\nno keys"):
            procs.spawn_router([sys.executable, "-c", "print('no keys'); raise SystemExit(2)"], "router", 20.0)
    finally:
        procs.close()
    up = harness.Procs(tmp_path / "up")
    (tmp_path / "up").mkdir()
    try:  # one that listens is returned running
        p = up.spawn_router([sys.executable, "-c", "import time; print('router z listening on x', flush=True);"
                             " time.sleep(30)"], "router", 20.0)  # fmt: skip
        assert p.poll() is None
    finally:
        up.close()


@pytest.mark.timeout(30)
def test_close_stops_every_child_by_its_group(tmp_path: Path) -> None:
    procs = harness.Procs(tmp_path)
    sleeper = [sys.executable, "-c", "import time\nwhile True: time.sleep(0.05)"]
    try:
        children = [procs.spawn(sleeper, f"sleeper{i}") for i in range(2)]
        procs.check()  # both still run
    finally:
        procs.close(grace_s=10.0)
    assert all(p.returncode is not None for p in children)  # SIGINT ended them: KeyboardInterrupt
    assert procs.procs == []


def test_procstat_reads_this_process() -> None:
    pid = os.getpid()
    sum(i * i for i in range(200_000))  # some CPU time to count
    cpu_s = procstat.proc_cpu_s(pid)
    assert cpu_s is not None and cpu_s > 0
    threads = procstat.threads_cpu_s([pid])
    assert threads and all(k[0] == pid and cpu >= 0 for k, (_name, cpu) in threads.items())
    assert procstat.sched_ns(pid) > 0
    rss_mib, pss_mib = procstat.proc_mem_mib(pid)
    assert rss_mib is not None and rss_mib > 1
    assert procstat.proc_cpu_s(2**22 + 1) is None  # above the kernel's pid limit: gone is not an error
    assert procstat.threads_cpu_s([2**22 + 1]) == {}


def test_stat_cpu_s_parses_a_name_with_spaces_and_parentheses() -> None:
    fields = ["S"] + ["0"] * 10 + [str(3 * procstat.TICK_HZ), str(procstat.TICK_HZ)] + ["0"] * 30
    line = "1234 (a (weird) name) " + " ".join(fields)
    assert procstat.stat_cpu_s(line) == 4.0  # utime 3 s + stime 1 s


def test_cpu_split_counts_by_thread_name_over_the_window() -> None:
    t0 = {(1, "11"): ("python", 1.0), (1, "12"): ("rx", 0.5), (1, "13"): ("tx", 2.0)}
    t1 = {(1, "11"): ("python", 1.5), (1, "12"): ("rx", 0.75), (1, "14"): ("rx", 0.25)}  # 13 ended, 14 began
    assert procstat.cpu_split(t0, t1, 2.0) == {"python": 25.0, "rx": 25.0}


# ---- the fleet benchmark's figures, from synthetic windows (no processes) ----------------------
@pytest.fixture
def fleet_modules(monkeypatch: pytest.MonkeyPatch) -> tuple[ModuleType, ModuleType]:
    """fleet_summary and fleet_report, imported as `python benchmarks/bench_fleet.py` imports them."""
    monkeypatch.syspath_prepend(str(Path(harness.__file__).parent))
    return importlib.import_module("fleet_summary"), importlib.import_module("fleet_report")


def _cpu(user_s: float, system_s: float) -> SimpleNamespace:
    return SimpleNamespace(user=user_s, system=system_s)


def _window(fs: ModuleType) -> Any:
    """Three agents (uav2 the probe) and the raw pair over a 10 s window [100, 110) of the wall clock."""
    names = ["uav0", "uav1", "uav2", "rawpub", "rawsub"]

    def stats(ticks: int, misses: int, plans: int) -> dict[str, Any]:
        return {"ticks": ticks, "deadline_misses": misses, "plans": plans, "plan_time_us": {"p50": 40.0, "p99": 90.0}}

    return fs.Window(
        w0=100.0,
        w1=110.0,
        elapsed_s=10.0,
        stats0={a: stats(1000, 0, 100) for a in names[:3]},
        stats1={"uav0": stats(1500, 5, 200), "uav1": stats(1500, 0, 200), "uav2": stats(1500, 0, 200)},
        cpu0={k: _cpu(1.0, 0.5) for k in names},
        cpu1={
            "uav0": _cpu(1.2, 0.6),
            "uav1": _cpu(1.4, 0.6),
            "uav2": _cpu(2.0, 1.0),
            "rawpub": _cpu(1.1, 0.5),
            "rawsub": _cpu(1.0, 0.7),
        },
        sched0={k: 0 for k in names},
        sched1={k: 500_000_000 for k in names},
        rss={k: [100 * 2**20, 110 * 2**20] for k in names},
        threads={k: 16 for k in names},
        full={k: SimpleNamespace(uss=60 * 2**20, pss=70 * 2**20) for k in names},
        machine_busy_s=12.0,
    )


def _children() -> dict[str, Any]:
    # the probe heard uav0 at seq 0..9 but seq 5 (one lost) and uav1 at 0..9, each sample 2 ms old (1 ms at
    # its callback); one sample outside the window does not count
    rx = [
        [100.0 + 0.5 * s + 0.01 * i, 0.002, snd, s, 0.001]
        for i, snd in enumerate(["uav0", "uav1"])
        for s in range(10)
        if (snd, s) != ("uav0", 5)
    ]
    rx.append([111.0, 0.5, "uav0", 10, 0.5])
    raw = [[100.0 + 0.5 * s, 0.001, s] for s in range(20)]
    return {
        "probe": {"rx": rx, "ticks": 500},
        "rawsub": {"callback": raw, "ring10ms": raw},
        "rawpub": {"payload_b": 230},
    }


def test_fleet_summary_from_synthetic_windows(fleet_modules: tuple[ModuleType, ModuleType]) -> None:
    fs, _report = fleet_modules
    raw_fleet = {**harness.window_stats([[200.0 + s, 0.004] for s in range(10)], 200.0, 210.0, 2), "window": [100, 110]}
    raw_fleet["inbound_per_s"] = 1.0
    got = fs.summarise(["uav0", "uav1", "uav2"], "uav2", _window(fs), _children(), raw_fleet, 2, 1.234)
    assert got["window_s"] == 10.0 and got["membership_s"] == 1.23
    assert got["machine_cpu_pct"] == 120.0
    a = got["agents"]
    assert a["uav0"]["cpu_pct"] == 3.0 and a["uav1"]["cpu_pct"] == 5.0 and a["uav2"]["probe"]
    assert a["uav0"]["cpu_pct_schedstat"] == 5.0 and a["uav0"]["ticks_expected"] == 500
    assert a["uav0"]["miss_ratio"] == 5 / 500 and a["uav0"]["plans_per_s"] == 10.0
    assert a["uav0"]["rss_mib_max"] == 110.0 and a["uav0"]["uss_mib"] == 60.0
    assert got["cpu_pct_mean"] == 4.0  # the plain agents only: the probe (15 %) is left out
    assert got["cpu_pct_total_agents"] == 23.0  # all three
    assert got["deadline_misses"] == 5 and got["ticks"] == 1500 and got["miss_ratio"] == 5 / 1500
    assert got["miss_ratio_worst_agent"] == 5 / 500
    assert got["raw_cpu_pct"] == {"rawpub": 1.0, "rawsub": 2.0}
    assert got["probe_ticks_total"] == 500
    ib = got["inbound_at_probe"]
    assert ib == {"per_s": 1.9, "expected_per_s": 40, "senders": 2, "lost": 1}
    lat = got["latency"]
    assert lat["ours"]["p50_ms"] == 2.0 and lat["ours_at_callback"]["p50_ms"] == 1.0
    assert lat["raw_callback"]["p99_ms"] == 1.0 and lat["ratio_p99"] == 2.0 and lat["ratio_p99_vs_ring10ms"] == 2.0
    assert lat["ours"]["per_sender_median_ms"] == {"min": 2.0, "max": 2.0}
    assert lat["raw_fleet"]["p99_ms"] == 4.0 and "window" not in lat["raw_fleet"]
    assert lat["ours_next_to_raw_fleet"]["p99_ms"] == 2.0 and lat["ratio_p99_vs_raw_fleet"] == 0.5
    assert lat["raw_payload_b"] == 230


def test_fleet_medians_over_runs_and_the_printed_report(
    fleet_modules: tuple[ModuleType, ModuleType], capsys: pytest.CaptureFixture[str]
) -> None:
    fs, report = fleet_modules
    runs = []
    for run, p99 in ((1, 3.0), (2, 5.0), (3, 4.0)):
        raw_fleet = {**harness.window_stats([], 0.0, 1.0, 1), "window": [100, 110], "inbound_per_s": 0.0}
        rec = fs.summarise(["uav0", "uav1", "uav2"], "uav2", _window(fs), _children(), raw_fleet, 2, 1.0)
        rec["latency"]["ours"]["p99_ms"] = p99
        runs.append({"n": 3, "fleet": "f", **rec, "run": run})
    med = report.median_over_runs(runs)
    assert med["3"]["runs"] == 3
    assert med["3"]["ours_p99_ms"] == {"median": 4.0, "runs": [3.0, 5.0, 4.0]}
    assert med["3"]["raw_fleet_p99_ms"] == {"median": None, "runs": []}  # an empty raw window has no p99
    report.print_report({"fleets": runs, "medians": med})
    out = capsys.readouterr().out
    assert "## 1. state latency" in out and "## 1b. medians over runs" in out and "## 2. per agent process" in out
    assert "## 3." not in out  # no start-up section in this result
