"""The benchmark CLI: help, argument checks before any work, and the statistics
that turn per-round timings into the reported medians and spreads."""

import json
import math
import subprocess
import sys
from pathlib import Path

import bench
import bench_common
import numpy as np
import pytest

from mjsim.fleet import paper_fleet, paper_spec

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "bench.py"


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=60)


# ---------------------------------------------------------------- statistics
def test_median_spread_odd_count_hand_values():
    s = bench_common.median_spread([3.0, 1.0, 2.0, 5.0, 4.0])
    assert s == {"median": 3.0, "q25": 2.0, "q75": 4.0, "iqr": 2.0, "min": 1.0, "max": 5.0}


def test_median_spread_even_count_interpolates():
    # Linear interpolation between order statistics: positions 0.75, 1.5, 2.25.
    s = bench_common.median_spread([4.0, 1.0, 3.0, 2.0])
    assert s["median"] == pytest.approx(2.5)
    assert s["q25"] == pytest.approx(1.75)
    assert s["q75"] == pytest.approx(3.25)
    assert s["iqr"] == pytest.approx(1.5)
    assert (s["min"], s["max"]) == (1.0, 4.0)


def test_median_spread_ignores_one_outlier_round():
    # One round hit by a load spike moves the median by at most one order statistic.
    s = bench_common.median_spread([1.40, 1.42, 1.41, 3.90, 1.43, 1.39, 1.44])
    assert s["median"] == pytest.approx(1.42)
    assert s["max"] == 3.90


def test_median_spread_single_round_has_zero_spread():
    assert bench_common.median_spread([7.0]) == {"median": 7.0, "q25": 7.0, "q75": 7.0, "iqr": 0.0, "min": 7.0,
                                                 "max": 7.0}


@pytest.mark.parametrize("bad", [[], [1.0, math.nan], [[1.0, 2.0]], [1.0, math.inf]])
def test_median_spread_refuses_empty_or_non_finite(bad):
    with pytest.raises(ValueError, match="values"):
        bench_common.median_spread(bad)


def test_put_ratio_writes_median_and_spread_keys():
    result = {}
    bench_common.put_ratio(result, "overhead_ratio", np.array([1.5, 1.2, 1.3]))
    assert result == pytest.approx({"overhead_ratio": 1.3, "overhead_ratio_iqr": 0.15,
                                    "overhead_ratio_min": 1.2, "overhead_ratio_max": 1.5})


def test_round_sums_adds_consecutive_items():
    np.testing.assert_array_equal(bench_common.round_sums([1, 2, 3, 4, 5, 6], 3), [3, 7, 11])
    np.testing.assert_array_equal(bench_common.round_sums([1, 2, 3, 4, 5, 6], 1), [21])
    with pytest.raises(ValueError, match="equal rounds"):
        bench_common.round_sums([1, 2, 3, 4, 5, 6], 4)


def test_interleave_alternates_which_runs_first_and_keeps_items_paired():
    calls = []

    def candidate(i):
        calls.append(f"c{i}")
        return 10.0 + i

    def baseline(i):
        calls.append(f"b{i}")
        return 20.0 + i

    cand, base = bench_common.interleave(4, candidate, baseline)
    assert calls == ["c0", "b0", "b1", "c1", "c2", "b2", "b3", "c3"]
    np.testing.assert_array_equal(cand, [10, 11, 12, 13])
    np.testing.assert_array_equal(base, [20, 21, 22, 23])


def test_repeated_paper_fleet_is_the_paper_fleet_up_to_20_then_repeats():
    assert bench_common.repeated_paper_fleet(7) == paper_fleet(7)
    assert bench_common.repeated_paper_fleet(20) == paper_fleet(20)
    fleet = bench_common.repeated_paper_fleet(45)
    assert len(fleet) == 45
    assert fleet[0] == fleet[20] == fleet[40] == paper_spec(1)
    assert fleet[19] == fleet[39] == paper_spec(20)


# ----------------------------------------------------------------------- CLI
@pytest.mark.parametrize("args", [[], ["physics"]])
def test_help_exits_zero(args):
    out = _run(*args, "--help")
    assert out.returncode == 0, out.stderr
    assert "usage: bench.py" in out.stdout
    if args:
        assert "--json" in out.stdout and "--n-uavs" in out.stdout


