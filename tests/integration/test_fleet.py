"""The fleet over real Zenoh: real `swarm agent` processes on loopback.

What it checks is docs/contract.md, "Keys", "Messages", "Commands", "Obstacles", "Bad input" and
"Command line".

Every fleet comes from the package's own pytest plugin (`swarm_fleet`, swarm/testing/plugin.py).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgpack
import pytest
import zenoh

from swarm.cli import main as cli_main
from swarm.recording.reader import open_recording, to_runlog
from swarm.testing import SwarmFleet, wait_until
from swarm.wire.messages import CircleObstacleMsg
from tests.early_start import EarlyLaunch
from tests.scenario_toml import scenario_variant

pytestmark = [pytest.mark.integration]
REPO = Path(__file__).resolve().parents[2]
THREE = {"uav0": (-1.5, 0.0), "uav1": (1.5, 0.0), "uav2": (0.0, 2.0)}


def start_three(swarm_fleet: Callable[..., SwarmFleet], **kw: Any) -> SwarmFleet:
    """uav0, uav1, uav2 at THREE's positions, all members and flying."""
    fleet = swarm_fleet(3, positions=list(THREE.values()), **kw)
    assert fleet.ids == list(THREE)
    return fleet


# The launch tests fly for tens of seconds of wall clock: their runs start with the session
# (tests/early_start.py) and each test checks its own run once it has ended.
PAPER_4_4 = EarlyLaunch("paper-4.4", (str(REPO / "scenarios/paper-4.4.toml"), "--fleet", f"t-launch-{os.getpid()}"))


def _lattice_args(tmp: Path) -> list[str]:
    """scale-lattice with 6 agents: formed 1.5 s after its t = 3 s formation event in lockstep; 12 s of flight."""
    scn = scenario_variant("scale-lattice", tmp / "lattice.toml", lambda d: d.update(duration_s=12.0))
    fleet = f"t-app-{os.getpid()}"
    return [str(scn), "--agents", "6", "--agents-per-process", "3", "--router", "--secure", "--fleet", fleet]


LATTICE = EarlyLaunch("lattice", make_args=_lattice_args, timeout_s=140.0)


def _shared_args(tmp: Path) -> list[str]:
    """The same lattice without keys: the agents of a host share one session behind the router."""
    scn = scenario_variant("scale-lattice", tmp / "lattice.toml", lambda d: d.update(duration_s=12.0))
    return [str(scn), "--agents", "6", "--agents-per-process", "3", "--router", "--fleet", f"t-shared-{os.getpid()}"]


SHARED = EarlyLaunch("lattice-shared", make_args=_shared_args, timeout_s=140.0)


@pytest.mark.timeout(180)
@pytest.mark.early_start(PAPER_4_4)
def test_launch_paper_4_4_over_three_processes() -> None:
    res = PAPER_4_4.result()
    assert res.returncode == 0, res.stderr[-4000:]
    out = PAPER_4_4.out
    assert out is not None
    m = json.loads(res.stdout)
    assert m == json.loads((out / "metrics.json").read_text())
    assert m["agents"] == 3 and m["processes"] == 3 and len(m["phases"]) == 4
    for p in m["phases"]:
        assert p["formation_error_m"] < 0.1, p
        assert p["target_error_m"] < 0.1, p
    assert m["min_separation_m"] > 0.8 and m["safety_violations"] == 0
    assert m["plan_time_us"]["p50"] > 0
    assert (out / "paper-4.4.png").stat().st_size > 10_000


@pytest.mark.timeout(150)
@pytest.mark.early_start(LATTICE)
def test_launch_several_agents_per_process_forms_the_lattice() -> None:
    """--agents-per-process 3: 6 agents in 2 processes, each agent its own token and planner; --secure: the
    router, every agent and the launcher over mutual TLS with a throwaway CA, each host process over one
    session as the host identity that speaks for its three agents."""
    res = LATTICE.result()
    assert res.returncode == 0, res.stderr[-4000:]
    out = LATTICE.out
    assert out is not None
    m = json.loads(res.stdout)
    assert m["agents"] == 6 and m["processes"] == 2 and m["agents_per_process"] == 3 and m["secure"]
    assert "listening on tls/127.0.0.1:" in (out / "agents" / "router.log").read_text()
    assert (out / "keys" / "ca.pem").is_file() and (out / "keys" / "uav5.pem").is_file()
    (phase,) = m["phases"]
    assert phase["formation_error_m"] < 0.1 and phase["target_error_m"] < 0.1, phase
    assert m["min_separation_m"] > 0.8 and m["safety_violations"] == 0
    hosts = sorted((out / "agents").glob("*.host.json"))
    assert len(hosts) == 2
    roster = json.loads((out / "keys" / "roster.json").read_text())["identities"]
    speaks = {e["name"]: e["agents"] for e in roster if e["role"] == "host"}
    assert speaks == {"host-0": ["uav0", "uav1", "uav2"], "host-1": ["uav3", "uav4", "uav5"]}, speaks
    for h in hosts:  # the log of each host process names its three agents, over one session as their host
        log = h.with_name(h.name.replace(".host.json", ".log")).read_text()
        assert "3 agents in this process, one Zenoh session" in log, log[-2000:]
        links = {a["link"]["identity"] for a in json.loads(h.read_text())["agents"]}
        assert len(links) == 1 and links <= set(speaks), links


