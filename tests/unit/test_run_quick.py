"""benchmarks/run_quick.py's lanes, with stand-in benchmark scripts: what runs at once, in which order, stopped how."""

from __future__ import annotations

import importlib
import os
import re
import sys
import textwrap
import time
from pathlib import Path
from types import ModuleType

import pytest

from swarm.bus.zenoh_config import port_slices

BENCH_DIR = Path(__file__).resolve().parents[2] / "benchmarks"

# A stand-in benchmark: `python fake.py [INPUT] ROLE ARG --quick --out FILE`; every role leaves a
# marker `<FILE>.here` when it starts and, unless told otherwise, writes its JSON (with the lane's
# environment) as its last act.
FAKE = textwrap.dedent(
    """
    import json, os, subprocess, sys, time
    from pathlib import Path
    args = sys.argv[1:]
    out = Path(args[args.index("--out") + 1])
    role, arg = args[args.index("--quick") - 2], args[args.index("--quick") - 1]
    here = out.parent
    (here / (out.stem + ".here")).write_text(str(os.getpid()))
    def wait(path, timeout_s):
        deadline = time.monotonic() + timeout_s
        while not path.exists():
            if time.monotonic() > deadline:
                sys.exit(3)
            time.sleep(0.02)
    data = {"quick": True, "slice": os.environ.get("SWARM_PORT_SLICE"),
            "threads": os.environ.get("NUMBA_NUM_THREADS")}
    if role == "meet":  # runs until the entry `arg` has started too (at most 30 s)
        wait(here / (arg + ".here"), 30.0)
    elif role == "short-meet":  # the same, at most 1 s
        wait(here / (arg + ".here"), 1.0)
    elif role == "report":  # reads the JSON given first, which must be complete when it starts
        data["input"] = json.loads(Path(args[0]).read_text())
    elif role == "hang":  # never ends by itself, nor does the child it starts in its group
        kid = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
        (here / "grandchild.pid").write_text(str(kid.pid))
        time.sleep(600)
    elif role == "not-quick":
        data["quick"] = False
    out.write_text(json.dumps(data))
    """
)


@pytest.fixture
def rq(monkeypatch: pytest.MonkeyPatch) -> ModuleType:
    """run_quick, imported as `python benchmarks/run_quick.py` imports its neighbours."""
    monkeypatch.syspath_prepend(str(BENCH_DIR))
    return importlib.import_module("run_quick")


@pytest.fixture
def scripts(tmp_path: Path) -> Path:
    d = tmp_path / "scripts"
    d.mkdir()
    (d / "fake.py").write_text(FAKE)
    return d


def _out(tmp_path: Path) -> Path:
    d = tmp_path / "out"
    d.mkdir()
    return d


def test_lanes_run_benchmarks_at_once_each_with_its_own_port_slice(
    rq: ModuleType, scripts: Path, tmp_path: Path
) -> None:
    benches = [rq.Bench("a", "fake.py", ("meet", "b")), rq.Bench("b", "fake.py", ("meet", "a"))]
    out = _out(tmp_path)
    rows = rq.run_all(benches, out, jobs=2, timeout_s=60.0, script_dir=scripts)
    assert [r["benchmark"] for r in rows] == ["a", "b"]
    assert all(r["ok"] for r in rows), rows
    got = [rq.json.loads((out / f"{n}.json").read_text()) for n in ("a", "b")]
    assert sorted(g["slice"] for g in got) == sorted(port_slices(2))  # no two lanes pick ports from the same slice
    assert {g["threads"] for g in got} == {"1"}
    assert all(r["cpu_s"] is not None and r["cpu_s"] >= 0 for r in rows)


def test_one_lane_runs_them_one_after_the_other_with_the_environment_as_it_is(
    rq: ModuleType, scripts: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("SWARM_PORT_SLICE", raising=False)
    benches = [rq.Bench("a", "fake.py", ("short-meet", "b")), rq.Bench("b", "fake.py", ("meet", "a"))]
    out = _out(tmp_path)
    rows = rq.run_all(benches, out, jobs=1, timeout_s=60.0, script_dir=scripts)
    assert [(r["benchmark"], r["ok"], r["why"]) for r in rows] == [("a", False, "exit code 3"), ("b", True, None)]
    assert rq.json.loads((out / "b.json").read_text())["slice"] is None
    assert rq.lane_env(0, 1) == {}


def test_a_report_starts_only_once_the_run_it_reads_has_ended(rq: ModuleType, scripts: Path, tmp_path: Path) -> None:
    # "base" runs until "gate" has started: with a free lane, a scheduler that did not wait for base
    # would start "report" beside it, and report would find no JSON to read.
    benches = [
        rq.Bench("base", "fake.py", ("meet", "gate")),
        rq.Bench("report", "fake.py", ("report", "-"), reads="base"),
        rq.Bench("gate", "fake.py", ("meet", "base")),
    ]
    out = _out(tmp_path)
    rows = rq.run_all(benches, out, jobs=2, timeout_s=60.0, script_dir=scripts)
    assert all(r["ok"] for r in rows), rows
    assert rq.json.loads((out / "report.json").read_text())["input"]["quick"] is True


def test_a_benchmark_past_its_timeout_is_stopped_with_its_group_and_the_others_still_run(
    rq: ModuleType, scripts: Path, tmp_path: Path
) -> None:
    benches = [rq.Bench("hang", "fake.py", ("hang", "-")), rq.Bench("fine", "fake.py", ("plain", "-"))]
    out = _out(tmp_path)
    rows = rq.run_all(benches, out, jobs=2, timeout_s=3.0, script_dir=scripts)
    by = {r["benchmark"]: r for r in rows}
    assert by["hang"]["ok"] is False and by["hang"]["why"] == "timed out after 3 s"
    assert by["fine"]["ok"] is True
    grandchild = int((out / "grandchild.pid").read_text())
    deadline = time.monotonic() + 20.0
    while _alive(grandchild):  # killed with its group; init reaps it
        assert time.monotonic() < deadline, f"pid {grandchild} outlived its benchmark's group"
        time.sleep(0.05)


def test_a_json_that_does_not_say_quick_fails(rq: ModuleType, scripts: Path, tmp_path: Path) -> None:
    rows = rq.run_all([rq.Bench("nq", "fake.py", ("not-quick", "-"))], _out(tmp_path), 2, 60.0, scripts)
    assert rows[0]["ok"] is False and rows[0]["why"] == 'JSON does not say "quick": true'


def test_every_benchmark_with_a_quick_form_is_run(rq: ModuleType) -> None:
    listed = {b.script for b in rq.BENCHMARKS}
    option = re.compile(r'add_argument\(\s*"--quick"|add_quick_option\(\w+,')
    quick = {p.name for p in BENCH_DIR.glob("*.py") if option.search(p.read_text())} - {"harness.py"}
    assert quick - listed == set()
    names = [b.name for b in rq.BENCHMARKS]
    assert all(b.reads in names and names.index(b.reads) < names.index(b.name) for b in rq.BENCHMARKS if b.reads)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    if sys.platform.startswith("linux"):  # a zombie not yet reaped by init counts as gone
        try:
            return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
        except OSError:
            return False
    return True
