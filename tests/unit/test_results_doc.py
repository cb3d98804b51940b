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
