"""The docs: docs/results.md and README's results table are what benchmarks/report.py makes of the committed
JSON, and every link of README and docs/ stays inside the repository."""

from __future__ import annotations

import importlib.util
import json
import re
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def report() -> Iterator[ModuleType]:
    """benchmarks/report.py loaded by path, with its own directory on sys.path as when it runs as a script."""
    with pytest.MonkeyPatch.context() as mp:
        mp.syspath_prepend(str(ROOT / "benchmarks"))
        spec = importlib.util.spec_from_file_location("benchmarks_report", ROOT / "benchmarks" / "report.py")
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        mp.setitem(sys.modules, spec.name, module)  # dataclasses look their module up there
        spec.loader.exec_module(module)
        yield module


def test_results_md_is_generated_from_the_committed_json(report: ModuleType) -> None:
    assert (ROOT / "docs" / "results.md").read_text() == report.render_results(report.RESULTS_DIR), (
        "docs/results.md differs from the JSON in benchmarks/results/: run `python benchmarks/report.py`"
    )


def test_readme_results_table_is_generated_from_the_committed_json(report: ModuleType) -> None:
    readme = (ROOT / "README.md").read_text()
    assert report.with_headline(readme, report.render_headline(report.RESULTS_DIR)) == readme, (
        "README.md's results table differs from the JSON: run `python benchmarks/report.py`"
    )


def test_an_absent_benchmark_is_reported_as_not_run(report: ModuleType, tmp_path: Path) -> None:
    text = report.render_results(tmp_path)
    for section in report.SECTIONS:
        assert f"`benchmarks/results/{section.json_name}` is absent" in text
    assert all(result == "not run" for _what, result, _anchor in report.headline_rows(tmp_path))


def test_figures_come_from_the_json(report: ModuleType, tmp_path: Path) -> None:
    rows = [
        {"case": "paper-4.4", "runs": 17, "max_formation_error_m": 0.0123, "max_target_error_m": 0.0456,
         "settle_s_median": 6.54, "settle_s_max": 9.87, "unsettled_phases": 0, "min_separation_m": 0.8766,
         "runs_with_violations": 3, "min_obstacle_clearance_m": None, "push_peak_excursion_m_max": None,
         "push_recovery_s_max": None, "plan_time_us_p50": 12.3},
    ]
    (tmp_path / "bench_paper.json").write_text(json.dumps(rows))
    (tmp_path / "bench_lockstep.json").write_text(json.dumps([
        {"case": "grid-300", "agents": 300, "sim_s": 10.0, "wall_s": 4.321, "real_time_factor": 2.31,
         "min_separation_m": 0.9, "safety_violations": 0, "plan_time_us": {"p50": 15.0, "p99": 40.0}},
    ]))
    text = report.render_results(tmp_path)
    for figure in ("17", "0.0123", "6.54 / 9.87", "0.877", "| 3 |", "4.32", "2.31x"):
        assert figure in text
    headline = dict((what, result) for what, result, _a in report.headline_rows(tmp_path))
    assert "17 seeds" in headline["paper 4.4: 3 agents, 4 targets, in a triangle"]
    assert "0.88 m" in headline["paper 4.4: 3 agents, 4 targets, in a triangle"]
    assert "300 agents at 2.31x real time" in headline["lockstep, one process"]


