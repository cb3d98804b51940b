"""The wheel carries every module and data file the package needs (an editable install hides a missing one)."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> zipfile.ZipFile:
    out = tmp_path_factory.mktemp("wheel")
    cmd = [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(out), str(ROOT)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    (whl,) = out.glob("*.whl")
    return zipfile.ZipFile(whl)


def _tracked(pattern: str) -> list[str]:
    out = subprocess.run(["git", "ls-files", pattern], cwd=ROOT, capture_output=True, text=True, check=True)
    return out.stdout.split()


def test_the_wheel_carries_every_module_of_the_three_packages(wheel: zipfile.ZipFile) -> None:
    inside = set(wheel.namelist())
    modules = [f for f in _tracked("*.py") if f.split("/")[0] in ("swarm", "agents", "sim")]
    assert modules, "no tracked modules: not a checkout?"
    missing = [f for f in modules if f not in inside]
    assert not missing, f"the wheel lacks {missing}"


def test_the_wheel_carries_the_scenarios_and_the_type_markers(wheel: zipfile.ZipFile) -> None:
    inside = set(wheel.namelist())
    scenarios = [Path(f).name for f in _tracked("scenarios/*.toml")]
    assert "paper-4.4.toml" in scenarios
    missing = [s for s in scenarios if f"swarm/scenario/files/{s}" not in inside]
    assert not missing, f"the wheel lacks the scenarios {missing}"
    assert {"swarm/py.typed", "agents/py.typed", "sim/py.typed"} <= inside


def test_the_version_has_one_place(wheel: zipfile.ZipFile) -> None:
    import swarm

    (meta,) = [n for n in wheel.namelist() if n.endswith(".dist-info/METADATA")]
    version = next(
        line.split(": ", 1)[1] for line in wheel.read(meta).decode().splitlines() if line.startswith("Version: ")
    )
    assert version == swarm.__version__
    done = subprocess.run([sys.executable, "-m", "swarm.cli", "--version"], capture_output=True, text=True, timeout=60)
    assert done.stdout.strip() == f"swarm {swarm.__version__}"