@pytest.mark.parametrize("command", ["env", "render", "scaling"])
def test_subcommand_help_exits_zero(command, no_work, capsys):
    # In-process (the subprocess path is covered above): each start costs about a second.
    with pytest.raises(SystemExit) as exc:
        bench.main([command, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert f"usage: bench.py {command}" in out and "--json" in out and "--rounds" in out


@pytest.mark.parametrize("command, option", [("learn", "--n-agents"), ("federate", "--episode-seconds"),
                                             ("train", "--episodes"), ("flower", "--nodes")])
def test_learning_benchmarks_have_help(command, option, capsys):
    with pytest.raises(SystemExit) as exc:
        bench.main([command, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert f"usage: bench.py {command}" in out and "--json" in out and option in out


@pytest.mark.parametrize("argv, flag", [
    (["learn", "--n-agents", "0"], "--n-agents"),
    (["learn", "--threads", "0"], "--threads"),
    (["federate", "--episode-seconds", "-1"], "--episode-seconds"),
    (["train", "--episodes", "0"], "--episodes"),
    (["train", "--n-uavs", "0"], "--n-uavs"),
])
def test_learning_benchmarks_check_their_arguments(argv, flag, monkeypatch, capsys):
    import bench_federate
    import bench_learn
    import bench_train

    def refuse(*args, **kwargs):
        raise AssertionError("a benchmark started work despite a bad argument")
    for module, name in ((bench_learn, "learn"), (bench_federate, "federate"), (bench_train, "train")):
        monkeypatch.setattr(module, name, refuse)
    with pytest.raises(SystemExit) as exc:
        bench.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and flag in err


def test_bad_argument_exits_2_with_one_line_naming_the_flag():
    out = _run("physics", "--n-uavs", "0", "--json")
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "--n-uavs" in lines[0], out.stderr
    assert out.stdout == ""


@pytest.fixture
def no_work(monkeypatch):
    """Fail the test if a benchmark got as far as building a simulator."""
    import bench_env
    import bench_physics
    import bench_scaling

    def refuse(*args, **kwargs):
        raise AssertionError("a benchmark started work despite a bad argument")
    for module in (bench_physics, bench_env, bench_scaling):
        monkeypatch.setattr(module, "FleetSim", refuse)


@pytest.mark.parametrize("argv, flag", [
    (["physics", "--n-uavs", "0"], "--n-uavs"),
    (["physics", "--seed", "-1"], "--seed"),
    (["physics", "--rounds", "0"], "--rounds"),
    (["physics", "--slots", "0"], "--slots"),
    (["env", "--quick", "--json", "--n-uavs", "-3"], "--n-uavs"),
    (["env", "--rounds", "0"], "--rounds"),
    (["render", "--frames", "0"], "--frames"),
    (["render", "--seed", "-2"], "--seed"),
    (["scaling", "--sizes", "20", "20"], "--sizes"),
    (["scaling", "--sizes", "20", "0"], "--sizes"),
    (["scaling", "--backend", "warp"], "--backend"),
    (["render", "--clock", "gpu"], "--clock"),
])
def test_bad_arguments_rejected_before_any_work(argv, flag, no_work, capsys):
    with pytest.raises(SystemExit) as exc:
        bench.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and flag in err and err.startswith("error:")


@pytest.mark.parametrize("n", [1, 7, 40, 80])
def test_any_fleet_size_passes_the_checks(n):
    bench.Physics(n_uavs=n).check()
    bench.Env(n_uavs=n).check()


def test_json_flag_and_subcommand_dispatch(monkeypatch):
    seen = {}
    for name, (cls, _) in bench.BENCHMARKS.items():
        monkeypatch.setitem(bench.BENCHMARKS, name, (cls, lambda args: seen.setdefault("args", args)))
    bench.main(["env", "--quick", "--json"])
    assert seen["args"] == bench.Env(quick=True, json_out=True)


@pytest.mark.parametrize("command", ["physics", "env", "render", "scaling"])
def test_simulator_benchmarks_get_every_option_but_json_and_print_their_result(command, monkeypatch, capsys):
    import importlib
    import inspect

    module = importlib.import_module(f"bench_{command}")
    real, seen = getattr(module, command), {}

    def record(**kwargs):
        inspect.signature(real).bind(**kwargs)  # the real function takes exactly these keywords
        seen.update(kwargs)
        return {"benchmark": command, "ratio": 1.5}
    monkeypatch.setattr(module, command, record)
    assert bench.main([command, "--quick", "--json", "--seed", "3"]) == {"benchmark": command, "ratio": 1.5}
    assert json.loads(capsys.readouterr().out) == {"benchmark": command, "ratio": 1.5}
    cls = bench.BENCHMARKS[command][0]
    assert seen == {k: v for k, v in vars(cls(quick=True, seed=3)).items() if k != "json_out"}


@pytest.mark.slow
@pytest.mark.parametrize("command, keys", [
    ("physics", ["uav_slots_per_s", "overhead_ratio", "overhead_ratio_iqr", "bare_mj_step_uav_slots_per_s",
                 "kinematic_uav_slots_per_s", "mj_step_us", "rotors_uav_slots_per_s", "rotors_overhead_ratio",
                 "rotors_mj_step_us"]),
    ("env", ["uav_slots_per_s", "mec_overhead", "mec_overhead_iqr", "mec_ms_per_slot",
             "kinematic_mec_overhead", "kinematic_uav_slots_per_s", "kinematic_ue_walk_floor",
             "kinematic_mec_step_floor", "shared_area_cost", "kinematic_shared_area_cost"]),
    ("scaling", ["uav_slots_per_s_1", "uav_slots_per_s_3", "per_uav_slot_ratio_3", "per_uav_slot_ratio_3_max"]),
])
def test_tiny_run_reports_every_key(command, keys):
    # Five UAVs for env: one shared area of five beside five areas of one.
    extra = ["--sizes", "1", "3"] if command == "scaling" else ["--n-uavs", "5" if command == "env" else "3"]
    out = _run(command, "--json", "--rounds", "2", "--slots", "2", *extra)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert all(math.isfinite(result[k]) and result[k] > 0 for k in keys), result


def _bmm_flops(pairs) -> int:
    return sum(2 * a.shape[0] * a.shape[1] * a.shape[2] * b.shape[2] for a, b, _ in pairs)


def test_matmul_floor_holds_exactly_the_updates_products():
    import torch
    from bench_learn import MatmulFloor

    from learning.sac import FleetDiscreteSAC, SacConfig

    U, D, A, H, B = 2, 5, 3, (4, 6), 7
    fleet = FleetDiscreteSAC(U, D, A, SacConfig(hidden=H, batch_size=B), seed=0)
    floor = MatmulFloor(fleet, torch.float32)
    # Forward: actor on s and s' (U nets each), critics on s and targets on s' (2U each).
    per_net = B * (D * 4 + 4 * 6 + 6 * A)
    assert _bmm_flops(floor.forward) == 2 * per_net * (U + U + 2 * U + 2 * U)
    # Backward of the 3U trained nets: every weight gradient, input gradients of layers 2 and 3.
    assert _bmm_flops(floor.backward) == 2 * 3 * U * (per_net + B * (4 * 6 + 6 * A))
    for a, b, out in floor.forward + floor.backward:
        assert out.shape == (a.shape[0], a.shape[1], b.shape[2])
    floor.run()


def test_optimizer_floor_steps_every_network_and_the_target():
    import torch
    from bench_learn import OptimizerFloor, _batch

    from learning.sac import FleetDiscreteSAC, SacConfig

    fleet = FleetDiscreteSAC(2, 129, 17, SacConfig(hidden=(8,), batch_size=128), seed=0)
    floor = OptimizerFloor(fleet, _batch(2, seed=1))
    before = [p.detach().clone() for p in (*fleet.actor.parameters(), *fleet.critic.parameters(),
                                           *fleet.critic_target.parameters())]
    floor.run()
    after = [*fleet.actor.parameters(), *fleet.critic.parameters(), *fleet.critic_target.parameters()]
    assert all(not torch.equal(a, b) for a, b in zip(before, after))


def test_learn_reports_each_update_against_its_floor():
    """floor_ratio (_bf16): the fleet update over the matmul + optimiser floors of the same rounds; the
    update does the floors' work and more, so it is not far below 1 even on a noisy machine."""
    import bench_learn

    r = bench_learn.learn(quick=True, json_out=False, n_agents=2, threads=1)
    for key, fleet, matmul in (("floor_ratio", "fleet_update_ms", "matmul_floor_ms"),
                               ("floor_ratio_bf16", "fleet_bf16_update_ms", "matmul_bf16_floor_ms")):
        assert 0.5 < r[key] < 20 and math.isfinite(r[key])
        # A median of per-round ratios, near the ratio of the medians.
        assert r[key] == pytest.approx(r[fleet] / (r[matmul] + r["optimizer_floor_ms"]), rel=0.5)


def test_train_benchmark_times_the_same_fleet_flying_without_updates(monkeypatch):
    import bench_train

    built, original = [], bench_train.make_agent

    def recording(*args, **kwargs):
        agent = original(*args, **kwargs)
        built.append(agent)
        return agent
    monkeypatch.setattr(bench_train, "make_agent", recording)
    result = bench_train.train(episodes=1, n_uavs=1, backends=("kinematic",))
    trained, flight_only = built[0], built[1]
    # a warm-up episode and a timed one: at most one SPN update per slot, against none
    assert 0 < trained.spn.updates <= 2 * result["kinematic_updates_per_episode"]
    assert flight_only.spn.updates == 0
    # the shared SAC fleet and its Legendre-head twin: one update per slot from the first (a warm-up of one)
    shared, legendre = built[2], built[3]
    assert type(legendre.learner.actor).__name__ == "FleetLegendreOutcomeMLP"
    assert shared.learner.updates == legendre.learner.updates == 2 * result["kinematic_updates_per_episode"]
    assert result["legendre_over_shared_sac"] == pytest.approx(
        result["kinematic_legendre_sac_seconds_per_episode"] / result["kinematic_shared_sac_seconds_per_episode"])
    assert result["kinematic_flight_share"] == pytest.approx(
        result["kinematic_flight_seconds_per_episode"] / result["kinematic_seconds_per_episode"])
