"""scripts/experiments.py: one experiment end to end at the smoke preset, resume after a crash, usage
errors, the presets and cells of every experiment, the policy-swapping wrapper; all ten at smoke (slow)."""

import csv
import dataclasses
import json
import time

import experiment_policies as ep
import experiments
import numpy as np
import pytest
import torch

from federation.aggregate import kl_matrix
from learning.sac import FleetDiscreteSAC, SacConfig
from mjsim.fleet import paper_spec
from mjsim.outputs import MANIFEST


def _args(out, name="table3", **kw):
    return experiments.Args(name=name, preset="smoke", out=out, **kw)


def _strict_json(path):
    def refuse(token):
        raise AssertionError(f"{path} holds {token}, which strict JSON cannot")

    return json.loads(path.read_text(), parse_constant=refuse)


def check_files(out, name) -> dict:
    """Every file the experiment promises is there, non-empty and readable; its summary."""
    exp = experiments.EXPERIMENTS[name]
    promised = {*exp.files, *experiments.COMMON_FILES}
    assert set(_strict_json(out / MANIFEST)["files"]) == promised
    for f in promised:
        path = out / f
        assert path.stat().st_size > 0, f
        if f.endswith(".png"):
            assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", f
        elif f.endswith(".csv"):
            with open(path, newline="") as fh:
                rows = list(csv.reader(fh))
            assert len(rows) >= 2 and all(len(r) == len(rows[0]) for r in rows), f
        else:
            _strict_json(path)
    summary = _strict_json(out / "summary.json")
    assert summary["experiment"] == name and summary["preset"] == "smoke"
    for cell in summary["cells"]:
        assert _strict_json(out / "cells" / cell / experiments.MARKER)["settings"] == summary["cells"][cell]
    assert not list(out.glob(".partial-*"))
    return summary


def _usage_error(capsys, args) -> str:
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        experiments.main(args)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    return err


def _cells_csv(out):
    with open(out / "cells.csv", newline="") as f:
        return {r["cell"]: r["status"] for r in csv.DictReader(f)}


def test_table3_end_to_end_and_resume_after_a_crash(tmp_path, monkeypatch, capsys):
    straight = tmp_path / "straight"
    experiments.main(_args(straight))
    summary = check_files(straight, "table3")
    rows = summary["results"]["rows"]
    assert list(rows) == [label for label, _ in experiments.TABLE3_POLICIES]
    assert all(np.isfinite(rows[label][k]).all() for label in rows for k in experiments.METRICS)
    assert len(summary["cells"]) == 8 and set(_cells_csv(straight).values()) == {"ran"}

    # Without --resume an earlier run is refused; another experiment cannot resume it.
    assert "--resume" in _usage_error(capsys, _args(straight))
    assert "was made with NAME 'table3', this run has 'fig4'" in _usage_error(capsys, _args(straight, "fig4",
                                                                                             resume=True))

    # A crash in the fourth cell: three cells finished, no experiment files.
    run_eval, calls = experiments.run_eval, []

    def crashing(ctx, cell, cell_dir, results):
        calls.append(cell.id)
        if len(calls) == 4:
            raise RuntimeError("killed")
        return run_eval(ctx, cell, cell_dir, results)

    monkeypatch.setitem(experiments.RUNNERS, "evaluate", crashing)
    part = tmp_path / "part"
    with pytest.raises(RuntimeError, match="killed"):
        experiments.main(_args(part))
    assert not (part / MANIFEST).exists() and not (part / "summary.json").exists()
    finished = [c for c in calls[:3] if (part / "cells" / c / experiments.MARKER).is_file()]
    assert finished == calls[:3] and not (part / "cells" / calls[3] / experiments.MARKER).exists()

    # --resume runs only the five cells left and ends with the uninterrupted run's summary.
    calls.clear()
    monkeypatch.setitem(experiments.RUNNERS, "evaluate", lambda *a: calls.append(a[1].id) or run_eval(*a))
    experiments.main(_args(part, resume=True))
    assert len(calls) == 5 and not set(calls) & set(finished)
    assert check_files(part, "table3") == summary
    status = _cells_csv(part)
    assert [c for c, s in status.items() if s == "skipped"] == finished


