"""benchmarks/compare.py shares the tree's numba cache with REF only when REF's code is the tree's, byte for byte."""

from __future__ import annotations

import importlib
from pathlib import Path
from types import ModuleType

import pytest

BENCH_DIR = Path(__file__).resolve().parents[2] / "benchmarks"


@pytest.fixture
def compare(monkeypatch: pytest.MonkeyPatch) -> ModuleType:
    """compare, imported as `python benchmarks/compare.py` imports its neighbours."""
    monkeypatch.syspath_prepend(str(BENCH_DIR))
    return importlib.import_module("compare")


def _tree(root: Path, kernel: str = "x = 1\n") -> Path:
    """Two packages (one with a cached kernel's index and data), a test folder and a script."""
    for pkg, src in (("swarm", kernel), ("agents", "y = 2\n")):
        (root / pkg / "sub").mkdir(parents=True)
        (root / pkg / "__init__.py").write_text("")
        (root / pkg / "sub" / "k.py").write_text(src)
    (root / "tests").mkdir()
    (root / "tests" / "__init__.py").write_text("")
    (root / "benchmarks").mkdir()
    (root / "benchmarks" / "b.py").write_text("z = 3\n")
    return root


def _cache(root: Path) -> list[Path]:
    cache = root / "swarm" / "sub" / "__pycache__"
    cache.mkdir()
    (cache / "k.f-3.py311.nbi").write_bytes(b"index")
    (cache / "k.f-3.py311.1.nbc").write_bytes(b"data")
    (cache / "k.cpython-311.pyc").write_bytes(b"bytecode")
    return sorted(p.relative_to(root) for p in cache.glob("*.nb*"))


def test_the_same_sources_get_the_trees_cache(compare: ModuleType, tmp_path: Path) -> None:
    src, dst = _tree(tmp_path / "tree"), _tree(tmp_path / "ref")
    files = _cache(src)
    (dst / "benchmarks" / "b.py").write_text("z = 4\n")  # outside the packages: no kernel there
    (dst / "tests" / "t.py").write_text("")
    assert compare.share_numba_cache(src, dst) == ["agents", "swarm"]
    assert sorted(p.relative_to(dst) for p in (dst / "swarm" / "sub" / "__pycache__").iterdir()) == files
    assert all((dst / f).read_bytes() == (src / f).read_bytes() for f in files)


@pytest.mark.parametrize(
    "change",
    [
        lambda d: (d / "agents" / "sub" / "k.py").write_text("y = 3\n"),  # another package's file differs
        lambda d: (d / "swarm" / "sub" / "new.py").write_text(""),  # REF has a file the tree has not
        lambda d: (d / "sim").mkdir() or (d / "sim" / "__init__.py").write_text(""),  # another package
    ],
)
def test_one_differing_source_anywhere_in_the_packages_shares_nothing(
    compare: ModuleType, tmp_path: Path, change: object
) -> None:
    src, dst = _tree(tmp_path / "tree"), _tree(tmp_path / "ref")
    _cache(src)
    change(dst)  # type: ignore[operator]
    assert compare.share_numba_cache(src, dst) == []
    assert not (dst / "swarm" / "sub" / "__pycache__").exists()