# Copies, cut short, of the JSON the goals and network benchmarks write (bench_goals.py, bench_network.py, soak.py).
GOALS = {
    "commands": ["python benchmarks/bench_goals.py --cases swap-circle:8",
                 "python benchmarks/bench_goals.py --seeds 5 --cases random-goals:50"],
    "note": "nice -n 10 on a shared 2-core machine", "time_limit_lone_times": 2.5,
    "summary": [
        {"case": "swap-circle N=8", "runs": 20, "success_rate": 1.0, "makespan_over_lone_p50": 1.329,
         "makespan_over_lone_p95": 1.335, "makespan_s_p50": 10.3, "lone_s_p50": 7.75, "min_separation_m": 0.9617,
         "runs_with_violations": 0, "path_over_straight_p50": 1.36, "path_over_straight_max": 1.388,
         "plan_time_us_p50": 13.55, "plan_time_us_p99_max": 81.9, "baseline_pairs_within_c_mean": 28,
         "baseline_min_separation_m": 0.0, "wall_s_total": 13.3},
        {"case": "random-goals N=50", "runs": 5, "success_rate": 0.8, "makespan_over_lone_p50": 1.296,
         "makespan_over_lone_p95": 1.613, "makespan_s_p50": 37.7, "lone_s_p50": 29.95, "min_separation_m": 0.8778,
         "runs_with_violations": 0, "path_over_straight_p50": 1.158, "path_over_straight_max": 2.664,
         "plan_time_us_p50": 13.4, "plan_time_us_p99_max": 5179.7, "baseline_pairs_within_c_mean": 73.4,
         "baseline_min_separation_m": 0.0157, "wall_s_total": 468.8},
    ],
    "runs": [],
}
GOALS_LAUNCH = {
    "command": "python benchmarks/bench_goals.py --launch 16", "case": "swap-circle N=16, 16 processes over Zenoh",
    "arrived": 15, "agents": 16, "success": False, "makespan_s": 18.293, "lone_s": 15.05, "makespan_over_lone": 1.215,
    "min_separation_m": 0.9749, "safety_violations": 0, "deadline_misses": 105, "rejected": 0,
    "plan_time_us": {"p50": 47.3, "p99": 375.3},
    "per_agent": [{"id": "uav0", "status": "arrived"}, {"id": "uav1", "status": "flying"}], "wall_s": 83.9,
}
NETWORK = {
    "meta": {"argv": ["benchmarks/bench_network.py", "--seeds", "4"], "cpus": 2, "python": "3.11.7"},
    "jitter_s": 0.05,
    "cells": [
        {"scenario": "paper-4.4", "delay_s": 0.0, "loss": 0.0, "seeds": 4, "runs_with_violations": 0,
         "min_separation_m": 0.9536, "all_arrived_runs": 4, "arrived_fraction": 1.0, "makespan_s_median": 7.6,
         "makespan_ratio_median": 1.0, "makespan_ratio_max": 1.0},
        {"scenario": "paper-4.4", "delay_s": 0.3, "loss": 0.5, "seeds": 4, "runs_with_violations": 1,
         "min_separation_m": 0.7207, "all_arrived_runs": 4, "arrived_fraction": 1.0, "makespan_s_median": 9.25,
         "makespan_ratio_median": 1.213, "makespan_ratio_max": 1.243},
        {"scenario": "paper-4.4", "delay_s": 0.6, "loss": 0.0, "seeds": 4, "runs_with_violations": 0,
         "min_separation_m": 1.3757, "all_arrived_runs": 0, "arrived_fraction": 0.6667, "makespan_s_median": None,
         "makespan_ratio_median": None, "makespan_ratio_max": None},
    ],
    "runs": [],
}
SOAK = {
    "meta": {"argv": ["benchmarks/soak.py", "--minutes", "6", "--agents", "20"], "cpus": 2},
    "agents": 20, "minutes": 6.0, "commands": 14, "commands_acknowledged_by_all": 13, "restarts": 11,
    "restarts_resumed": 10, "state_samples": 89, "samples_below_c": 0, "min_separation_m": 0.842, "survivors": 11,
    "rss_growth_median_pct": 18.92, "rss_growth_max_pct": 27.75, "router_rss_mib": [35.8515625, 38.31640625],
    "unacknowledged": [{"id": 7}],
}


