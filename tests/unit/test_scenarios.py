"""The paper's experiments in lockstep (swarm sim): the thresholds of the core issue, on every run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from agents.lockstep import LockstepResult, run_lockstep
from swarm.cli import main
from swarm.scenario import load_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def scenario(name: str):
    return load_scenario(SCENARIOS / f"{name}.toml")


@pytest.mark.parametrize("seed", range(20))
def test_paper_4_4_formation_at_every_target_and_never_closer_than_c(seed: int) -> None:
    m = run_lockstep(scenario("paper-4.4"), seed=seed).metrics
    assert len(m["phases"]) == 4
    for p in m["phases"]:
        assert p["formation_error_m"] < 0.1, p
        assert p["target_error_m"] < 0.1, p
        assert p["settle_time_s"] is not None, p
    assert m["min_separation_m"] > 0.8
    assert m["safety_violations"] == 0


@pytest.mark.parametrize("name", ["paper-4.1", "paper-4.2a"])
def test_single_agent_reaches_every_target(name: str) -> None:
    m = run_lockstep(scenario(name)).metrics
    assert len(m["phases"]) == 3
    assert all(p["target_error_m"] < 0.1 for p in m["phases"]), m["phases"]


@pytest.mark.parametrize("name", ["paper-4.2a", "paper-4.2b"])
def test_back_within_0_1_m_after_every_push(name: str) -> None:
    m = run_lockstep(scenario(name)).metrics
    assert m["pushes"], "the scenario pushes"
    for p in m["pushes"]:
        assert p["recovery_time_s"] is not None, p
        assert p["peak_excursion_m"] > 0.3, p  # the push really displaced it


def test_4_2b_recovers_from_3_m() -> None:
    m = run_lockstep(scenario("paper-4.2b")).metrics
    assert max(p["peak_excursion_m"] for p in m["pushes"]) > 2.9


def test_4_3_reference_bends_mainly_in_y_and_keeps_clear() -> None:
    res = run_lockstep(scenario("paper-4.3"))
    m = res.metrics
    assert m["phases"][0]["target_error_m"] < 0.1
    assert m["min_obstacle_clearance_m"] >= 0.3
    _, _, ref = res.runlog.grid(0.05, 16.0)
    ref = ref[:, 0, :2]
    # straight line from start (-2.5, 1) to target (2.5, 1): deviation of the reference
    dev_y = np.nanmax(np.abs(ref[:, 1] - 1.0))
    assert dev_y > 0.5  # it bent around the barrier (radius 0.5 m, centre 0.15 m below the path)
    x = ref[:, 0]
    assert np.all(np.diff(x[~np.isnan(x)]) > -0.02)  # x progresses: the correction is in y


def test_same_seed_same_metrics_bytes(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    for out in (a, b):
        assert main(["sim", str(SCENARIOS / "paper-4.4.toml"), "--seed", "3", "--out", str(out), "--json"]) == 0
    assert (a / "metrics.json").read_bytes() == (b / "metrics.json").read_bytes()
    assert (a / "paper-4.4.png").stat().st_size > 10_000
    m = json.loads((a / "metrics.json").read_text())
    assert m["seed"] == 3 and m["agents"] == 3


def test_different_seed_places_agents_differently() -> None:
    s = scenario("paper-4.4")
    assert s.agents_at(1) != s.agents_at(2)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ('name = "x"\nduration_s = 10\n[agents]\nplacement = "list"\n', "needs at least one"),
        ('name = "x"\nduration_s = -1\n[agents]\nplacement = "random"\n', "duration_s"),
        ('name = "x"\nduration_s = 10\n[params]\nsigma = -1\n[agents]\nplacement = "random"\n', "params.sigma"),
        ('name = "x"\nduration_s = 10\nbogus = 1\n[agents]\nplacement = "random"\n', "bogus"),
        (
            'name = "x"\nduration_s = 10\n[agents]\nplacement = "random"\n[[events]]\nt_s = 1\nkind = "fly"\n',
            "events.0",
        ),
        (
            'name = "x"\nduration_s = 10\n[agents]\nplacement = "random"\n[[events]]\nt_s = 20\nkind = "land"\n',
            "after duration_s",
        ),
        ("this is not toml", "Expected"),
    ],
)
def test_bad_scenario_refused_with_file_field_and_reason(
    tmp_path: Path, text: str, expected: str, capsys: pytest.CaptureFixture[str]
) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ValueError, match=expected) as err:
        load_scenario(f)
    assert str(f) in str(err.value)
    assert main(["sim", str(f)]) == 2  # bad usage; nothing ran
    assert str(f) in capsys.readouterr().err


# -- scale: formation events, --agents -----------------------------------------------------------
def _pairwise_m(sites: np.ndarray) -> np.ndarray:
    """(n, n) distances between `sites`, with inf on the diagonal."""
    d = np.hypot(*(sites[:, None, :] - sites[None, :, :]).transpose(2, 0, 1))
    d[np.diag_indices(len(sites))] = np.inf
    return d


def _fly_formation(name: str, n: int, shape: str) -> LockstepResult:
    """Fly scenarios/<name>.toml with n agents in lockstep; its one phase must end in formation, with no
    pair ever closer than c."""
    scn = load_scenario(SCENARIOS / f"{name}.toml").with_agents(n)
    res = run_lockstep(scn)
    m = res.metrics
    (phase,) = m["phases"]
    assert phase["formation"] == shape
    assert phase["formation_error_m"] < 0.1 and phase["target_error_m"] < 0.1
    assert m["safety_violations"] == 0 and m["min_separation_m"] > scn.params.c_m
    return res


def test_lattice_sites_are_a_pitch_from_their_nearest_and_pitch_sqrt3_from_the_next() -> None:
    from swarm.scenario import lattice_sites

    sites = lattice_sites(50, 2.0, (3.0, -1.0))
    d = _pairwise_m(sites)
    assert np.allclose(d.min(axis=1), 2.0, atol=1e-3)
    assert np.all((np.abs(d - 2.0) < 1e-3) | (d > 2.0 * np.sqrt(3) - 1e-3))  # nothing in between
    assert np.allclose(sites.mean(axis=0), (3.0, -1.0), atol=1.0)


@pytest.mark.parametrize("n", [7, 30])
def test_scale_lattice_forms_without_a_violation_and_hears_only_locally(n: int) -> None:
    res = _fly_formation("scale-lattice", n, "lattice")
    assert res.metrics["rejected"] == 0  # an agent's own target reaches that agent only
    # In the lattice nobody plans with more than its 6 nearest sites (range 2.5 m < 2 sqrt(3) m).
    assert max(len(c.picture.neighbours) for c in res.cores) <= 6


def test_ring_sites_are_a_pitch_apart_around_the_centre_in_the_agents_bearing_order() -> None:
    from swarm.scenario import ring_sites

    rng = np.random.default_rng(3)
    start = rng.uniform(-5.0, 5.0, size=(40, 2))
    sites = ring_sites(start, 2.0, (1.0, 2.0))
    r = np.hypot(sites[:, 0] - 1.0, sites[:, 1] - 2.0)
    assert np.allclose(r, 2.0 / (2 * np.sin(np.pi / 40)), atol=1e-3)
    d = _pairwise_m(sites)
    assert np.all(np.sort(d, axis=1)[:, :2] == pytest.approx(2.0, abs=1e-3))  # two neighbours at the pitch
    assert np.all(np.sort(d, axis=1)[:, 2] > 3.9)  # and the next one far beyond
    # The agents keep their bearing order around the ring (so that their paths rarely cross).
    bearing = np.arctan2(start[:, 1] - 2.0, start[:, 0] - 1.0)
    site_bearing = np.arctan2(sites[:, 1] - 2.0, sites[:, 0] - 1.0)
    order = np.argsort(bearing)
    steps = np.diff(np.unwrap(site_bearing[order]))
    assert np.allclose(steps, 2 * np.pi / 40, atol=1e-3)
    assert ring_sites(start[:1], 2.0, (1.0, 2.0)).tolist() == [[1.0, 2.0]]
    for n in (2, 3):  # a pair a pitch apart, a triangle of side pitch
        d = _pairwise_m(ring_sites(start[:n], 2.0, (1.0, 2.0)))
        assert np.allclose(d[np.triu_indices(n, 1)], 2.0, atol=1e-3)


def test_a_formation_follows_the_starts_of_the_runs_seed(tmp_path: Path) -> None:
    f = tmp_path / "ring.toml"
    f.write_text(
        'name = "r"\nduration_s = 5.0\nseed = 1\n[agents]\nplacement = "random"\ncount = 6\n'
        "box_m = [0.0, 20.0, 0.0, 20.0]\nmin_spacing_m = 2.0\n"
        '[[events]]\nt_s = 1.0\nkind = "formation"\nshape = "ring"\n'
    )
    scn = load_scenario(f)
    (ev,) = scn.events
    for seed in (1, 7):
        start = scn.agents_at(seed)
        centroid = (np.mean([a.x0_m for a in start]), np.mean([a.y0_m for a in start]))
        assert scn.formation(ev, seed).centre_m == pytest.approx(centroid)
    assert scn.formation(ev, 7).targets != scn.formation(ev, 1).targets


def test_scale_ring_forms_without_a_violation_and_ends_with_two_neighbours_each() -> None:
    res = _fly_formation("scale-ring", 12, "ring")
    assert sorted({len(c.picture.neighbours) for c in res.cores}) == [2]


def test_agents_override_refused_for_listed_agents_and_bad_counts(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="--agents needs grid or random"):
        load_scenario(SCENARIOS / "paper-4.1.toml").with_agents(3)
    with pytest.raises(ValueError, match="count"):
        load_scenario(SCENARIOS / "scale-lattice.toml").with_agents(0)
    assert main(["sim", str(SCENARIOS / "paper-4.1.toml"), "--agents", "3", "--out", str(tmp_path)]) == 2


def test_agent_table_sets_agent_fields_and_refuses_bad_or_reserved_ones(tmp_path: Path) -> None:
    from agents.lockstep import agent_configs

    scn = load_scenario(SCENARIOS / "scale-lattice.toml")
    cfg = agent_configs(scn.with_agents(2), 1)[0]
    assert (cfg.control_rate_hz, cfg.state_delivery, cfg.align_ticks) == (10.0, "tick", True)
    base = (SCENARIOS / "scale-lattice.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(base.replace('state_delivery = "tick"', 'state_delivery = "sometimes"'))
    with pytest.raises(ValueError, match="agent.state_delivery"):
        agent_configs(load_scenario(bad), 1)
    assert main(["sim", str(bad), "--out", str(tmp_path / "out")]) == 2  # refused before it runs
    bad.write_text(base.replace('state_delivery = "tick"', 'id = "x"'))
    with pytest.raises(ValueError, match=r"\[agent\] cannot set \['id'\]"):
        load_scenario(bad)
