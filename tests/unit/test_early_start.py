"""The early-start lanes (tests/early_start.py): a run that cannot start is reported to its test at once."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.early_start import EarlyLanes, EarlyLaunch


def test_a_run_whose_directory_cannot_be_made_fails_its_test_at_once_and_the_next_run_still_starts(
    tmp_path: Path,
) -> None:
    broken = EarlyLaunch("broken", ("no-such-scenario.toml",), timeout_s=60.0)
    second = EarlyLaunch("second", ("no-such-scenario.toml",), timeout_s=60.0)

    def tmp_dir(name: str) -> Path:
        if name == "broken":
            raise ValueError(f"early-{name} is not a normalized and relative path")
        (tmp_path / name).mkdir()
        return tmp_path / name

    lanes = EarlyLanes([broken, second], tmp_dir, lanes=1)
    lanes.start()
    try:
        with pytest.raises(RuntimeError, match="could not run.*not a normalized") as info:
            broken.result(timeout_s=30.0)  # waited out, it would say "did not finish"
        assert isinstance(info.value.__cause__, ValueError)
        res = second.result(timeout_s=60.0)  # the lane went on: the launcher ran and refused the file
        assert res.returncode != 0
        assert "no-such-scenario.toml" in res.stderr
    finally:
        lanes.stop()