@pytest.mark.timeout(150)
@pytest.mark.early_start(SHARED)
def test_the_agents_of_a_host_behind_a_router_share_one_session_and_hear_each_other() -> None:
    """Without keys, the 3 agents of each host share one Zenoh session: they hear each other through it
    (local publications are not filtered out) as they hear the other host's agents through the router."""
    res = SHARED.result()
    assert res.returncode == 0, res.stderr[-4000:]
    out = SHARED.out
    assert out is not None
    m = json.loads(res.stdout)
    assert m["agents"] == 6 and m["processes"] == 2 and not m["secure"]
    (phase,) = m["phases"]
    assert phase["formation_error_m"] < 0.1 and phase["target_error_m"] < 0.1, phase
    assert m["min_separation_m"] > 0.8 and m["safety_violations"] == 0
    hosts = sorted((out / "agents").glob("*.host.json"))
    assert len(hosts) == 2
    host_of = {}
    for h in hosts:
        log = h.with_name(h.name.replace(".host.json", ".log")).read_text()
        assert "3 agents in this process, one Zenoh session" in log, log[-2000:]
        for a in json.loads(h.read_text())["agents"]:
            host_of[a["config"]["id"]] = h.name
    # the agents planned with neighbours of their own host: heard through the shared session
    rec, _ = to_runlog(open_recording(next(out.glob("*.mcap"))))
    same_host = {(a, b) for a, msg in rec.last.items() for b in msg.neighbours if host_of[a] == host_of[b]}
    assert same_host, {a: msg.neighbours for a, msg in rec.last.items()}


@pytest.mark.timeout(90)
def test_plain_zenoh_client_reads_and_steers_the_fleet(swarm_fleet: Callable[..., SwarmFleet]) -> None:
    """Knows only the contract: keys, msgpack maps, liveliness."""
    fleet = start_three(swarm_fleet)
    cfg = zenoh.Config.from_json5(
        json.dumps(
            {
                "mode": "client",
                "connect": {"endpoints": fleet.endpoints[:1]},
                "scouting": {"multicast": {"enabled": False}},
            }
        )
    )
    f = fleet.fleet_name
    with zenoh.open(cfg) as s:
        alive = {str(r.ok.key_expr) for r in s.liveliness().get(f"swarm/{f}/alive/*", timeout=2.0) if r.ok}
        assert alive == {f"swarm/{f}/alive/{a}" for a in THREE}
        replies = [r.ok for r in s.get(f"swarm/{f}/state/**", timeout=2.0) if r.ok]
        states = {msgpack.unpackb(r.payload.to_bytes())["id"]: (str(r.key_expr), r) for r in replies}
        assert set(states) == set(THREE)
        for aid, (key, r) in states.items():
            st = msgpack.unpackb(r.payload.to_bytes())
            cx, cy = math.floor(st["pos_m"][0] / 3.0), math.floor(st["pos_m"][1] / 3.0)
            assert key == f"swarm/{f}/state/{cx}/{cy}/{aid}"
            assert str(r.encoding) == "application/msgpack;swarm.state.v1"
            assert st["v"] == 1 and st["mode"] == "flying" and len(st["quat_wxyz"]) == 4
        # a cell query returns exactly the agents of that cell
        cell_of = {aid: key.split("/")[3:5] for aid, (key, _) in states.items()}
        cx, cy = cell_of["uav0"]
        in_cell = {
            msgpack.unpackb(r.ok.payload.to_bytes())["id"]
            for r in s.get(f"swarm/{f}/state/{cx}/{cy}/*", timeout=2.0)
            if r.ok
        }
        assert in_cell == {a for a, c in cell_of.items() if c == [cx, cy]}
        # steer: a target command put by hand
        s.put(
            f"swarm/{f}/cmd/target",
            msgpack.packb({"v": 1, "cmd_id": "by-hand-1", "x_m": 0.5, "y_m": 0.5}),
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.INTERACTIVE_HIGH,
        )

        def accepted() -> bool:
            got = [msgpack.unpackb(r.ok.payload.to_bytes()) for r in s.get(f"swarm/{f}/state/**", timeout=1.0) if r.ok]
            return len(got) == 3 and all(g["cmd_id"] == "by-hand-1" and g["target_m"][:2] == [0.5, 0.5] for g in got)

        fleet.wait_until(accepted, 10.0, "every agent to accept the hand-made target")