def test_goals_network_and_soak_figures_come_from_their_json(report: ModuleType, tmp_path: Path) -> None:
    for name, data in (("bench_goals.json", GOALS), ("bench_goals_launch.json", GOALS_LAUNCH),
                       ("bench_network.json", NETWORK), ("soak.json", SOAK)):
        (tmp_path / name).write_text(json.dumps(data))
    text = report.render_results(tmp_path)
    for figure in ("`python benchmarks/bench_goals.py --seeds 5 --cases random-goals:50`", "| 80 % |",
                   "1.3x / 1.61x", "13.4 / 5,180", "| 73.4 |", "2.5x its lone-agent time",
                   "| 15 | no |", "47.3 / 375", "arrived 1, flying 1",
                   "`python benchmarks/bench_network.py --seeds 4`", "| paper-4.4 | 0.3 | 50 % | 4 | 1 | 0.721 |",
                   "0 of 4 | 66.7 % | - | - / - |", "Jitter 0.05 s",
                   "| 13 of 14 |", "| 10 of 11 |", "35.9 / 38.3", "Commands not acknowledged by every live agent: 1"):
        assert figure in text
    for name in ("bench_goals.json", "bench_goals_launch.json", "bench_network.json", "soak.json"):
        assert f"`benchmarks/results/{name}` is absent" not in text
    headline = {what: result for what, result, _a in report.headline_rows(tmp_path)}
    goals = headline["own goals: circle swaps and random goals, lockstep"]
    assert goals.startswith("24 of 25 runs succeeded over 2 cases; makespan p50 1.3x-1.33x")
    assert "p95 <= 1.61x" in goals and "min separation 0.88 m" in goals and "28-73.4 pairs" in goals
    assert headline["own goals: circle swap of 16 processes over Zenoh"].startswith("15 of 16 arrived, makespan 1.22x")
    network = headline["bad network: paper-4.4 and a 16-agent circle swap"]
    assert "1 of 12 runs with a pair closer than c (min 0.72 m)" in network
    assert "every agent arrives up to 0.3 s delay, makespan <= 1.24x" in network
    assert "10 of 11 kill -9 restarts resumed, 13 of 14 commands" in headline["soak: kill -9, restarts and commands"]


def test_an_unfinished_goals_sweep_says_so(report: ModuleType, tmp_path: Path) -> None:
    """bench_goals.py writes its JSON after each case, with "command" and "complete": false until it is done."""
    unfinished = {"command": "python benchmarks/bench_goals.py --seeds 3", "complete": False, "wall_s": 12.0,
                  "time_limit_lone_times": 2.5, "summary": GOALS["summary"][:1], "runs": []}
    (tmp_path / "bench_goals.json").write_text(json.dumps(unfinished))
    text = report.render_results(tmp_path)
    assert "These figures: `python benchmarks/bench_goals.py --seeds 3`." in text
    assert "The sweep did not finish" in text and "| swap-circle N=8 | 20 | 100 % |" in text


