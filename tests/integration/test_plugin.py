"""The test kit as a user meets it: pytest run on a small project in a folder outside the repository.

The project has no conftest and names no plugin: `swarm_fleet` and `swarm_sim` come from the
package's pytest11 entry point. Its tests are the complete example of docs/testing.md (so the
documented example is run as written) and one test that fails on purpose. Every pytest run here
gets a marker in its environment, which every process it starts inherits, so that any process left
behind is found (and then killed by pid) whatever its name or parent.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import uuid
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path

import pytest

from swarm.testing import wait_until

pytestmark = [pytest.mark.integration]
REPO = Path(__file__).resolve().parents[2]

FAILING = """
from pathlib import Path


def test_fails_on_purpose(swarm_fleet):
    fleet = swarm_fleet(1)
    (Path(__file__).parent / "failing-fleet.txt").write_text(fleet.fleet_name)
    fleet.wait_state("uav0", lambda s: s.mode == "landed", 2.0, "uav0 to land by itself")
"""

INTERRUPTED = """
from pathlib import Path


def test_interrupted(swarm_fleet):
    fleet = swarm_fleet(2)
    (Path(__file__).parent / "ready").write_text(fleet.fleet_name)
    fleet.wait_until(lambda: False, 120.0, "the end of the world")
"""


def documented_example() -> str:
    """The first Python block after "## A complete example" in docs/testing.md."""
    text = (REPO / "docs" / "testing.md").read_text()
    section = text.split("## A complete example", 1)[1]
    m = re.search(r"```python\n(.*?)```", section, re.S)
    assert m, "docs/testing.md has no complete example"
    return m.group(1)


def marked(mark: str) -> list[int]:
    """Pids of the processes whose environment carries `mark`."""
    needle = f"SWARM_TESTKIT_MARK={mark}".encode()
    found = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit() and int(d.name) != os.getpid():
            try:
                if needle in (d / "environ").read_bytes():
                    found.append(int(d.name))
            except OSError:
                continue
    return found


@pytest.fixture
def project(tmp_path: Path) -> Iterator[tuple[Path, str]]:
    """A user project in tmp_path (outside the repository) and the marker of its pytest runs."""
    assert REPO not in tmp_path.parents
    mark = uuid.uuid4().hex
    try:
        yield tmp_path / "user-project", mark
    finally:
        for pid in marked(mark):  # only if the kit failed: never leave them to the next test
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def start_pytest(project: Path, mark: str, *args: str) -> subprocess.Popen[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTEST_DISABLE_PLUGIN_AUTOLOAD", "PYTEST_ADDOPTS")}
    env["SWARM_TESTKIT_MARK"] = mark
    cmd = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", f"--basetemp={project / 'tmp'}", *args]
    return subprocess.Popen(
        cmd, cwd=project, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
    )


def finish(proc: subprocess.Popen[str], timeout_s: float) -> str:
    """Its output; on timeout SIGTERM to pytest (it stops its fleets), then SIGKILL to its group."""
    try:
        return proc.communicate(timeout=timeout_s)[0]
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGTERM)
        try:
            out = proc.communicate(timeout=15)[0]
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            out = proc.communicate()[0]
        pytest.fail(f"the user project's pytest run took over {timeout_s:g} s:\n{out[-5000:]}")


@pytest.mark.timeout(180)
def test_a_user_project_gets_outcomes_logs_and_cleanup_right(project: tuple[Path, str]) -> None:
    path, mark = project
    path.mkdir()
    (path / "test_example.py").write_text(documented_example())
    (path / "test_failing.py").write_text(FAILING)
    proc = start_pytest(path, mark, "-rA", "--junitxml=report.xml")
    out = finish(proc, 170.0)
    assert proc.returncode == 1, out[-5000:]  # some test failed (not a usage or internal error)
    assert re.search(r"\b1 failed, 2 passed\b", out), out[-5000:]

    cases = {c.get("name"): c for c in ET.parse(path / "report.xml").getroot().iter("testcase")}
    passing = {
        "test_the_fleet_forms_around_a_target_and_survives_a_crash",
        "test_the_paper_experiment_is_safe_in_lockstep",
    }
    assert set(cases) == passing | {"test_fails_on_purpose"}
    for name in passing:  # no failure, error or skip element
        assert all(child.tag in ("system-out", "system-err") for child in cases[name]), name
    (failure,) = cases["test_fails_on_purpose"].findall("failure")
    message = failure.get("message", "") + (failure.text or "")
    assert "waiting for uav0 to land by itself" in message and "last states (1):" in message, message
    assert "uav0: flying at" in message, message

    # The failing test's report carries its agent's log tail, the passing tests' reports none.
    fleet = (path / "failing-fleet.txt").read_text()
    header = re.search(rf"swarm log fleet-0 {fleet} uav0\.log", out)
    assert header, out[-5000:]
    assert "listening on" in out[header.end() :].split("\n_", 1)[0], out[-5000:]
    assert out.count("swarm log fleet-") == 1, out[-5000:]

    assert marked(mark) == [], "agent processes left running after the user's pytest run"


@pytest.mark.timeout(120)
def test_sigterm_to_pytest_stops_the_fleet_it_was_flying(project: tuple[Path, str]) -> None:
    """A cancelled CI job: SIGTERM to pytest while a test's fleet flies; every agent still stops."""
    path, mark = project
    path.mkdir()
    (path / "test_interrupted.py").write_text(INTERRUPTED)
    proc = start_pytest(path, mark, "-q")
    try:
        wait_until(lambda: (path / "ready").exists() or proc.poll() is not None, 90.0, "the fleet to fly")
        assert proc.poll() is None, proc.communicate()[0][-5000:]
        assert len(marked(mark)) >= 3  # pytest and its two agents
        proc.send_signal(signal.SIGTERM)
    finally:
        out = finish(proc, 60.0)
    assert proc.returncode == 2, out[-5000:]  # interrupted, as with Ctrl-C
    assert "KeyboardInterrupt" in out, out[-5000:]
    assert marked(mark) == [], "agent processes left running after SIGTERM to pytest"
    logs = sorted((path / "tmp").glob("test_interrupted0/fleet-0/uav*.log"))
    assert len(logs) == 2 and all("stopping after" in p.read_text() for p in logs), [p.read_text() for p in logs]