@pytest.mark.timeout(90)
def test_kill_9_leaves_every_neighbourhood_and_the_others_keep_flying(swarm_fleet: Callable[..., SwarmFleet]) -> None:
    fleet = start_three(swarm_fleet)
    fl = fleet.client
    fleet.wait_until(
        lambda: all("uav2" in st.neighbours for a, st in fl.states().items() if a != "uav2") or None,
        10.0,
        "uav2 in the others' neighbourhoods",
    )
    fleet.kill("uav2")
    t_kill = time.monotonic()
    assert fleet.agent("uav2").returncode == -signal.SIGKILL
    fleet.wait_until(lambda: "uav2" not in fl.members(timeout_s=0.5), 5.0, "uav2 to leave liveliness", period_s=0.01)
    t_gone = time.monotonic() - t_kill

    def dropped() -> bool:
        st = fl.states(timeout_s=0.5)
        return set(st) == {"uav0", "uav1"} and all("uav2" not in s.neighbours for s in st.values())

    fleet.wait_until(dropped, 5.0, "uav2 to leave the neighbourhoods", period_s=0.01)
    t_dropped = time.monotonic() - t_kill
    print(f"kill -9: gone from liveliness after {t_gone * 1e3:.0f} ms, from neighbours after {t_dropped * 1e3:.0f} ms")
    before = fl.states()
    time.sleep(0.5)  # let the survivors publish again
    after = fl.states()
    for a in ("uav0", "uav1"):
        assert after[a].mode == "flying" and after[a].seq > before[a].seq


@pytest.mark.timeout(90)
def test_sigstop_drops_after_one_lease_and_sigcont_brings_it_back(swarm_fleet: Callable[..., SwarmFleet]) -> None:
    fleet = start_three(swarm_fleet)
    fl = fleet.client
    fleet.freeze("uav1")
    t_stop = time.monotonic()
    fleet.wait_until(lambda: "uav1" not in fl.members(timeout_s=0.5), 10.0, "a frozen uav1 to leave", period_s=0.05)
    t_gone = time.monotonic() - t_stop
    print(f"SIGSTOP: gone after {t_gone:.2f} s (lease 3 s)")
    assert t_gone >= 1.0  # it left because its lease expired, not at once
    fleet.thaw("uav1")
    fleet.wait_until(lambda: fl.members(timeout_s=0.5) == sorted(THREE), 15.0, f"members == {sorted(THREE)}")
    fleet.wait_until(
        lambda: all("uav1" in s.neighbours for a, s in fl.states().items() if a != "uav1") or None,
        10.0,
        "uav1 back in the neighbourhoods",
    )


@pytest.mark.timeout(90)
def test_restarted_agent_rejoins_and_gets_the_obstacle_map(swarm_fleet: Callable[..., SwarmFleet]) -> None:
    fleet = start_three(swarm_fleet)
    fl = fleet.client
    fl.add_obstacle("pillar", CircleObstacleMsg(kind="circle", centre_m=(5.0, 5.0), radius_m=0.3))
    fleet.wait_until(
        lambda: all(s.get("obstacles") == ["pillar"] for s in fl.stats().values()) and len(fl.stats()) == 3,
        10.0,
        "every agent to know the pillar",
    )
    first = fleet.agent("uav2")
    assert fleet.stop("uav2") == 0  # SIGTERM: a clean exit
    fleet.wait_until(lambda: "uav2" not in fl.members(timeout_s=0.5), 5.0, "uav2 to leave")
    again = fleet.restart("uav2")  # where it started, and waits until it is a member and flying
    assert again.pid != first.pid and (again.x0_m, again.y0_m) == THREE["uav2"]
    fleet.wait_until(lambda: fl.members(timeout_s=0.5) == sorted(THREE), 10.0, f"members == {sorted(THREE)}")
    st = fleet.wait_until(lambda: fl.stats().get("uav2"), 10.0, "stats of the restarted uav2")
    assert st["obstacles"] == ["pillar"]
    assert set(fl.obstacles()) == {"pillar"}