def test_recorder_security_and_testkit_rows_come_from_their_json(report: ModuleType, tmp_path: Path) -> None:
    record = {"duration_s": 60.0, "repeats": 3, "rows": [
        {"agents": 100, "rate_hz": 10.0, "states": 60000, "payload_bytes_per_state": 295.9,
         "file_cpu_us_per_state": 25.25, "file_bytes_per_state": 157.7, "file_cpu_fraction_of_one_core": 0.0253,
         "live_3d_panel_ms_per_tick": 9.282,
         "live_3d_panel_ms_per_tick_p90": 21.809, "live_3d_panel_frames_received": 120}]}
    secure = {"security": {
        "fleets": {"10": {"runs": [{"run": 1, "cpu_pct_plain": 4.97, "cpu_pct_secure": 5.28, "cpu_ratio": 1.06,
                                    "p99_ms_plain": 4.71, "p99_ms_secure": 5.849, "p99_ratio": 1.24}],
                          "median": {"cpu_ratio": 1.06, "p99_ratio": 1.24, "cpu_pct_plain": 4.97}}},
        "startup": {"median": {"plain": {"token": 1.9144}, "secure": {"token": 2.0718}},
                    "extra_s": {"token": 0.1574, "first_state": 0.1404}, "runs": {"plain": [{}] * 5}}}}
    kit = {"fleet3": {"ready_s": [7.306, 5.773, 6.875], "ready_s_median": 6.875, "teardown_s": [0.2173, 0.1503],
                      "teardown_s_median": 0.1753, "teardown_s_max": 0.2173, "processes_left": 0},
           "leftovers": {"uses": 20, "pytest_runs": 12, "processes_left": 1, "interrupt_to_exit_s_median": 4.8495,
                         "runs": [{"tests": ["test_interrupted"], "signal": "SIGINT", "returncode": 2,
                                   "summary": "no tests ran in 9.95s", "signal_to_exit_s": 3.887,
                                   "processes_left": 1}]}}
    for name, data in (("bench_record.json", record), ("bench_fleet_secure.json", secure), ("bench_testkit.json", kit)):
        (tmp_path / name).write_text(json.dumps(data))
    text = report.render_results(tmp_path)
    for figure in ("| 100 | 10 | 60,000 | 296 | 25.2 | 2.53 % | 158 |", "| 100 | 3D and Log panels | 9.28 | 21.8 |",
                   "| 10 | 1 | 4.97 | 5.28 | 1.06x | 4.71 | 5.85 | 1.24x |", "| token | 1.91 | 2.07 | 0.157 |",
                   "| 6.88 | 5.77 | 7.31 | 3 |", "| SIGINT | 2 | no tests ran in 9.95s |"):
        assert figure in text
    headline = {what: result for what, result, _a in report.headline_rows(tmp_path)}
    assert headline["recorder: MCAP file and live Foxglove"] == (
        "100 agents at 10 Hz: 2.53 % of a core, 158 B per state; live to Foxglove's 3D panel 9.28 ms per 0.1 s tick")
    assert headline["security: secure over plain, side by side"] == (
        "10 agents: CPU per agent 1.06x, latency p99 1.24x; start-up +0.14 s to the first state")
    assert "ready in 6.88 s (median of 3)" in headline["test kit: `swarm_fleet(3)`"]
    assert "1 left after 20 fixture uses in 12 pytest runs" in headline["test kit: `swarm_fleet(3)`"]


def test_a_readme_without_the_markers_is_refused(report: ModuleType) -> None:
    with pytest.raises(ValueError, match="no results block"):
        report.with_headline("# a README\n", report.render_headline(Path("/nonexistent")))


def _front_door_and_docs() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def _anchors(text: str) -> set[str]:
    """GitHub's anchors of a Markdown file's headings."""
    heads = (line.lstrip("#").strip().lower() for line in text.splitlines() if line.startswith("#"))
    return {re.sub(r"[^a-z0-9 _-]", "", h).replace(" ", "-") for h in heads}


def test_every_link_of_the_docs_resolves_inside_the_repository() -> None:
    for doc in _front_door_and_docs():
        for link in re.findall(r"\]\(([^)\s]+)\)", doc.read_text()):
            if link.startswith(("http://", "https://")):
                continue
            path, _, anchor = link.partition("#")
            target = (doc.parent / path).resolve() if path else doc
            assert target.is_relative_to(ROOT) and target.exists(), f"{doc.name}: {link} is not in the repository"
            if anchor and target.suffix == ".md":
                assert anchor in _anchors(target.read_text()), f"{doc.name}: no heading for #{anchor} in {path}"


def test_the_docs_cite_no_file_outside_the_repository() -> None:
    outside = ("../shared", "/work/", "ZENOH-NOTES", "PERF-ANCHORS", "SECURITY-NOTES", "OBSERVABILITY-NOTES",
               "CONTRACT.md", "PAPER.md")
    for doc in _front_door_and_docs():
        text = doc.read_text()
        assert not [name for name in outside if name in text], f"{doc.name} cites a file outside the repository"
