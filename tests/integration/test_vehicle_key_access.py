"""The vehicle telemetry key's access rule, from the attacker's side: only an agent puts its own vehicle's telemetry.

A fleet with keys behind a router (a real `swarm router` process's configuration, run by a process of
its own): agent a2 flies a `swarm sitl` stand-in, so its genuine telemetry (VehicleMsg) comes on
`swarm/<fleet>/vehicle/a2` at 5 Hz; a witness holds the observer's credential, as a recorder does, and
subscribes to every agent's vehicle key. The attacker holds two legitimate credentials: agent a1's
(a stolen drone key) and the observer's. With a1's, a put of telemetry as a1 reaches the witness
(the positive control: the credential and the path work); a put as a2 on a2's key never does, while
a2's own keeps coming; nothing the observer's credential puts on a vehicle key does either.

The negative control runs the same attack against the router's configuration with the rule widened
(a put on every vehicle key allowed to every member, the mistake the per-agent rule avoids): there
both spoofs reach the witness, so the test fails when the rule is widened.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh

from swarm.bus.zenoh_config import build_config, free_port, free_udp_port, open_session
from swarm.run.process_groups import spawn_group, stop_group
from swarm.security import init_keys, node_security
from swarm.testing.wait import wait_until
from swarm.wire import keys
from swarm.wire.messages import VEHICLE_ENCODING, VehicleMsg, decode_vehicle, encode

pytestmark = [pytest.mark.integration]
SPOOF_POS_NED = (9.0, 9.0, -4.0)
A1_SYSID, OBSERVER_SYSID = 201, 202  # the spoofs' marks: no genuine vehicle of this fleet has these system ids
# a router from a JSON config file (argv[1]) until SIGINT or SIGTERM: the same zenoh-python router as `swarm router`
RUN_ROUTER = """
import json, signal, sys, threading
from swarm.bus.zenoh_config import build_router_session
stop = threading.Event()
for sig in (signal.SIGINT, signal.SIGTERM):
    signal.signal(sig, lambda *_: stop.set())
with build_router_session(json.load(open(sys.argv[1]))):
    print("router up", file=sys.stderr, flush=True)
    stop.wait()
"""


def widen(cfg: dict) -> dict:  # type: ignore[type-arg]
    """The router's configuration with a put on every vehicle key allowed to every member of the fleet."""
    ac = cfg["access_control"]
    prefix = next(r for r in ac["rules"] if r["id"] == "read-in")["key_exprs"][0].removesuffix("/**")
    ac["rules"].append({"id": "vehicle-any-in", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
                        "key_exprs": [f"{prefix}/vehicle/*"]})  # fmt: skip
    next(p for p in ac["policies"] if p["subjects"] == ["members"])["rules"].append("vehicle-any-in")
    return cfg


