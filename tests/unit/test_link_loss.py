"""The link-loss failsafe: an agent that heard peers or the operator and then hears neither holds within a tick of
link_loss_s and lands link_loss_land_s later; a word back before it landed lets it fly on; action `land` lands
at once and `return` heads home; a live member (wherever it flies) is a working link; an agent that never heard
anyone (the paper's one-agent experiments) is never in link loss, and an operator's goodbye makes it alone again."""

from __future__ import annotations

import numpy as np
import pytest

from agents import tick as tk
from agents.batch import CoreBatch
from agents.config import AgentConfig
from agents.lockstep import run_lockstep
from swarm.scenario import load_scenario, shipped_scenario
from swarm.wire.messages import TargetCmd, decode_state

LOSS_S, LAND_S = 4.0, 6.0


class Flight:
    """One agent in a batch of its own, ticked by hand, with a peer that liveliness can show or take away."""

    def __init__(self, action: str = "hold") -> None:
        cfg = AgentConfig(id="a", seed=1, link_loss_s=LOSS_S, link_loss_land_s=LAND_S, link_loss_action=action)
        self.b = CoreBatch([cfg])
        self.now = 0.0
        self.log: list[tuple[float, int, int]] = []  # (t, I_LOSS, I_MODE) at every tick

    def run(self, s: float) -> None:
        for _ in range(round(s / self.b.control_dt_s)):
            self.now += self.b.control_dt_s
            self.b.tick(self.now)
            self.log.append((self.now, int(self.b.ist[0, tk.I_LOSS]), int(self.b.ist[0, tk.I_MODE])))

    def first(self, loss: int | None = None, mode: int | None = None) -> float | None:
        return min((t for t, lo, m in self.log if (loss is None or lo == loss) and (mode is None or m == mode)),
                   default=None)  # fmt: skip


def test_cut_off_it_holds_after_link_loss_s_and_lands_link_loss_land_s_later() -> None:
    f = Flight()
    f.run(3.0)
    f.b.peer_joined(0, "b")  # a live peer: the link works, wherever it flies
    f.run(20.0)
    assert f.first(tk.L_HOLD) is None
    cut = f.now
    f.b.peer_left(0, "b", cut)  # its token gone (the link down, after its lease), and no state comes
    f.run(LOSS_S + LAND_S + 4.0)
    hold = f.first(tk.L_HOLD)
    assert hold is not None and 0.0 < hold - (cut + LOSS_S) <= 0.1, (cut, hold)
    assert f.b.health_msg(0).failsafe == "link_loss"
    landing = f.first(mode=tk.M_LANDING)
    assert landing is not None and 0.0 < landing - (hold + LAND_S) <= 0.1, (hold, landing)
    assert f.first(mode=tk.M_LANDED) is not None


def test_holding_it_stays_where_it_was_and_a_word_back_before_it_landed_lets_it_fly_on() -> None:
    f = Flight()
    f.run(3.0)
    f.b.apply_command(0, TargetCmd(cmd_id="far", x_m=30.0, y_m=0.0))
    f.b.heard_operator(0, f.now)  # the operator's tool, then no heartbeat (no goodbye either)
    f.run(LOSS_S + 1.0)
    held = f.b.xs[0, :2].copy()
    f.run(LAND_S - 2.0)
    assert np.hypot(*(f.b.xs[0, :2] - held)) < 0.3  # holding, not flying on to its target
    f.run(2.5)  # its failsafe began landing it
    assert f.b.ist[0, tk.I_MODE] == tk.M_LANDING and f.b.ist[0, tk.I_LOSS] == tk.L_LANDING
    for _ in range(6):  # the heartbeat back, once a second
        f.b.heard_operator(0, f.now)
        f.run(1.0)
    assert f.b.ist[0, tk.I_LOSS] == tk.L_NONE and f.b.ist[0, tk.I_MODE] == tk.M_FLYING
    assert f.b.health_msg(0).failsafe is None and f.b.xs[0, 0] > held[0] + 1.0  # on to its target again


@pytest.mark.parametrize("action", ["land", "return"])
def test_action_land_lands_at_once_and_return_heads_home(action: str) -> None:
    f = Flight(action)
    f.run(3.0)
    f.b.apply_command(0, TargetCmd(cmd_id="away", x_m=6.0, y_m=0.0))
    f.b.heard_operator(0, f.now)
    f.run(LOSS_S + 1.0)
    hold = f.first(tk.L_HOLD if action == "return" else tk.L_LANDING)
    assert hold is not None
    if action == "land":
        assert f.first(mode=tk.M_LANDING) - hold <= 0.05
    else:
        away = abs(f.b.xs[0, 0])
        f.run(LAND_S - 1.5)
        assert abs(f.b.xs[0, 0]) < away - 1.0  # on its way back to where it took off (x = 0)


def test_a_lone_agent_is_never_in_link_loss_and_a_goodbye_makes_it_alone_again() -> None:
    f = Flight()
    f.run(LOSS_S + 3.0)
    assert f.b.ist[0, tk.I_LOSS] == tk.L_NONE and f.b.ist[0, tk.I_MODE] == tk.M_FLYING
    f.b.heard_operator(0, f.now)
    f.run(LOSS_S - 1.0)
    f.b.heard_operator(0, f.now, gone=True)  # the tool closed and said so: alone again, not cut off
    f.run(LOSS_S + 2.0)
    assert f.first(tk.L_HOLD) is None and np.isinf(f.b.fs[0, tk.F_HEARD])


@pytest.mark.parametrize("name", ["paper-4.1", "paper-4.3", "paper-4.4"])
def test_the_papers_experiments_never_enter_link_loss(name: str) -> None:
    seen: list[str] = []

    def tap(t_s: float, key: str, payload: bytes | None) -> None:
        if "/state/" in key and payload:
            st = decode_state(payload)
            if st.health is not None and st.health.failsafe is not None:
                seen.append(f"{st.id} at {t_s}: {st.health.failsafe}")

    run_lockstep(load_scenario(shipped_scenario(name)), tap=tap)
    assert not seen
