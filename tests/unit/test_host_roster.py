"""Host identities in the roster: one per host process, speaking for exactly the agents its entry names."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from agents.live.host import shared_link
from agents.live.link import LinkOptions
from swarm.run.launch import host_groups
from swarm.security import KeysError, Member, Roster, access_control, init_keys, load_roster

BASE = (Member("a0", "agent"), Member("a1", "agent"), Member("a2", "agent"), Member("operator", "operator"))


def _allowed(ac: dict, cn: str, flow: str, message: str) -> set[str]:
    """The key expressions `cn` is allowed for `message` in `flow` by the rules."""
    subjects = {s["id"] for s in ac["subjects"] if cn in s["cert_common_names"]}
    rule_ids = {r for p in ac["policies"] if subjects & set(p["subjects"]) for r in p["rules"]}
    return {k for r in ac["rules"] if r["id"] in rule_ids and flow in r["flows"] and message in r["messages"]
            for k in r["key_exprs"]}  # fmt: skip


def test_a_host_may_put_and_hear_as_its_agents_only() -> None:
    ac = access_control(Roster("f", (*BASE, Member("h", "host", ("a0", "a1")))))
    puts = _allowed(ac, "h", "ingress", "put")
    assert {"swarm/f/state/*/*/a0", "swarm/f/state/*/*/a1"} <= puts
    assert not [k for k in puts if k.endswith("/a2") or "/a2/" in k]
    assert _allowed(ac, "h", "ingress", "liveliness_token") == {"swarm/f/alive/a0", "swarm/f/alive/a1"}
    assert _allowed(ac, "h", "egress", "put") >= {"swarm/f/agent/a0/cmd/*", "swarm/f/agent/a1/cmd/*"}
    assert "swarm/f/agent/a2/cmd/*" not in _allowed(ac, "h", "egress", "put")
    # the agents' own rules are as they were: a0 speaks for a0 only
    assert _allowed(ac, "a0", "ingress", "liveliness_token") == {"swarm/f/alive/a0"}


def test_a_roster_without_hosts_gives_the_same_rules_as_before_hosts_existed() -> None:
    ac = access_control(Roster("f", BASE))
    assert not [s for s in ac["subjects"] if s["id"].startswith("host")]
    assert [s["id"] for s in ac["subjects"]] == ["members", "operators", "agent-0", "agent-1", "agent-2"]


@pytest.mark.parametrize(
    ("extra", "error"),
    [
        (Member("h", "host", ()), "speaks for no agent"),
        (Member("h", "host", ("a0", "ghost")), "speaks for ghost, not agents of the roster"),
        (Member("h", "host", ("operator",)), "speaks for operator, not agents of the roster"),
        (Member("a3", "agent", ("a0",)), "only a host speaks for agents"),
    ],
)
def test_a_host_entry_that_names_no_agent_or_a_stranger_is_refused(extra: Member, error: str) -> None:
    with pytest.raises(KeysError, match=error):
        Roster("f", (*BASE, extra))


def test_host_entries_round_trip_through_roster_json_and_old_entries_read_as_before(tmp_path: Path) -> None:
    init_keys(tmp_path / "k", "f", ["a0", "a1"], router="router", host_groups={"host-0": ["a0", "a1"]})
    data = json.loads((tmp_path / "k" / "roster.json").read_text())
    assert {"name": "host-0", "role": "host", "agents": ["a0", "a1"]} in data["identities"]
    assert {"name": "a0", "role": "agent"} in data["identities"]  # no "agents" field on the others
    roster = load_roster(tmp_path / "k")
    assert roster.host_for(["a1", "a0"]) == "host-0" and roster.host_for(["a0"]) is None
    assert (tmp_path / "k" / "host-0.pem").is_file() and (tmp_path / "k" / "host-0.key").is_file()


def test_swarm_keys_add_a_host(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from swarm.cli import main

    keys = tmp_path / "k"
    init_keys(keys, "f", ["a0", "a1", "a2"], router="router")
    assert main(["keys", "add", str(keys), "rack-1", "--role", "host", "--speaks-for", "a0,a1"]) == 0
    assert "speaking for a0, a1" in capsys.readouterr().err
    assert load_roster(keys).agents_of("rack-1") == ("a0", "a1")
    assert main(["keys", "add", str(keys), "rack-2", "--role", "host"]) == 2  # a host names its agents
    assert main(["keys", "add", str(keys), "rack-3", "--role", "host", "--speaks-for", "a0,zz"]) == 2
    assert main(["keys", "add", str(keys), "op2", "--role", "operator", "--speaks-for", "a0"]) == 2
    assert load_roster(keys).role_of("rack-3") is None


def test_a_launch_gives_each_host_process_its_agents_and_shares_a_session_only_as_one_identity() -> None:
    assert host_groups(["a", "b", "c", "d", "e"], 2) == {"host-0": ["a", "b"], "host-1": ["c", "d"], "host-2": ["e"]}
    client = {"mode": "client", "connect": ["tls/127.0.0.1:7447"], "keys": "k"}
    as_host = [LinkOptions(**client, identity="host-0") for _ in range(3)]
    as_agents = [LinkOptions(**client, identity=a) for a in ("a", "b", "c")]
    assert shared_link(as_host)
    assert not shared_link(as_agents)  # a session speaks with one identity: each agent keeps its own
    assert shared_link([LinkOptions(mode="client", connect=["tcp/127.0.0.1:7447"]) for _ in range(2)])
