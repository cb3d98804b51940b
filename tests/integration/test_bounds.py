"""The bounds on what the network can make an agent do or hold (docs/contract.md, "Limits"), from the attacker's side.

Two fleets of two real agent processes: one with the defaults, one with every bound raised out of
the way (`UNBOUNDED`, AgentConfig fields). The test process plays an attacker with a plain Zenoh
session, as anyone who reaches a fleet without keys can: it floods the stats and mission
queryables, puts states under hundreds of made-up ids, and puts more obstacles than the bound.
Each attack is checked on both fleets: bounded, the agent refuses what is beyond the bound and
counts it; unbounded, the same attack gets through, which shows that the bound did the refusing.
What a flood costs (memory, loop lateness) is measured by benchmarks/flood_queries.py, not here.
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from collections.abc import Iterator

import msgpack
import pytest
import zenoh

from swarm.testing import SwarmFleet, wait_until
from swarm.wire.messages import OBSTACLE_ENCODING, STATE_ENCODING

pytestmark = [pytest.mark.integration]
TWO = [(-1.5, 0.0), (1.5, 0.0)]
UNBOUNDED = {"stats_replies_per_s": 1e9, "mission_replies_per_s": 1e9, "max_obstacles": 10**6, "max_peers": 10**6}
STATS_RATE, MISSION_RATE = 20.0, 200.0  # AgentConfig's defaults


@pytest.fixture(scope="module", params=["bounded", "unbounded"])
def fleet(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[SwarmFleet]:
    bounded = request.param == "bounded"
    with SwarmFleet(tmp_path_factory.mktemp(request.param), config=None if bounded else UNBOUNDED) as fl:
        try:
            fl.start_fleet(2, TWO)
            yield fl
        except BaseException:
            print(fl.describe())
            raise


def _bounded(fl: SwarmFleet) -> bool:
    return fl._config_path is None


def _stats(fl: SwarmFleet) -> dict[str, dict]:
    """Both agents' stats, once their rate bound lets the test's own query through again."""

    def both() -> dict[str, dict] | None:
        st = fl.client.stats(timeout_s=1.0)
        return st if {"uav0", "uav1"} <= set(st) else None

    return fl.wait_until(both, 10.0, "stats of both")


def _flood(fl: SwarmFleet, selector: str, seconds: float, threads: int = 50) -> tuple[Counter[str], float]:
    """`threads` gets in parallel on `selector`, each again as soon as it ends, for `seconds`.

    Returns the replies each agent sent (by the agent id in the reply's key) and the flood's length.
    """
    got: Counter[str] = Counter()
    lock = threading.Lock()
    s = fl.client.session
    t0 = time.monotonic()
    deadline = t0 + seconds

    def loop() -> None:
        while time.monotonic() < deadline:
            ids = [str(r.ok.key_expr).split("/")[-2] for r in s.get(selector, timeout=2.0) if r.ok]
            with lock:
                got.update(ids)

    workers = [threading.Thread(target=loop, daemon=True) for _ in range(threads)]
    for w in workers:
        w.start()
    for w in workers:
        w.join(timeout=seconds + 10.0)
    return got, time.monotonic() - t0


@pytest.mark.timeout(120)
def test_a_flood_of_stats_and_mission_queries_is_answered_at_the_bounded_rate(fleet: SwarmFleet) -> None:
    f = fleet.fleet_name
    before = _stats(fleet)
    stats, t_stats = _flood(fleet, f"swarm/{f}/agent/*/stats", 4.0)
    # uav0 answers with the state of uav1 it remembers (on uav1's mission key); uav1 has none of its own
    mission_replies, t_mission = _flood(fleet, f"swarm/{f}/agent/uav1/mission", 4.0)
    mission = mission_replies["uav1"]
    after = _stats(fleet)
    stats_cap = STATS_RATE * t_stats + 2 * STATS_RATE + 5  # the rate for the flood's length, and one burst
    mission_cap = MISSION_RATE * t_mission + 2 * MISSION_RATE + 20
    refused = {a: after[a]["queries_refused"] - before[a]["queries_refused"] for a in after}
    if _bounded(fleet):
        assert all(stats[a] <= stats_cap for a in ("uav0", "uav1")), (stats, stats_cap)
        assert 0 < mission <= mission_cap, (mission, mission_cap)
        assert all(n > 0 for n in refused.values()), refused
    else:  # the same flood is answered in full
        assert all(stats[a] > stats_cap for a in ("uav0", "uav1")), (stats, stats_cap)
        assert mission > mission_cap, (mission, mission_cap)
        assert all(n == 0 for n in refused.values()), refused
    assert all(s.mode == "flying" for s in fleet.states().values())


@pytest.mark.timeout(120)
def test_states_under_more_made_up_ids_than_max_peers_are_refused_and_counted(fleet: SwarmFleet) -> None:
    f = fleet.fleet_name
    template = fleet.states()["uav1"].model_dump()
    rx0 = {a: x["rx_states"] for a, x in _stats(fleet).items()}
    ghosts = 1200  # above max_peers (1000); far away, so that no plan is affected
    s = fleet.client.session

    def received(upto: int) -> dict[str, dict] | None:  # every ghost so far received (taken or refused)
        st = _stats(fleet)
        return st if all(x["rx_states"] - rx0[a] >= upto for a, x in st.items()) else None

    for k in range(ghosts):  # in chunks, waiting for each: a burst beyond the state inbox would be dropped unheard
        st = {**template, "id": f"ghost{k}", "seq": 1, "t_s": time.time(), "pos_m": (500.0, 500.0 + k * 0.01, 1.0),
              "ref_m": (500.0, 500.0, 1.0), "vel_mps": (0.0, 0.0, 0.0), "target_m": None, "neighbours": []}  # fmt: skip
        s.put(f"swarm/{f}/state/0/0/ghost{k}", msgpack.packb(st), encoding=STATE_ENCODING,
              congestion_control=zenoh.CongestionControl.BLOCK)  # fmt: skip
        if k % 200 == 199 or k == ghosts - 1:
            got = fleet.wait_until(lambda k=k: received(k + 1), 20.0, f"{k + 1} ghost states received")
    for x in got.values():
        if _bounded(fleet):  # some went as others came, if the puts took longer than keep_s: never above the bound
            assert x["n_heard"] <= 1000 and x["peers_refused"] > 0 and x["rejected"] >= x["peers_refused"], x
        else:  # the table grew with every made-up id
            assert x["n_heard"] > 1000 and x["peers_refused"] == 0, x
    assert all(s.mode == "flying" for s in fleet.states().values())


@pytest.mark.timeout(150)
def test_obstacles_beyond_max_obstacles_are_refused_counted_and_a_joiner_takes_no_more(fleet: SwarmFleet) -> None:
    f = fleet.fleet_name
    n = 1100  # above max_obstacles (1000); far away, so that no plan is affected
    s = fleet.client.session

    def taken(upto: int) -> dict[str, dict] | None:  # every put so far taken or refused
        st = _stats(fleet)
        return st if all(len(x["obstacles"]) + x["obstacles_refused"] >= upto for x in st.values()) else None

    for k in range(n):  # in chunks within an agent's obstacle inbox (256 a tick; more are dropped before counted)
        obs = {"v": 1, "kind": "circle", "centre_m": [800.0 + k * 0.5, -800.0], "radius_m": 0.1}
        s.put(f"swarm/{f}/obstacle/junk{k}", msgpack.packb(obs), encoding=OBSTACLE_ENCODING,
              congestion_control=zenoh.CongestionControl.BLOCK)  # fmt: skip
        if k % 200 == 199 or k == n - 1:
            st = fleet.wait_until(lambda k=k: taken(k + 1), 20.0, f"{k + 1} obstacle puts taken or refused")
    kept = 1000 if _bounded(fleet) else n
    assert all(len(x["obstacles"]) == kept and x["obstacles_refused"] == n - kept for x in st.values()), {
        a: (len(x["obstacles"]), x["obstacles_refused"]) for a, x in st.items()
    }
    fleet.start("uav2", 0.0, 2.0)  # a joiner fetches the map from both: it keeps no more than the bound
    joined = wait_until(lambda: fleet.client.stats(timeout_s=1.0).get("uav2"), 20.0, "uav2's stats")
    assert len(joined["obstacles"]) == kept
    assert all(s.mode == "flying" for s in fleet.states().values())