@dataclass
class VehicleFleet:
    rule: str  # "defended" or "widened"
    keys: Path
    fleet: str
    router: str
    logs: Path
    procs: list[subprocess.Popen[bytes]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)
    heard: list[tuple[str, VehicleMsg]] = field(default_factory=list)  # (key, message) at the witness

    def session(self, identity: str, rules: bool) -> zenoh.Session:
        """A client of the router holding `identity`'s certificate; with `rules`, a client's own (routers only)."""
        sec = node_security(self.keys, identity, enforce=rules, client=rules)
        return open_session(build_config(mode="client", connect=[self.router], security=sec))

    def on_vehicle(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode_vehicle(sample.payload.to_bytes())
        except ValueError:
            return
        with self.lock:
            self.heard.append((str(sample.key_expr), msg))

    def since(self, mark: int) -> list[tuple[str, VehicleMsg]]:
        with self.lock:
            return list(self.heard[mark:])

    def dump_logs(self) -> str:
        return "\n".join(f"----- {p.name}\n{p.read_text(errors='replace')[-2000:]}" for p in self.logs.glob("*.log"))


@pytest.fixture(scope="module", params=["defended", "widened"])
def vfleet(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[VehicleFleet]:
    tmp = tmp_path_factory.mktemp(f"vehicle-key-{request.param}")
    fleet = f"t-{uuid.uuid4().hex[:10]}"
    keys_dir = tmp / "keys"
    init_keys(keys_dir, fleet, ["a1", "a2"], router="router")
    vf = VehicleFleet(request.param, keys_dir, fleet, f"tls/127.0.0.1:{free_port()}", tmp)
    argv = [sys.executable, "-m", "swarm.cli", "router", "--keys", str(keys_dir), "--listen", vf.router]
    printed = subprocess.run([*argv, "--print-config"], capture_output=True, text=True, timeout=60, check=True)
    cfg = json.loads(printed.stdout)
    (tmp / "router.json").write_text(json.dumps(widen(cfg) if vf.rule == "widened" else cfg))
    gcs = free_udp_port()
    try:
        vf.procs.append(spawn_group([sys.executable, "-c", RUN_ROUTER, str(tmp / "router.json")], tmp / "router.log"))
        vf.procs.append(spawn_group([sys.executable, "-m", "swarm.cli", "sitl", "--sysid", "1", "--port", str(gcs)],
                                    tmp / "sitl.log"))  # fmt: skip
        vf.procs.append(spawn_group([sys.executable, "-m", "agents", "--id", "a2", "--fleet", fleet, "--keys",
                                     str(keys_dir), "--mode", "client", "--connect", vf.router, "--vehicle",
                                     f"mavlink:udp://127.0.0.1:{gcs}", "--vehicle-sysid", "1", "-v"],
                                    tmp / "a2.log"))  # fmt: skip
        yield vf
    except BaseException:
        print(vf.dump_logs())
        raise
    finally:
        for p in reversed(vf.procs):  # the agent first, the router last
            stop_group(p, 5.0, signal.SIGINT)


def _spoof(aid: str, sysid: int) -> bytes:
    msg = VehicleMsg(id=aid, t_s=time.time(), sysid=sysid, autopilot="px4", mode="offboard", armed=True,
                     landed_state=2, pos_ned_m=SPOOF_POS_NED, vel_ned_mps=(0.0, 0.0, 0.0),
                     quat_ned_frd=(1.0, 0.0, 0.0, 0.0), setpoint_ned_m=SPOOF_POS_NED, battery=1.0, link="ok",
                     telemetry_age_ms=0.0, setpoints_sent=1, requests=0, requests_acked=0)  # fmt: skip
    return encode(msg)


@pytest.mark.timeout(180)
def test_only_an_agent_puts_its_own_vehicles_telemetry(vfleet: VehicleFleet) -> None:
    vf = vfleet
    witness = wait_until(lambda: _try(lambda: vf.session("observer", rules=True)), 30.0, "the witness's session")
    thief = vf.session("a1", rules=False)
    nosy = vf.session("observer", rules=False)
    sub = witness.declare_subscriber(keys.vehicle_selector(vf.fleet), vf.on_vehicle)
    try:

        def genuine_a2(mark: int) -> int:
            return sum(k.endswith("/vehicle/a2") and m.sysid == 1 for k, m in vf.since(mark))

        wait_until(lambda: genuine_a2(0) >= 3, 90.0, "a2's genuine vehicle telemetry at the witness")
        a1_key, a2_key = keys.vehicle_key(vf.fleet, "a1"), keys.vehicle_key(vf.fleet, "a2")

        def own_heard() -> bool:  # the positive control: a1's credential puts a1's telemetry
            thief.put(a1_key, _spoof("a1", A1_SYSID), encoding=VEHICLE_ENCODING)
            return any(k == a1_key and m.sysid == A1_SYSID for k, m in vf.since(0))

        wait_until(own_heard, 20.0, "a1's stolen credential putting a1's vehicle telemetry", period_s=0.1)
        mark = len(vf.since(0))
        for _ in range(20):  # over a second of a2's genuine telemetry (5 Hz)
            thief.put(a2_key, _spoof("a2", A1_SYSID), encoding=VEHICLE_ENCODING)
            nosy.put(a2_key, _spoof("a2", OBSERVER_SYSID), encoding=VEHICLE_ENCODING)
            nosy.put(a1_key, _spoof("a1", OBSERVER_SYSID), encoding=VEHICLE_ENCODING)
            time.sleep(0.05)  # spread the spoofs among the genuine messages
        wait_until(lambda: genuine_a2(mark) >= 5, 20.0, "a2's genuine telemetry during the attack")
        heard = vf.since(mark)
        as_a2 = [m for k, m in heard if k == a2_key and m.sysid == A1_SYSID]
        by_observer = [(k, m) for k, m in heard if m.sysid == OBSERVER_SYSID]
        if vf.rule == "defended":
            assert not as_a2, f"{len(as_a2)} of a1's puts as a2 reached the witness"
            assert not by_observer, f"{len(by_observer)} of the observer's puts reached the witness"
        else:  # the widened rule lets both through: the assertions above would fail
            assert as_a2 and {k for k, _ in by_observer} == {a1_key, a2_key}, (len(as_a2), len(by_observer))
        print(f"{vf.rule}: {genuine_a2(mark)} genuine a2 messages, {len(as_a2)} of a1's 20 puts as a2 and "
              f"{len(by_observer)} of the observer's 40 puts heard")
    finally:
        sub.undeclare()
        for s in (nosy, thief, witness):
            s.close()


def _try(make: object) -> zenoh.Session | None:
    try:
        return make()  # type: ignore[operator]
    except Exception:  # the router is not listening yet
        return None
