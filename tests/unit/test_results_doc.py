"""docs/results.md and README's results table are what benchmarks/report.py makes of the committed JSON."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _report() -> ModuleType:
    spec = importlib.util.spec_from_file_location("benchmarks_report", ROOT / "benchmarks" / "report.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


report = _report()


def test_results_md_is_generated_from_the_committed_json() -> None:
    assert (ROOT / "docs" / "results.md").read_text() == report.render_results(report.RESULTS_DIR), (
        "docs/results.md differs from the JSON in benchmarks/results/: run `python benchmarks/report.py`"
    )


def test_readme_results_table_is_generated_from_the_committed_json() -> None:
    readme = (ROOT / "README.md").read_text()
    assert report.with_headline(readme, report.render_headline(report.RESULTS_DIR)) == readme, (
        "README.md's results table differs from the JSON: run `python benchmarks/report.py`"
    )


def test_an_absent_benchmark_is_reported_as_not_run(tmp_path: Path) -> None:
    text = report.render_results(tmp_path)
    for section in report.SECTIONS:
        assert f"`benchmarks/results/{section.json_name}` is absent" in text
    assert all(result == "not run" for _what, result, _anchor in report.headline_rows(tmp_path))


def test_figures_come_from_the_json(tmp_path: Path) -> None:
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


def test_a_readme_without_the_markers_is_refused() -> None:
    with pytest.raises(ValueError, match="no results block"):
        report.with_headline("# a README\n", report.render_headline(Path("/nonexistent")))