@pytest.mark.parametrize("change, words", [
    ({"name": "fig11"}, "unknown NAME 'fig11'; valid: table3, fig4, fig5, fig6, table4, fig7, fig8, table5, fig9, "
                        "fig10"),
    ({"preset": "huge"}, "unknown --preset 'huge'; valid: smoke, quick, paper"),
    ({"backend": "gpu"}, "unknown --backend 'gpu'; valid: mujoco, kinematic"),
    ({"torch_threads": 0}, "--torch-threads must be an integer in [1, inf], got 0"),
    ({"resume": True, "overwrite": True}, "--resume and --overwrite exclude each other"),
])
def test_bad_arguments_exit_2_with_one_line_and_write_nothing(tmp_path, capsys, change, words):
    out = tmp_path / "out"
    args = _args(out)
    for k, v in change.items():
        setattr(args, k, v)
    assert words in _usage_error(capsys, args)
    assert not out.exists()


def test_an_out_that_is_a_file_is_refused_before_work(tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    assert "--out" in _usage_error(capsys, _args(tmp_path / "f"))
    assert "--out" in _usage_error(capsys, _args(tmp_path / "f" / "below"))


def test_help_lists_every_experiment():
    text = experiments._description()
    for name, exp in experiments.EXPERIMENTS.items():
        assert f"  {name:<7} {exp.description}" in text


@pytest.mark.parametrize("preset", list(experiments.PRESETS))
def test_every_experiment_has_distinct_cells_at_every_preset(preset, tmp_path):
    p = experiments.PRESETS[preset]
    experiments.check_preset(preset, p)
    for name, exp in experiments.EXPERIMENTS.items():
        ctx = experiments.Context(name, preset, p, "kinematic", tmp_path)
        cells = exp.cells(ctx)
        ids = [c.id for c in cells]
        assert len(ids) == len(set(ids)), name
        json.dumps(cells[0].settings, allow_nan=False)
        # Evaluations only fly models of cells that come before them.
        for i, c in enumerate(cells):
            if c.kind == "evaluate":
                for _, source in c.spec.policies:
                    if "model" in source:
                        assert source["model"] in ids[:i], (name, c.id)


def test_paper_preset_is_the_papers_scale():
    p = experiments.PRESETS["paper"]
    assert (p.n_uavs, p.episodes, p.horizon, p.eval_episodes) == (20, 500, 150, 100)
    assert p.fig8_G == (20, 15, 10, 5) and p.fig9_V == (0.0, 0.1, 0.25, 0.5, 1.0) and p.table5_L == (6, 7, 8)
    assert p.fig10_coverage == (60.0, 70.0, 80.0, 90.0, 100.0) and p.fig10_group_sizes == (4, 9, 14, 19, 24)
    assert p.fig10_speed == (10.0, 15.0, 20.0, 25.0, 30.0) and p.fig10_compute_ghz == (6.0, 7.0, 8.0, 9.0, 10.0)
    assert (p.fig10_group, p.fig10_group_G, p.dfrl_G) == (19, 5, 10)


def test_fig10_fleets_differ_from_the_standard_uav_in_one_parameter():
    su = paper_spec(1)
    for sweep, field, value in [("speed", "max_speed", 30.0), ("compute", "cpu_hz", 8e9)]:
        fleet = experiments.fig10_fleet(sweep, value if sweep == "speed" else 8.0, 3)
        assert fleet[0] == su and len(fleet) == 4
        assert all(getattr(h, field) == value for h in fleet[1:])
        assert all(h == dataclasses.replace(su, **{field: value}) for h in fleet[1:])
    cover = experiments.fig10_fleet("coverage", 90.0, 2)
    assert [h.coverage_radius for h in cover] == [su.coverage_radius, 90.0, 90.0]
    assert cover[1].observe_radius == pytest.approx(135.0)  # R / R* = 1.5, as Table II's
    group = experiments.fig10_fleet("group", 5, 99)
    assert len(group) == 6 and group[1].coverage_radius == experiments.GROUP_SWEEP_COVERAGE


# ------------------------------------------------------------ the policy-swapping wrapper
def _fleet_net(U=3, D=5, A=4):
    return FleetDiscreteSAC(U, D, A, SacConfig(hidden=(8,)), seed=1)


def test_swapped_actor_with_its_own_network_acts_as_the_fleet():
    net = _fleet_net()
    obs = np.random.default_rng(0).normal(size=(3, 5)).astype(np.float32)
    own = ep.SwappedActor(net, [[0], [1], [2]], seed=0)
    assert (own.act(obs, greedy=True) == net.act(obs, greedy=True)).all()
    # UAV 0 deciding with network 2 on its own state.
    other = ep.SwappedActor(net, [[2], [1], [0]], seed=0).act(obs, greedy=True)
    with torch.no_grad():
        probs = net.probs(torch.as_tensor(obs).unsqueeze(0).expand(3, -1, -1).contiguous()).numpy()
    assert other[0] == probs[2, 0].argmax() and other[2] == probs[0, 2].argmax()
    draws = ep.SwappedActor(net, [[0, 1, 2]] * 3, seed=5)
    a, b = draws.act(obs), ep.SwappedActor(net, [[0, 1, 2]] * 3, seed=5).act(obs)
    assert (a == b).all() and ((0 <= a) & (a < 4)).all()


def test_swap_decisions_replaces_only_the_deciding_network():
    class Flat:
        learner = _fleet_net()

    agent = Flat()
    net = agent.learner
    ep.swap_decisions(agent, [[0, 1]] * 3, seed=0)
    assert isinstance(agent.learner, ep.SwappedActor) and agent.learner.net is net
    with pytest.raises(ValueError):
        ep.swap_decisions(Flat(), [[0]], seed=0)


def test_visited_kl_and_similarity_halves():
    class Flat:
        learner = _fleet_net()

    g = np.random.default_rng(1)
    states = [g.normal(size=(3, 5)).astype(np.float32) for _ in range(7)]
    M = ep.visited_kl(Flat(), states)
    assert M.shape == (3, 3) and np.allclose(np.diag(M), 0) and (M >= 0).all()
    on_uav1 = torch.as_tensor(np.stack(states)[:, 1]).unsqueeze(0).expand(3, -1, -1).contiguous()
    assert M[1] == pytest.approx(kl_matrix(Flat.learner.probs(on_uav1))[1])
    A = np.array([[0, 3, 1, 2], [5, 0, 5, 1], [0, 0, 0, 0], [4, 2, 9, 0]], float)
    top, bottom = ep.similarity_halves(A)
    assert top == [[0, 2], [1, 3], [2, 0], [3, 1]] and bottom == [[3, 1], [0, 2], [1, 3], [0, 2]]


# ------------------------------------------------------------ all ten (slow)
@pytest.mark.slow
def test_every_experiment_at_the_smoke_preset(tmp_path, monkeypatch):
    seconds = {}
    for name in experiments.EXPERIMENTS:
        t0 = time.perf_counter()
        experiments.main(_args(tmp_path / name, name))
        seconds[name] = time.perf_counter() - t0
        check_files(tmp_path / name, name)
    print("smoke seconds:", {k: round(v, 1) for k, v in seconds.items()})
    # A training cell killed after its last checkpoint continues with train.py's --resume.
    import export_policy
    import train

    export, resumes = export_policy.main, []
    monkeypatch.setattr(export_policy, "main", lambda a: (_ for _ in ()).throw(RuntimeError("killed")))
    with pytest.raises(RuntimeError, match="killed"):
        experiments.main(_args(tmp_path / "fig9-part", "fig9"))
    monkeypatch.setattr(export_policy, "main", export)
    main = train.main
    monkeypatch.setattr(train, "main", lambda a, fleet=None: resumes.append(a.resume) or main(a, fleet=fleet))
    experiments.main(_args(tmp_path / "fig9-part", "fig9", resume=True))
    assert resumes[0] is True and check_files(tmp_path / "fig9-part", "fig9") == check_files(tmp_path / "fig9",
                                                                                              "fig9")
    # --overwrite starts again.
    experiments.main(_args(tmp_path / "fig9-part", "fig9", overwrite=True))
    assert set(_cells_csv(tmp_path / "fig9-part").values()) == {"ran"}
