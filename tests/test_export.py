"""export_policy.py ships the acting part of a run; evaluate.py reads it."""

import json
import subprocess
from pathlib import Path

import pytest
import test_train as tt

from learning.checkpoint import load_checkpoint
from skyfed.wiring import training as train
from skyfed.wiring.provenance import recorded_path

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("algo", ["sac", "d3qn"])
def test_exported_float32_policy_evaluates_exactly_like_the_checkpoint(tmp_path, algo):
    from skyfed.wiring import evaluation as evaluate
    from skyfed.wiring import export as export_policy

    run = tt._flat_args(tmp_path / "run", algo, episodes=2)
    train.main(run)
    out = tmp_path / "model"
    export_policy.main(export_policy.Args(checkpoint=run.run_dir, out=out, dtype="float32"))
    shipped = out / "model.pt"
    assert shipped.stat().st_size < (run.run_dir / "checkpoint.pt").stat().st_size / 2
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["algo"] == algo and prov["training_run"]["seed"] == run.seed
    # The run lies outside the current folder: only its folder and file name are recorded.
    assert prov["source_checkpoint"] == "run/checkpoint.pt"
    # Its own command, whatever process called it (here pytest; in an experiment, experiments.py).
    assert prov["command"].startswith(f"python scripts/export_policy.py {run.run_dir} --out {out} --dtype float32")
    assert load_checkpoint(shipped)[1]["source"] == "run/checkpoint.pt"
    labels = [str(run.run_dir / "checkpoint.pt"), str(out)]
    summary = evaluate.main(evaluate.Args(policy=labels, n_uavs=2, horizon=6, episodes=2, seed=3,
                                          out=tmp_path / "ev"))
    assert summary[labels[0]] == summary[labels[1]]


def test_float16_shdrln_export_loads_and_evaluates(tmp_path, skills_dir):
    from skyfed.wiring import evaluation as evaluate
    from skyfed.wiring import export as export_policy

    run = tt._shdrln_args(tmp_path / "run", skills_dir, episodes=1)
    train.main(run)
    out = tmp_path / "model"
    export_policy.main(export_policy.Args(checkpoint=run.run_dir, out=out))
    summary = evaluate.main(evaluate.Args(policy=[str(out / "model.pt")], n_uavs=2, horizon=6, episodes=1,
                                          out=tmp_path / "ev"))
    assert 0 <= summary[str(out / "model.pt")]["coverage"][0] <= 1


def test_export_refuses_what_is_not_a_run(tmp_path, capsys):
    from skyfed.wiring import export as export_policy

    bad = tmp_path / "x.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(SystemExit) as e:
        export_policy.main(export_policy.Args(checkpoint=bad, out=tmp_path / "m"))
    assert e.value.code == 2 and "x.pt" in capsys.readouterr().err
    assert not (tmp_path / "m").exists()


def test_each_shipped_skill_flies_alone_and_repeats():
    """The skills in assets/models/skills load for the paper fleet and act greedily (Table III rows)."""
    from mjsim.env import FleetEnv
    from mjsim.fleet import paper_fleet
    from skyfed.wiring import policies

    env = FleetEnv(paper_fleet(3), backend="kinematic", seed=0, horizon=4, n_ues=10)
    names = [n for n in policies.POLICIES if n.startswith("skill:")]
    assert len(names) == 6
    for name in names:
        runs = []
        for _ in range(2):
            pol = policies.make_policy(name, env, 0)
            obs, _ = env.reset(seed=1)
            acts = []
            for _ in range(4):
                a = pol.act(obs)
                assert a.shape == (3,) and ((0 <= a) & (a < 17)).all()
                acts.append(a)
                obs, *_ = env.step(a)
            runs.append(acts)
        assert all((x == y).all() for x, y in zip(*runs))


def test_the_shipped_fleet_skills_and_their_shdrln_fleet_load_and_fly_any_fleet():
    """assets/models/skills-fleet: seven fleet DSNs made for the paper's layout and actions; the shipped shared
    SHDRLN fleet carries them, and as a shared network flies a fleet of another size (here j = 5..7)."""
    from learning.checkpoint import load_checkpoint
    from learning.dsn import dsn_from_state, dsn_kind
    from learning.skills import ALL_SKILL_NAMES
    from mjsim.constants import MODELS_DIR
    from skyfed import api

    for name in ALL_SKILL_NAMES:
        state, meta = load_checkpoint(MODELS_DIR / "skills-fleet" / f"skill_{name}.pt",
                                      {"kind": "skill_dsn", "skill": name, "dsn_input": "fleet"})
        assert dsn_kind(dsn_from_state(state["dsn"])) == "fleet"
    env = api.make_env(3, seed=4, first_uav=5, horizon=6, n_ues=10)
    policy = api.load_policy("shdrln-shared-fleet20", env)
    assert policy.agent.skills.names == ALL_SKILL_NAMES
    assert [dsn_kind(net) for net in policy.agent.dsns] == ["fleet"] * 7
    result = api.evaluate({"model": policy}, env, episodes=1, seed=4)
    assert result.summary["model"]["eta"][0] > 0


def test_sampled_evaluation_repeats_and_differs_from_greedy(tmp_path):
    from skyfed.wiring import evaluation as evaluate

    run = tt._flat_args(tmp_path / "run", "sac", episodes=1)
    train.main(run)
    base = dict(policy=[str(run.run_dir)], n_uavs=2, horizon=8, episodes=2, seed=4)
    greedy = evaluate.main(evaluate.Args(out=tmp_path / "g", **base))
    sampled = [evaluate.main(evaluate.Args(out=tmp_path / f"s{k}", sample_actions=True, **base)) for k in range(2)]
    assert sampled[0] == sampled[1]
    assert sampled[0] != greedy  # a barely trained policy is far from deterministic


def test_a_recorded_path_is_relative_or_only_its_folder_and_file(tmp_path, monkeypatch):
    (tmp_path / "runs" / "a").mkdir(parents=True)
    monkeypatch.chdir(tmp_path)
    assert recorded_path("runs/a/checkpoint.pt") == "runs/a/checkpoint.pt"
    assert recorded_path(tmp_path / "runs" / "a" / "checkpoint.pt") == "runs/a/checkpoint.pt"
    monkeypatch.chdir(tmp_path / "runs" / "a")
    assert recorded_path(tmp_path / "elsewhere" / "b" / "checkpoint.pt") == "b/checkpoint.pt"


def test_no_committed_model_records_the_folders_of_the_machine_that_made_it():
    """Shipped and cited models carry their source checkpoint's folder and name, not an absolute path."""
    tracked = subprocess.run(["git", "ls-files", "*.pt"], cwd=ROOT, capture_output=True, text=True)
    if tracked.returncode != 0:
        pytest.skip("not a git checkout")
    models = [ROOT / f for f in tracked.stdout.split() if f.endswith("model.pt")]
    assert models
    for f in models:
        source = load_checkpoint(f)[1].get("source", "")
        assert not Path(source).is_absolute(), f"{f.relative_to(ROOT)} records {source}"
