"""The recording commands end to end: `swarm sim --mcap` twice, `swarm plot`, `swarm sim --foxglove`."""

from __future__ import annotations

import json
import struct
import sys
from pathlib import Path

import pytest
from websockets.sync.client import connect as ws_connect

from swarm.bus.zenoh_config import free_port
from swarm.cli import main
from swarm.recording import open_recording
from swarm.run.process_groups import spawn_group, stop_group
from swarm.testing import wait_until

pytestmark = [pytest.mark.integration]

SCENARIO = """
name = "cli-rec"
duration_s = 3.0
seed = 5
fleet = "clirec"
state_rate_hz = 10.0

[agents]
placement = "list"
list = [{id = "a0", x0_m = -1.0, y0_m = 0.0}, {id = "a1", x0_m = 1.0, y0_m = 0.0}]

[[events]]
t_s = 1.0
kind = "target"
x_m = 0.0
y_m = 1.0
radius_m = 1.0
"""


@pytest.fixture
def scenario(tmp_path: Path) -> Path:
    p = tmp_path / "cli-rec.toml"
    p.write_text(SCENARIO)
    return p


@pytest.mark.timeout(120)
def test_sim_mcap_is_byte_identical_and_plots_like_the_run(scenario: Path, tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    assert main(["sim", str(scenario), "--json", "--out", str(tmp_path / "sa"), "--mcap", str(a)]) == 0
    assert main(["sim", str(scenario), "--json", "--out", str(tmp_path / "sb"), "--mcap", str(b)]) == 0
    assert a.read_bytes() == b.read_bytes()
    assert main(["plot", str(a), "--out", str(tmp_path / "p")]) == 0
    assert (tmp_path / "p" / "cli-rec.png").stat().st_size > 10_000
    from_file = json.loads((tmp_path / "p" / "metrics.json").read_text())
    from_run = json.loads((tmp_path / "sa" / "metrics.json").read_text())
    # The same states (as they crossed the wire: positions on its 1/1024 m grid) and events: the same
    # metrics, to within the grid (separations to 1 mm, the metrics' rounding to 0.1 mm beside).
    assert _close({**from_file, "plan_time_us": None}, from_run, 1.2e-3)
    assert from_file["safety_violations"] == from_run["safety_violations"]


@pytest.mark.timeout(120)
def test_sim_state_batch_0_writes_one_message_per_state(scenario: Path, tmp_path: Path) -> None:
    batched, single = tmp_path / "b.mcap", tmp_path / "s.mcap"
    assert main(["sim", str(scenario), "--out", str(tmp_path / "b"), "--mcap", str(batched)]) == 0
    assert main(["sim", str(scenario), "--out", str(tmp_path / "s"), "--mcap", str(single), "--state-batch", "0"]) == 0
    rb, rs = open_recording(batched), open_recording(single)
    assert [(s.t_ns, s.key, s.payload) for s in rb.samples()] == [(s.t_ns, s.key, s.payload) for s in rs.samples()]
    states = sum(s.family == "state" for s in rs.samples())
    assert rs.topics["/swarm/state"] == states and rb.topics["/swarm/state"] == 4  # a batch a second, t = 0 .. 3 s
    assert rs.batch_ns == {} and rb.batch_ns == {"/swarm/state": 1_000_000_000}
    assert batched.stat().st_size < single.stat().st_size


def _close(a: object, b: object, tol: float) -> bool:
    """Equal, numbers within `tol` (nested dicts and lists)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k], tol) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_close(x, y, tol) for x, y in zip(a, b, strict=True))
    if isinstance(a, float | int) and isinstance(b, float | int) and not isinstance(a, bool):
        return abs(a - b) <= tol
    return a == b


def test_bad_files_exit_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x00" * 100)
    for argv in (["plot", str(junk)], ["replay", str(junk), "--zenoh"], ["plot", str(tmp_path / "none.mcap")]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert "error:" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


@pytest.mark.timeout(60)
def test_sim_serves_foxglove_live(scenario: Path, tmp_path: Path) -> None:
    port = free_port()
    cmd = [sys.executable, "-m", "swarm.cli", "sim", str(scenario), "--json", "--out", str(tmp_path / "o"),
           f"--foxglove={port}"]  # fmt: skip
    log = tmp_path / "sim.log"
    proc = spawn_group(cmd, log)
    try:
        wait_until(lambda: f"ws://127.0.0.1:{port}" in log.read_text(), 30.0, "the Foxglove URL")
        with ws_connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=10) as ws:
            channels: dict[str, int] = {}
            while "/tf" not in channels:
                msg = json.loads(ws.recv(timeout=10))
                if msg["op"] == "advertise":
                    channels.update({c["topic"]: c["id"] for c in msg["channels"]})
            assert {"/tf", "/scene", "/log", "/swarm/state"} <= set(channels)
            ws.send(
                json.dumps({"op": "subscribe", "subscriptions": [{"id": 3, "channelId": channels["/swarm/state"]}]})
            )
            frame = ws.recv(timeout=20)
            while not isinstance(frame, bytes):
                frame = ws.recv(timeout=20)
        op, sub, log_time = struct.unpack_from("<BIQ", frame)
        assert op == 1 and sub == 3 and 0 <= log_time <= 3_000_000_000  # simulated time
        import msgpack

        env = msgpack.unpackb(frame[13:])
        assert env["key"].startswith("swarm/clirec/state/") and msgpack.unpackb(env["payload"])["v"] == 1
        assert proc.wait(timeout=30) == 0, log.read_text()
    finally:
        stop_group(proc, 5.0)


def test_launch_options_parse() -> None:
    from swarm.cli import build_parser

    args = build_parser().parse_args(["demo", "--no-mcap", "--foxglove=0"])
    assert args.no_mcap and args.foxglove == "0"
    args = build_parser().parse_args(["record", "--duration", "2", "-o", "x.mcap", "--fleet", "f"])
    assert args.duration == 2.0 and args.output == "x.mcap"


def test_open_recording_of_the_cli_file(scenario: Path, tmp_path: Path) -> None:
    out = tmp_path / "c.mcap"
    assert main(["sim", str(scenario), "--json", "--out", str(tmp_path / "s"), "--mcap", str(out)]) == 0
    rf = open_recording(out)
    assert rf.metadata["source"] == "sim" and rf.metadata["agents"] == "a0,a1" and rf.warnings == []
