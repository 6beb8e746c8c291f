"""evaluate.py's constraint report (17g)-(17i) and its covered-only waiting time."""

import json

import numpy as np
import pytest

from learning.loop import fly_episode
from mjsim.env import FleetEnv
from mjsim.fleet import paper_fleet
from skyfed.wiring import evaluation as evaluate


def _metrics(waiting, coverage, cpu):
    return {"waiting_time": waiting, "coverage": coverage, "per_uav": {"min_task_cpu_hz": np.asarray(cpu)}}


def test_constraints_at_their_bounds():
    f_min = np.array([5e8, 5e8])
    assert evaluate.constraints_met(_metrics(50.0, 0.6, [5e8, np.inf]), f_min) == \
        {"cpu_min": True, "waiting_max": True, "coverage_min": True}
    assert evaluate.constraints_met(_metrics(50.01, 0.5999, [4.9e8, 6e8]), f_min) == \
        {"cpu_min": False, "waiting_max": False, "coverage_min": False}


def test_summary_reports_each_constraint_and_the_covered_waiting_time_as_measured(tmp_path):
    args = evaluate.Args(policy=["random", "manual"], n_uavs=2, horizon=60, episodes=3, seed=4, out=tmp_path / "ev")
    summary = evaluate.main(args)
    assert json.loads((tmp_path / "ev" / "summary.json").read_text())["manual"]["constraints_met"] == \
        summary["manual"]["constraints_met"]
    header = (tmp_path / "ev" / "table.csv").read_text().splitlines()[0].split(",")
    assert header[-6:] == ["waiting_time_covered_std", "met_cpu_min", "met_waiting_max", "met_coverage_min",
                           "violations_mean", "violations_std"]
    # The manual episodes again by hand.
    from skyfed.wiring import policies

    env = FleetEnv(paper_fleet(2), backend="kinematic", seed=4, horizon=60)
    pol = policies.make_manual(env, 4)
    covered, met, flown, violated = [], [], [], []
    for ep in range(3):
        slots = [(env.state.position.copy(), s.info["slot_violated"].copy()) for s in fly_episode(pol, env, 4 + ep)]
        positions = np.array([p for p, _ in slots])
        violated.append(np.sum([v for _, v in slots], axis=0).mean())
        flown.append(np.linalg.norm(np.diff(positions, axis=0), axis=2).sum(axis=0))
        m = env.metrics()
        n_cov = m["coverage"] * 2 * env.mec.n_ues
        covered.append((m["waiting_time"] * 2 * env.mec.n_ues - 60.0 * (2 * env.mec.n_ues - n_cov)) / n_cov)
        met.append((m["waiting_time"] <= 50.0, m["coverage"] >= 0.6))
    assert summary["manual"]["waiting_time_covered"] == pytest.approx([np.mean(covered), np.std(covered)])
    assert summary["manual"]["waiting_time_covered"][0] < summary["manual"]["waiting_time"][0]
    got = summary["manual"]["constraints_met"]
    assert got["waiting_max"] == pytest.approx(np.mean([w for w, _ in met]))
    assert got["coverage_min"] == pytest.approx(np.mean([c for _, c in met]))
    assert got["cpu_min"] == 1.0  # W_j tasks share f_max, so none gets less than f_max / W_j
    assert summary["manual"]["violations"] == pytest.approx([np.mean(violated), np.std(violated)])
    assert sum(summary["manual"]["violations_by_cause"].values()) == pytest.approx(np.mean(violated))
    assert set(summary["manual"]["violations_by_cause"]) == {"area", "building", "envelope", "wind"}
    # The ground speed is the path flown over the horizon (the kinematic UAVs start at rest, so the first
    # slot, left out of the positions' differences, moves none of them; per-UAV figures are rounded to 5 decimals).
    speed = np.array(summary["manual"]["per_uav"]["speed"])
    assert speed == pytest.approx(np.mean(flown, axis=0) / 60.0, abs=1e-5)
    assert summary["manual"]["speed"][0] == pytest.approx(speed.mean())
    # Manual never flies faster than its cruise, each airframe's least-energy speed (it slows for turns and users).
    assert np.all(speed < env.least_energy_speed()) and np.all(speed > 0)
    per_uav = (tmp_path / "ev" / "per_uav.csv").read_text().splitlines()
    assert per_uav[0].split(",")[-1] == "speed" and len(per_uav) == 1 + 2 * 2


def test_per_uav_figure_numbers_its_bars_by_table_ii_index(tmp_path, monkeypatch):
    """With --first-uav 21 the bars stand at j = 21, 22, 23, not at 1, 2, 3."""
    figures = []
    monkeypatch.setattr(evaluate.outputs, "write_figure", lambda path, fig, **kw: figures.append(fig))
    stats = {m: [1.0, 2.0, 3.0] for m in evaluate.PER_UAV_METRICS}
    evaluate.plot(tmp_path / "p.png", {"manual": {"per_uav": stats, "per_uav_std": stats}}, "kinematic", first_uav=21)
    for ax in figures[0].axes:
        assert [round(p.get_x() + p.get_width() / 2, 6) for p in ax.patches] == [21.0, 22.0, 23.0]
        assert list(ax.get_xticks()) == [21, 23]


def test_oracle_fractions_divide_each_mean_eta_by_the_oracles():
    from skyfed.wiring.evaluation import oracle_fractions

    summary = {"manual": {"eta": [2.0, 0.1]}, "oracle": {"eta": [4.0, 0.2]}, "model": {"eta": [3.0, 0.3]}}
    assert oracle_fractions(summary) == {"manual": 0.5, "model": 0.75}
    assert oracle_fractions({"manual": {"eta": [2.0, 0.1]}}) == {}