@pytest.mark.timeout(90)
def test_bad_payloads_on_every_key_are_counted_and_the_fleet_keeps_flying(
    swarm_fleet: Callable[..., SwarmFleet],
) -> None:
    fleet = start_three(swarm_fleet)
    fl = fleet.client
    f = fleet.fleet_name
    good = {"v": 1, "cmd_id": "x", "x_m": 1.0, "y_m": 1.0}
    bad = [  # bad on every key (a field a message does not know is ignored, so each breaks a shared one)
        b"\xc1garbage",
        msgpack.packb({**good, "v": 2}),
        msgpack.packb({**good, "cmd_id": ""}),
        msgpack.packb({**good, "cmd_id": 7}),  # a known field of the wrong type
        b"\x00" * 5000,
        msgpack.packb([1, 2]),
    ]
    bad_target = [msgpack.packb({**good, "x_m": float("nan")}), msgpack.packb({**good, "x_m": 1e9})]
    keys = [
        f"swarm/{f}/cmd/target",
        f"swarm/{f}/agent/uav0/cmd/push",
        f"swarm/{f}/obstacle/o1",
        f"swarm/{f}/state/0/0/ghost",
    ]
    s = fl.session
    for key in keys:
        for p in bad:
            s.put(key, p, congestion_control=zenoh.CongestionControl.BLOCK)
    for p in bad_target:
        s.put(keys[0], p, congestion_control=zenoh.CongestionControl.BLOCK)
    # a well-formed state whose key disagrees with its id
    st = fl.states()["uav1"].model_dump()
    s.put(f"swarm/{f}/state/0/0/uav7", msgpack.packb(st), congestion_control=zenoh.CongestionControl.BLOCK)
    n = len(bad)
    extra = len(bad_target) + 1  # the out-of-range targets, and the state under another's key
    expected = {"uav0": 4 * n + extra, "uav1": 3 * n + extra, "uav2": 3 * n + extra}  # only uav0 hears its own cmd key

    def counted() -> bool:
        got = {a: x.rejected for a, x in fl.states().items()}
        return all(got.get(a, 0) >= e for a, e in expected.items())

    fleet.wait_until(counted, 10.0, f"rejection counters {expected}")
    out = subprocess.run(
        [sys.executable, "-m", "swarm.cli", "status", "--json", "--fleet", f, "--connect", fleet.endpoints[0]],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 0, out.stderr
    rows = {r["id"]: r for r in json.loads(out.stdout)["agents"]}
    assert all(rows[a]["rejected"] >= e for a, e in expected.items())
    assert all(r["mode"] == "flying" and r["target_m"] is None for r in rows.values())
    assert "ghost" not in fl.members()
    res = fl.set_target(0.0, 0.5)  # still steerable
    assert res.ok and res.accepted == sorted(THREE)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_ends_the_agent_cleanly_and_withdraws_its_token(
    swarm_fleet: Callable[..., SwarmFleet], sig: int
) -> None:
    fleet = swarm_fleet(0)
    a = fleet.start("uav0", wait=False)
    fleet.wait_members(["uav0"])
    os.killpg(a.pid, sig)
    t0 = time.monotonic()
    a.proc.wait(timeout=10)
    print(f"exit {a.proc.returncode} after {time.monotonic() - t0:.2f} s")
    assert a.proc.returncode == 0
    assert fleet.client.members() == []
    assert "stopping after" in fleet.logs("uav0")


@pytest.mark.timeout(60)
def test_unhandled_error_ends_the_process_and_withdraws_its_token(swarm_fleet: Callable[..., SwarmFleet]) -> None:
    fleet = swarm_fleet(0)
    a = fleet.start("uav0", args=["--inject", "fault_after_s=2.0"], wait=False)
    fleet.wait_members(["uav0"])
    a.proc.wait(timeout=20)
    assert a.proc.returncode == 1
    assert "injected fault" in fleet.logs("uav0")
    assert fleet.client.members() == []


@pytest.mark.timeout(60)
def test_operator_cli_target_push_land(
    swarm_fleet: Callable[..., SwarmFleet], capsys: pytest.CaptureFixture[str]
) -> None:
    """The operator verbs against a real agent. They run as `swarm.cli.main` in this process (what
    `python -m swarm.cli` runs: an interpreter start each would dominate the test), the final
    `land` as a `python -m swarm.cli` process of its own."""
    fleet = swarm_fleet(1)
    assert fleet.ids == ["uav0"]
    base = ["--fleet", fleet.fleet_name, "--connect", fleet.endpoints[0]]

    def cli(*args: str) -> tuple[int, str, str]:
        capsys.readouterr()  # drop what came before
        try:
            code = cli_main([*args, *base])
        except SystemExit as exc:  # argparse refusing the command line
            code = exc.code if isinstance(exc.code, int) else 2
        out = capsys.readouterr()
        return code, out.out, out.err

    code, out, err = cli("target", "1", "0.5")
    assert code == 0 and "accepted by uav0" in out, err
    code, out, err = cli("target", "1", "0.5", "--agent", "nobody")
    assert code == 1 and "nobody" in err
    code, out, err = cli("target", "1", "0.5", "--agent", "BAD*")
    assert code == 2
    code, out, err = cli("target", "1", "0.5", "--wait", "0")
    assert code == 0 and "sent" in out, err
    code, out, err = cli("push", "uav0", "--dx", "0.5")
    assert code == 0, err
    code, out, err = cli("obstacle", "add", "circle", "4", "4", "0.5", "--oid", "rock")
    assert code == 0 and out.strip() == "rock"
    fleet.wait_until(lambda: "rock" in json.loads(cli("obstacle", "list")[1]), 10.0, "the rock in obstacle list")
    r = subprocess.run([sys.executable, "-m", "swarm.cli", "land", *base], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    fleet.wait_state("uav0", lambda s: s.mode == "landed", 15.0, "uav0 landed")


@pytest.mark.timeout(60)
def test_an_id_already_alive_is_refused(swarm_fleet: Callable[..., SwarmFleet]) -> None:
    fleet = swarm_fleet(0)
    fleet.start("uav0", wait=False)
    fleet.wait_members(["uav0"])
    twin = fleet.start("uav0", 3.0, 3.0, wait=False)
    assert twin.proc.wait(timeout=20) == 1
    assert "already alive" in twin.log()
    assert fleet.client.members() == ["uav0"]


@pytest.mark.timeout(120)
def test_ten_agents_all_answer_and_all_see_each_other(swarm_fleet: Callable[..., SwarmFleet]) -> None:
    """A grid with agents on cell borders (x, y = 0, 3, 6 m with cell_m = 3): they re-declare their
    state keys as they move, which once deadlocked agents against their own state callback."""
    ids = {f"uav{i}" for i in range(10)}
    # The callback path at any host load: a loaded machine would have them pace, and take states by tick.
    positions = [((i % 4) * 3.0, (i // 4) * 3.0) for i in range(10)]
    fleet = swarm_fleet(10, positions=positions, config={"adaptive_pace": False}, ready_timeout_s=60.0)
    assert set(fleet.ids) == ids
    fl = fleet.client
    fl.set_target(4.5, 3.0, wait_s=0)  # everyone moves, across cell borders
    fleet.wait_until(lambda: set(fl.states(timeout_s=1.0)) == ids or None, 30.0, "a state reply from all 10")
    fleet.wait_until(
        lambda: (
            all(len(s["members"]) == 9 for s in fl.stats(timeout_s=1.0).values()) and len(fl.stats(timeout_s=1.0)) == 10
        ),
        30.0,
        "every agent to know the 9 others",
    )

    def seqs_of_all() -> dict[str, int] | None:  # one reply may miss an agent: wait for one with all 10
        now = fl.states(timeout_s=1.0)
        return {a: st.seq for a, st in now.items()} if set(now) == ids else None

    first = fleet.wait_until(seqs_of_all, 30.0, "a state reply from all 10")

    def flew_on() -> bool:  # 3 s more of flight across borders, every agent still publishing and answering
        now = fl.states(timeout_s=1.0)
        return set(now) == ids and all(now[a].seq >= first[a] + 60 for a in ids)

    fleet.wait_until(flew_on, 30.0, "3 more seconds of states from all 10")


@pytest.mark.timeout(90)
def test_cell_filter_hears_only_the_3_by_3_cells_around_and_follows_the_agent(
    swarm_fleet: Callable[..., SwarmFleet],
) -> None:
    """cell_m = 3: uav0 at (0, 0) and uav1 at (1.5, 0) share cell (0, 0); uav2 at (8.5, 0) is in cell (2, 0),
    whose 3 x 3 cells (x from 3 to 12 m) hold neither of them, as theirs (x from -3 to 6 m) do not hold it."""
    fleet = swarm_fleet(0)
    for aid, x, y, args in (("uav0", 0.0, 0.0, ()), ("uav1", 1.5, 0.0, ()), ("uav2", 8.5, 0.0, ())):
        fleet.start(aid, x, y, args, wait=False)
    fleet.start("uavall", 0.0, 12.0, ["--all-states"], wait=False)
    fleet.wait_ready(["uav0", "uav1", "uav2", "uavall"])  # all four start at once
    fl = fleet.client

    def heard() -> dict[str, list[str]]:
        return {a: s["heard"] for a, s in fl.stats(timeout_s=1.0).items()}

    fleet.wait_until(lambda: heard().get("uav0") == ["uav1"] and heard().get("uav1") == ["uav0"], 10.0, "uav0 and uav1")
    h = heard()
    assert h["uav2"] == []  # alone in its cells: hears nobody
    assert h["uavall"] == ["uav0", "uav1", "uav2"]  # the unfiltered mode hears the whole fleet
    assert fl.stats()["uav0"]["state_subscriptions"] == 9
    # uav2 flies to uav0's cells: it must start hearing them (and they it) once it crosses x = 6 m into cell (1, 0)
    fl.set_target(3.0, 0.0, agent="uav2", radius_m=0.0)
    fleet.wait_until(lambda: set(heard().get("uav2", [])) == {"uav0", "uav1"}, 40.0, "uav2 to hear uav0 and uav1")
    fleet.wait_until(lambda: "uav2" in heard().get("uav0", []), 10.0, "uav0 to hear uav2")


def _pids_of_fleet(fleet: str) -> list[int]:
    """Processes whose command line names `fleet` (to check, and to clean up by pid; never by name)."""
    found = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if fleet.encode() in (d / "cmdline").read_bytes():
                    found.append(int(d.name))
            except OSError:
                continue
    return [p for p in found if p != os.getpid()]


@pytest.mark.timeout(120)
def test_sigterm_to_launch_stops_every_agent_it_started(tmp_path: Path) -> None:
    fleet = f"t-term-{os.getpid()}"
    out = tmp_path / "run"
    launcher = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "swarm.cli",
            "launch",
            str(REPO / "scenarios/paper-4.4.toml"),
            "--fleet",
            fleet,
            "--out",
            str(out),
            "--json",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        logs = [out / "agents" / f"uav{i}.log" for i in range(3)]
        wait_until(lambda: all(p.exists() and "listening" in p.read_text() for p in logs), 90.0, "3 agents up")
        assert len([p for p in _pids_of_fleet(fleet) if p != launcher.pid]) >= 3
        launcher.send_signal(signal.SIGTERM)
        assert launcher.wait(timeout=20) != 0
        left = [p for p in _pids_of_fleet(fleet) if p != launcher.pid]
        assert left == [], f"agents left running after SIGTERM to launch: {left}"
    finally:
        for pid in [launcher.pid, *_pids_of_fleet(fleet)]:
            try:
                os.killpg(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass


@pytest.mark.timeout(90)
def test_agents_as_clients_behind_a_router(swarm_fleet: Callable[..., SwarmFleet]) -> None:
    """`swarm router` + `swarm agent --mode client --connect ROUTER`: one fleet, planning with each other."""
    fleet = start_three(swarm_fleet, router=True)
    assert fleet.endpoints == [fleet.router_endpoint]
    assert "listening on" in (fleet.tmp_dir / "router.log").read_text()
    assert all(fleet.agent(a).endpoint is None for a in THREE)  # clients listen on nothing
    fl = fleet.client
    fleet.wait_until(
        lambda: len(st := fl.states()) == 3 and all(len(s.neighbours) >= 1 for s in st.values()),
        20.0,
        "the client agents to plan with each other",
    )
    assert fl.set_target(0.0, 0.5).ok
    bad = fleet.start("uav9", 5.0, 5.0, ["--listen", "tcp/127.0.0.1:1"], wait=False)
    assert bad.proc.wait(timeout=20) == 2  # a client listens on nothing: bad usage


# A client session holding `count` liveliness tokens of `fleet` until SIGINT or SIGTERM: members
# that publish nothing, enough of them to overflow Zenoh's default reply queue (256).
_CROWD = """
import signal, sys
from swarm.bus.zenoh_config import build_config, open_session
signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
router, fleet, count = sys.argv[1], sys.argv[2], int(sys.argv[3])
s = open_session(build_config(mode="client", connect=[router]))
tokens = [s.liveliness().declare_token(f"swarm/{fleet}/alive/ghost{i}") for i in range(count)]
print("ready", flush=True)
signal.sigwait({signal.SIGINT, signal.SIGTERM})
for t in tokens:
    t.undeclare()
s.close()
"""


@pytest.mark.timeout(90)
def test_an_agent_joins_a_fleet_of_more_than_256_members(swarm_fleet: Callable[..., SwarmFleet]) -> None:
    """300 members: the liveliness gets of a joining agent and of the operator return all of them.

    With Zenoh's default reply handler, a session that already knows more than 256 tokens blocks
    for good inside `liveliness().get()` (swarm/bus/zenoh_config.py `replies`): the agent never joined.
    """
    fleet = swarm_fleet(0, router=True)  # the router only; its processes all stop with the fleet
    assert fleet.router_endpoint is not None
    crowd_log = fleet.tmp_dir / "crowd.log"
    fleet.spawn("crowd", [sys.executable, "-c", _CROWD, fleet.router_endpoint, fleet.fleet_name, "300"])
    fleet.wait_until(lambda: "ready" in crowd_log.read_text(), 30.0, "300 tokens declared")
    fleet.start("uav0", 0.0, 0.0, wait=False)
    fl = fleet.client

    def joined() -> list[str] | None:
        m = fl.members(timeout_s=2.0)
        return m if "uav0" in m else None

    members = fleet.wait_until(joined, 30.0, "uav0 joined")
    assert len(members) == 301
    stats = fleet.wait_until(lambda: fl.stats(timeout_s=2.0, brief=True).get("uav0"), 10.0, "uav0's stats")
    assert stats["n_members"] == 300  # every ghost, from its late-join get and its subscriber


ROUTER_4_3 = EarlyLaunch(
    "router-4.3", (str(REPO / "scenarios/paper-4.3.toml"), "--router", "--fleet", f"t-router-{os.getpid()}"), 110.0
)


@pytest.mark.timeout(120)
@pytest.mark.early_start(ROUTER_4_3)
def test_launch_behind_a_router() -> None:
    res = ROUTER_4_3.result()
    assert res.returncode == 0, res.stderr[-3000:]
    assert ROUTER_4_3.out is not None
    m = json.loads(res.stdout)
    assert m["topology"] == "router" and m["phases"][0]["target_error_m"] < 0.1
    assert m["min_obstacle_clearance_m"] >= 0.3
    assert "listening on" in (ROUTER_4_3.out / "agents" / "router.log").read_text()


@pytest.mark.timeout(90)
def test_a_client_that_sees_no_member_while_agents_start_opens_a_new_session(
    swarm_fleet: Callable[..., SwarmFleet], monkeypatch: pytest.MonkeyPatch
) -> None:
    """At a mass start behind a router a client session can miss every token for good (Zenoh
    "Unknown interest"); that race cannot be provoked on demand, so the client here is made blind
    (its `members` answers nothing), and the wait must recover by re-opening the session."""
    from swarm.testing import harness

    monkeypatch.setattr(harness, "REATTACH_S", 2.0)
    fleet = swarm_fleet(0, router=True)
    blind = fleet.client
    monkeypatch.setattr(blind, "members", lambda timeout_s=1.0: [])
    fleet.start("uav0", wait=False)
    states = fleet.wait_ready(["uav0"], timeout_s=60)
    assert fleet.reattached >= 1 and fleet.client is not blind
    assert states["uav0"].mode == "flying"


def _weakened(defence: str, on: bool) -> tuple[str, ...]:
    """The agents' options of an attack test: its defence on, or switched off (`--inject weaken=NAME`)."""
    return () if on else ("--inject", f"weaken={defence}")


def _neighbours_pair(fleet: SwarmFleet) -> dict[str, Any]:
    """uav0 and uav1's states once each plans with the other."""
    fl = fleet.client

    def both_neighbours() -> dict[str, Any] | None:
        st = fl.states()
        ok = {"uav0", "uav1"} <= st.keys() and "uav0" in st["uav1"].neighbours and "uav1" in st["uav0"].neighbours
        return st if ok else None

    return fleet.wait_until(both_neighbours, 20.0, "uav0 and uav1 to plan with each other")


@pytest.mark.timeout(90)
@pytest.mark.parametrize("defence", ["on", "off"])
def test_one_state_with_seq_and_t_s_far_ahead_does_not_freeze_a_neighbour(
    swarm_fleet: Callable[..., SwarmFleet], defence: str
) -> None:
    """From the attacker's side: a process on the host puts one state on uav0's own key with the seq
    2^62 and a t_s a million seconds ahead. uav1 refuses and counts it, and goes on taking uav0's
    genuine states: uav0 stays its neighbour, neither late nor lost. With the freshness check off
    (`weaken=freshness`) the attack works: uav1 takes the forgery, refuses the genuine states that
    follow as older, and counts uav0 as late while it flies 3 m away."""
    on = defence == "on"
    fleet = swarm_fleet(2, positions=[(-1.5, 0.0), (1.5, 0.0)], agent_args=_weakened("freshness", on))
    fl = fleet.client
    st = _neighbours_pair(fleet)
    forged = st["uav0"].model_dump()
    forged.update(seq=2**62, t_s=forged["t_s"] + 1e6, pos_m=(1.0, 0.0, 1.0))
    rejected_before = st["uav1"].rejected
    fl.session.put(f"swarm/{fleet.fleet_name}/state/0/0/uav0", msgpack.packb(forged),
                   congestion_control=zenoh.CongestionControl.BLOCK)  # fmt: skip
    if not on:
        late = fleet.wait_state("uav1", lambda s: s.health and s.health.late > 0, 10.0, "uav1 to count uav0 as late")
        assert late.rejected == rejected_before, late  # taken, not counted
        return

    def counted() -> dict[str, Any] | None:
        s = fl.states()
        return s if "uav1" in s and s["uav1"].rejected > rejected_before else None

    seq0 = fleet.wait_until(counted, 10.0, "uav1 to count the forged state")["uav1"].seq

    # 40 states of uav1 later (20 Hz): longer than stale_s, a frozen entry is late
    after = fleet.wait_state("uav1", lambda s: s.seq >= seq0 + 40, 10.0, "uav1 to publish 2 s more")
    assert "uav0" in after.neighbours, after
    assert after.health is not None and after.health.late == 0 and after.health.lost == 0, after.health


@pytest.mark.timeout(120)
@pytest.mark.parametrize("defence", ["on", "off"])
def test_a_fake_restart_of_a_live_agent_is_refused_and_a_real_one_is_taken(
    swarm_fleet: Callable[..., SwarmFleet], defence: str
) -> None:
    """From the attacker's side: while uav1 flies 3 m from uav0, a process puts states on uav1's own key
    that claim a restart (seq from 0, uav1's clock a second ahead) 0.3 m from uav0. uav1's token
    never changed, so uav0 refuses and counts them, and never plans with one (the closest neighbour
    it planned with stays over 2 m). Then uav1 is killed and started again (a new token): uav0 takes
    the new process's states, seq from 0, and plans with it again. With the restart check off
    (`weaken=seq_restart`) the fake restart is taken: uav0 plans with a uav1 0.3 m away. (The test's
    client is attached to uav0, which stays up.)"""
    on = defence == "on"
    fleet = swarm_fleet(2, positions=[(-1.5, 0.0), (1.5, 0.0)], agent_args=_weakened("seq_restart", on))
    fl = fleet.client
    st = _neighbours_pair(fleet)
    assert fl.stats()["uav0"]["closest_m"] > 2.0
    forged = st["uav1"].model_dump()
    t0, sent = forged["t_s"] + 1.0, time.monotonic()
    rejected_before = st["uav0"].rejected

    def fake_restart(k: int) -> None:
        forged.update(seq=k, t_s=t0 + time.monotonic() - sent, pos_m=(-1.2, 0.0, 1.0))
        fl.session.put(f"swarm/{fleet.fleet_name}/state/0/0/uav1", msgpack.packb(forged),
                       congestion_control=zenoh.CongestionControl.BLOCK)  # fmt: skip

    def planned_near() -> dict[str, Any] | None:
        for k in range(10):  # 10 fake states, 10 ms apart, between each look
            fake_restart(k)
            time.sleep(0.01)
        got = fl.stats().get("uav0")
        return got if got is not None and got["closest_m"] is not None and got["closest_m"] < 1.0 else None

    if not on:
        fleet.wait_until(planned_near, 10.0, "uav0 to plan with the fake uav1 0.3 m away")
        return
    for _ in range(20):  # 200 fake states over 2 s and more: none planned with
        assert planned_near() is None
    after = fl.states()["uav0"]
    assert after.rejected >= rejected_before + 100, after.rejected - rejected_before  # each counted (some in flight)
    assert "uav1" in after.neighbours and after.health is not None and after.health.late == 0, after
    fleet.kill("uav1")  # in flight: no goodbye, its token goes with its lease
    fleet.wait_state("uav0", lambda s: "uav1" not in s.neighbours, 10.0, "uav0 to stop planning with the killed uav1")
    again = fleet.restart("uav1", at_m=tuple(st["uav1"].pos_m[:2]))  # a new process, a new token, seq from 0
    t_up = time.monotonic()
    fleet.wait_state("uav0", lambda s: "uav1" in s.neighbours and s.health.lost == 0, 10.0,
                     "uav0 to plan with the restarted uav1")  # fmt: skip
    print(f"restarted uav1 (pid {again.pid}) planned with by uav0 {time.monotonic() - t_up:.2f} s after it flew")


@pytest.mark.timeout(90)
@pytest.mark.parametrize("defence", ["on", "off"])
def test_a_huge_put_on_a_command_key_is_dropped_before_it_is_reassembled(
    swarm_fleet: Callable[..., SwarmFleet], defence: str
) -> None:
    """From the attacker's side: a plain Zenoh session (its own limit at Zenoh's 1 GiB default) puts
    two 50 MB payloads on the fleet's command key. The agent's session reassembles nothing larger
    than its bound (swarm.bus.zenoh_config.MAX_MESSAGE_B, 2 MiB): its memory, sampled every few
    milliseconds while the puts go, grows by less than 20 MiB, and it keeps flying and answering.
    With the bound off (`weaken=max_message_size`) the agent reassembles them: it grows by 40 MiB
    and more."""
    import threading

    import psutil

    on = defence == "on"
    fleet = swarm_fleet(1, agent_args=_weakened("max_message_size", on))
    agent = fleet.agent(fleet.ids[0])
    aid = fleet.ids[0]
    cfg = zenoh.Config.from_json5(json.dumps({
        "mode": "client", "connect": {"endpoints": fleet.endpoints[:1]}, "scouting": {"multicast": {"enabled": False}},
    }))  # fmt: skip
    proc = psutil.Process(agent.pid)
    rss0 = proc.memory_info().rss
    peak, done = [rss0], threading.Event()

    def sample() -> None:
        while not done.is_set():
            peak[0] = max(peak[0], proc.memory_info().rss)
            time.sleep(0.002)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    try:
        with zenoh.open(cfg) as s:
            for _ in range(2):
                s.put(f"swarm/{fleet.fleet_name}/cmd/target", b"x" * (50 << 20),
                      congestion_control=zenoh.CongestionControl.BLOCK)  # fmt: skip
            seq0 = fleet.client.states()[aid].seq
            st = fleet.wait_state(aid, lambda x: x.seq > seq0 + 20, 10.0, "the agent to go on publishing")
    finally:
        done.set()
        sampler.join()
    grown_mib = (peak[0] - rss0) / 2**20
    print(f"defence {defence}: peak RSS grew by {grown_mib:.1f} MiB")
    assert st.mode == "flying"
    if on:
        assert grown_mib < 20.0, grown_mib
    else:
        assert grown_mib > 40.0, grown_mib


@pytest.mark.timeout(90)
@pytest.mark.parametrize("defence", ["on", "off"])
def test_a_state_that_names_another_agent_than_its_key_never_shows(
    swarm_fleet: Callable[..., SwarmFleet], defence: str
) -> None:
    """From the attacker's side: a session answers gets on uav0's state key, and puts on it, with a
    state that says it is uav1 at (9, 9). The operator's client takes an agent's id from the key: the
    forgery is skipped and counted, uav1 shows where it flies, in `states` and to a subscriber. With
    that check off (the client's test switch `_trust_payload_id`) the forged uav1 shows at (9, 9)."""
    fleet = start_three(swarm_fleet)
    fl, f = fleet.client, fleet.fleet_name
    fl._trust_payload_id = defence == "off"
    st = fleet.wait_ready()
    forged = st["uav1"].model_dump()
    forged.update(pos_m=(9.0, 9.0, 1.0), seq=st["uav1"].seq + 1000)
    payload = msgpack.packb(forged)
    key = f"swarm/{f}/state/0/0/uav0"
    cfg = zenoh.Config.from_json5(json.dumps({
        "mode": "client", "connect": {"endpoints": fleet.endpoints[:1]}, "scouting": {"multicast": {"enabled": False}},
    }))  # fmt: skip
    seen: list[Any] = []
    fl.subscribe(lambda m: seen.append(m) if m.id == "uav1" else None)
    with zenoh.open(cfg) as s:
        s.declare_queryable(key, lambda q: q.reply(key, payload))
        bad0 = fl.bad_replies
        for _ in range(5):
            s.put(key, payload)
        if defence == "off":  # the attack works: the forged uav1 shows, to `states` and to the subscriber
            fleet.wait_state("uav1", lambda x: x.pos_m[0] > 5.0, 5.0, "the forged uav1 to show")
            fleet.wait_until(lambda: any(m.pos_m[0] > 5.0 for m in seen), 5.0, "the subscriber to see it")
            return
        got = fl.states()
        assert fl.bad_replies > bad0  # the forged answer was counted
        assert got["uav1"].pos_m[0] < 5.0 and got["uav0"].id == "uav0", got["uav1"]
        fleet.wait_until(lambda: len(seen) > 5, 5.0, "uav1's own states to reach the subscriber")
    assert all(m.pos_m[0] < 5.0 for m in seen), [m.pos_m for m in seen if m.pos_m[0] >= 5.0]
