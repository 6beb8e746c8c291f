"""train.py end to end on tiny runs: the files it promises, exact resume, usage errors, refused checkpoints."""

import csv
import json

import numpy as np
import pytest
import torch

from learning import registry
from learning.checkpoint import load_checkpoint, save_checkpoint
from mjsim.reward import RewardWeights
from mjsim.wind import WindConfig
from skyfed.wiring import training as train
from skyfed.wiring.provenance import command_line


class ToyAgent:
    """A stand-in FleetAgent: per-UAV action values learnt as a bandit, with every kind of state to resume.

    It samples from its own numpy Generator, draws one number per slot from
    torch's *global* generator (so a resume that forgot the global RNG state
    would change its statistics) and counts its updates.
    """

    name = "toy"

    def __init__(self, n_agents: int, n_actions: int, seed: int):
        self.values = np.zeros((n_agents, n_actions))
        self.rng = np.random.default_rng(seed)
        self.updates = 0
        self.warmup = 3

    def reset(self, obs):
        assert obs.ndim == 2 and obs.shape[0] == self.values.shape[0]

    def act(self, obs, greedy=False):
        if greedy:
            return self.values.argmax(axis=1)
        explore = self.rng.random(len(self.values)) < 0.5
        return np.where(explore, self.rng.integers(0, self.values.shape[1], len(self.values)),
                        self.values.argmax(axis=1))

    def observe(self, obs, action, reward, next_obs, terminated, truncated, info):
        self.updates += 1
        if self.updates <= self.warmup:
            return {}
        rows = np.arange(len(action))
        td = reward - self.values[rows, action]
        self.values[rows, action] += 0.1 * td
        return {"loss": float(np.abs(td).mean()), "noise": float(torch.rand(1))}

    def state_dict(self):
        return {"values": self.values.copy(), "rng": self.rng.bit_generator.state, "updates": self.updates}

    def load_state_dict(self, d):
        self.values = np.array(d["values"])
        self.rng.bit_generator.state = d["rng"]
        self.updates = int(d["updates"])

    def config(self):
        return {"warmup": self.warmup}


def _build_toy(spec, config, seed, skills_dir):
    return ToyAgent(spec.n_agents, spec.n_actions, seed)


@pytest.fixture(autouse=True)
def toy_registered(monkeypatch):
    """A new algorithm is one class plus one registry entry (removed again after each test)."""
    monkeypatch.setitem(registry.ALGORITHMS, "toy", registry.Algorithm(_build_toy))


def _args(run_dir, **kw):
    base = dict(algo="toy", backend="kinematic", n_uavs=2, episodes=3, seed=5, run_dir=run_dir,
                checkpoint_every=1, horizon=8)
    return train.Args(**{**base, **kw})


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_tiny_run_writes_the_promised_files(tmp_path, capsys):
    args = _args(tmp_path / "run")
    out = train.main(args)
    for name in (*train.OUTPUTS, "manifest.json"):
        assert (args.run_dir / name).stat().st_size > 0, name
    rows = _rows(args.run_dir / "metrics.csv")
    assert list(rows[0])[: len(train.BASE_COLUMNS)] == list(train.BASE_COLUMNS)
    assert {"loss", "noise"} <= set(rows[0])
    assert [r["episode"] for r in rows] == ["1", "2", "3"]
    for r, o in zip(rows, out["rows"]):
        assert float(r["eta"]) == o["eta"] and 0 <= float(r["coverage"]) <= 1 and float(r["seconds"]) > 0
    uav = _rows(args.run_dir / "per_uav.csv")
    assert [(u["episode"], u["uav"]) for u in uav] == [(str(e), str(j)) for e in (1, 2, 3) for j in (1, 2)]
    # The fleet's reward is the mean of the UAVs' returns, its violations their mean count.
    for e in (1, 2, 3):
        mine = [u for u in uav if u["episode"] == str(e)]
        assert float(rows[e - 1]["reward"]) == pytest.approx(np.mean([float(u["reward"]) for u in mine]))
        assert float(rows[e - 1]["violations"]) == pytest.approx(np.mean([float(u["violations"]) for u in mine]))
    avg = _rows(args.run_dir / "averages.csv")
    assert len(avg) == 1 and float(avg[0]["eta"]) == pytest.approx(np.mean([float(r["eta"]) for r in rows]))
    state, meta = load_checkpoint(args.run_dir / "checkpoint.pt", {"algo": "toy", "n_agents": 2})
    assert meta["episode"] == 3 and state["agent"]["updates"] == 3 * 8
    assert "W_T" in capsys.readouterr().err  # the progress bar's live metrics


def test_episode_seeds_differ_and_repeat():
    seeds = [train.episode_seed(5, e) for e in range(4)]
    assert len(set(seeds)) == 4 and seeds == [train.episode_seed(5, e) for e in range(4)]
    assert train.episode_seed(6, 0) not in seeds


def _comparable(path):
    return [{k: v for k, v in r.items() if k != "seconds"} for r in _rows(path)]


@pytest.mark.parametrize("every, first", [pytest.param(1, 2, marks=pytest.mark.slow), (2, 3)])
def test_kill_and_resume_gives_the_metrics_of_a_straight_run(tmp_path, every, first):
    straight = _args(tmp_path / "straight", episodes=5, checkpoint_every=every)
    train.main(straight)
    part = _args(tmp_path / "part", episodes=first, checkpoint_every=every)
    train.main(part)
    if first % every:
        # A run killed after episode 3 with its last checkpoint at 2: its CSV holds a row the resume redoes.
        state, meta = load_checkpoint(part.run_dir / "checkpoint.pt", {})
        assert meta["episode"] == first
    train.main(_args(tmp_path / "part", episodes=5, checkpoint_every=every, resume=True))
    for name in ("metrics.csv", "per_uav.csv", "averages.csv"):
        a, b = _comparable(straight.run_dir / name), _comparable(part.run_dir / name)
        assert a == b, name
    assert _rows(part.run_dir / "metrics.csv")[-1]["episode"] == "5"


def test_resume_from_a_checkpoint_before_the_last_rows(tmp_path):
    # Killed after episode 3 with the checkpoint at 2: episode 3 is run again, identically.
    straight = _args(tmp_path / "s", episodes=4, checkpoint_every=2)
    train.main(straight)
    part = _args(tmp_path / "p", episodes=2, checkpoint_every=2)
    train.main(part)
    ck = (part.run_dir / "checkpoint.pt").read_bytes()
    train.main(_args(tmp_path / "p", episodes=3, checkpoint_every=5, resume=True))
    (part.run_dir / "checkpoint.pt").write_bytes(ck)
    train.main(_args(tmp_path / "p", episodes=4, checkpoint_every=2, resume=True))
    assert _comparable(straight.run_dir / "metrics.csv") == _comparable(part.run_dir / "metrics.csv")
    cfg = (part.run_dir / "config.json").read_text()
    assert '"resumed_at_episodes": [\n    2\n  ]' in cfg


def test_new_cities_every_episode_changes_the_cities_reproducibly(tmp_path):
    args = _args(tmp_path / "r", new_cities_every_episode=True, episodes=2)
    envs = [train.make_env(train.check_args(args), args, e) for e in (0, 1)]
    plain = train.make_env(train.check_args(args), args, None)
    boxes = [[c.boxes for c in e.cities] for e in envs]
    assert not np.array_equal(boxes[0][0], boxes[1][0])
    assert not np.array_equal(boxes[0][0], plain.cities[0].boxes)
    again = train.make_env(train.check_args(args), args, 1)
    assert all(np.array_equal(a.boxes, b) for a, b in zip(again.cities, boxes[1]))
    train.main(args)
    assert len(_rows(args.run_dir / "metrics.csv")) == 2


@pytest.mark.parametrize("flag, value", [("episodes", 0), ("n_uavs", 0), ("seed", -1), ("horizon", 0),
                                         ("checkpoint_every", 0), ("algo", "a2c"), ("backend", "gazebo"),
                                         ("torch_threads", 0)])
def test_bad_arguments_exit_2_naming_the_flag(tmp_path, capsys, flag, value):
    with pytest.raises(SystemExit) as e:
        train.main(_args(tmp_path / "r", **{flag: value}))
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--" + flag.replace("_", "-") in err and err.count("\n") == 1
    assert not (tmp_path / "r").exists()


def test_run_dir_rules(tmp_path, capsys):
    args = _args(tmp_path / "r", episodes=1)
    train.main(args)
    with pytest.raises(SystemExit) as e:
        train.main(args)  # an earlier run is there
    assert e.value.code == 2 and "--run-dir" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train.main(_args(tmp_path / "r", episodes=1, resume=True, overwrite=True))
    assert "--resume and --overwrite" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train.main(_args(tmp_path / "empty", resume=True))
    assert "holds no checkpoint.pt" in capsys.readouterr().err
    train.main(_args(tmp_path / "r", episodes=2, overwrite=True))
    assert len(_rows(args.run_dir / "metrics.csv")) == 2


@pytest.mark.parametrize("change, words", [({"n_uavs": 3}, "--n-uavs 2, this run has 3"),
                                           ({"seed": 6}, "--seed 5, this run has 6"),
                                           ({"horizon": 9}, "--horizon 8, this run has 9"),
                                           ({"reward": RewardWeights(penalty=5.0)},
                                            "--reward.penalty 1.2, this run has 5.0"),
                                           ({"wind": WindConfig(speed=6.0)}, "--wind.speed 0.0, this run has 6.0")])
def test_mismatched_checkpoint_on_resume_is_the_one_line_error(tmp_path, capsys, change, words):
    train.main(_args(tmp_path / "r", episodes=1))
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        train.main(_args(tmp_path / "r", episodes=2, resume=True, **change))
    err = capsys.readouterr().err
    assert e.value.code == 2 and words in err and "checkpoint.pt" in err and err.count("\n") == 1


def test_reward_weights_are_what_the_agents_learn_from(tmp_path):
    # All four weights 0: every return is 0; Table II's give a nonzero one.
    zero = RewardWeights(coverage=0.0, efficiency=0.0, waiting=0.0, penalty=0.0)
    train.main(_args(tmp_path / "zero", episodes=1, reward=zero))
    train.main(_args(tmp_path / "paper", episodes=1))
    assert float(_rows(tmp_path / "zero" / "metrics.csv")[0]["reward"]) == 0.0
    assert float(_rows(tmp_path / "paper" / "metrics.csv")[0]["reward"]) != 0.0
    config = json.loads((tmp_path / "zero" / "config.json").read_text())
    assert "--reward.efficiency 0.0" in config["command"]


def test_damaged_or_foreign_checkpoint_on_resume_is_refused(tmp_path, capsys):
    args = _args(tmp_path / "r", episodes=1)
    train.main(args)
    path = args.run_dir / "checkpoint.pt"
    state, meta = load_checkpoint(path, {})
    save_checkpoint(path, state, {**meta, "algo": "sac"})
    with pytest.raises(SystemExit):
        train.main(_args(tmp_path / "r", episodes=2, resume=True))
    assert "algo='sac', this run needs algo='toy'" in capsys.readouterr().err
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(SystemExit):
        train.main(_args(tmp_path / "r", episodes=2, resume=True))
    assert "truncated or corrupted" in capsys.readouterr().err


def test_first_uav_picks_table_ii_airframes_and_is_part_of_the_identity(tmp_path, capsys):
    from mjsim.fleet import paper_spec

    args = _args(tmp_path / "r", episodes=1, first_uav=12)
    assert [s.coverage_radius for s in train.check_args(args)] == [paper_spec(12).coverage_radius,
                                                                   paper_spec(13).coverage_radius] == [56.0, 56.5]
    # j = 1 leaves the identity as runs from before the flag recorded it.
    for default in (None, 1):
        assert "first_uav" not in train.identity(_args(tmp_path / "x", first_uav=default))
    assert train.identity(args)["first_uav"] == 12
    train.main(args)
    assert json.loads((args.run_dir / "config.json").read_text())["args"]["first_uav"] == 12
    with pytest.raises(SystemExit):
        train.main(_args(tmp_path / "r", episodes=2, resume=True))
    assert "was made with --first-uav 12, this run has 1" in capsys.readouterr().err  # absent: j = 1
    with pytest.raises(SystemExit):
        train.main(_args(tmp_path / "bad", first_uav=0))
    assert "--first-uav" in capsys.readouterr().err


# ------------------------------------------------------------ evaluate.py with checkpoints
def test_evaluate_takes_checkpoints_and_acts_greedily(tmp_path):
    from mjsim.env import FleetEnv
    from mjsim.fleet import paper_fleet
    from skyfed.wiring import evaluation as evaluate

    run = _args(tmp_path / "run", episodes=2)
    train.main(run)
    labels = ["random", str(run.run_dir), str(run.run_dir / "checkpoint.pt")]
    args = evaluate.Args(policy=labels, n_uavs=2, horizon=6, episodes=2, seed=9, out=tmp_path / "ev")
    summary = evaluate.main(args)
    assert list(summary) == labels
    assert summary[labels[1]] == summary[labels[2]]
    # The same episodes by hand: the checkpoint's values, argmax actions, seeds 9 and 10.
    state, _ = load_checkpoint(run.run_dir / "checkpoint.pt", {})
    env = FleetEnv(paper_fleet(2), backend="kinematic", seed=9, horizon=6)
    etas = []
    for ep in range(2):
        obs, _ = env.reset(seed=9 + ep)
        for _ in range(6):
            obs, *_ = env.step(state["agent"]["values"].argmax(axis=1))
        etas.append(env.metrics()["eta"])
    assert summary[labels[1]]["eta"] == pytest.approx([np.mean(etas), np.std(etas)])


def test_evaluate_refuses_a_checkpoint_of_another_fleet_before_any_work(tmp_path, capsys):
    from skyfed.wiring import evaluation as evaluate

    run = _args(tmp_path / "run", episodes=1)
    train.main(run)
    capsys.readouterr()
    args = evaluate.Args(policy=["manual", str(run.run_dir)], n_uavs=3, horizon=6, episodes=1, out=tmp_path / "ev")
    with pytest.raises(SystemExit) as e:
        evaluate.main(args)
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.count("\n") == 1
    assert "--policy" in err and "n_agents=2, this run needs n_agents=3" in err
    assert not (tmp_path / "ev").exists()
    with pytest.raises(SystemExit):
        evaluate.main(evaluate.Args(policy=["lawnmower"], out=tmp_path / "ev"))
    assert "unknown --policy 'lawnmower'" in capsys.readouterr().err


# ------------------------------------------------------------ SHDRLN and pretrained skills
TINY_SAC = dict(hidden=(8, 8), warmup=2, batch_size=4, buffer_size=64)


def test_pretrain_skills_writes_loadable_dsns_and_provenance(skills_dir):
    import json

    from learning.skills import SKILL_NAMES

    prov = json.loads((skills_dir / "provenance.json").read_text())
    assert prov["episodes"] == 2 and prov["seed"] == 3
    assert prov["command"].startswith("python scripts/pretrain_skills.py --skills cover_ues cover_backlog")
    assert "--episodes 2 " in prov["command"] and "--sac.hidden 8 8 " in prov["command"]
    assert set(prov["wall_time_s"]) == {"total", *SKILL_NAMES}
    rows = _rows(skills_dir / "skills.csv")
    assert [(r["skill"], r["episode"]) for r in rows] == [(s, str(e)) for s in SKILL_NAMES for e in (1, 2)]
    # save_energy's reward is -(slot energy) / (hover energy): about -1 per slot near hover, never above 0.
    saving = [float(r["skill_reward"]) for r in rows if r["skill"] == "save_energy"]
    assert all(-3 < s < -0.5 for s in saving)
    for name in SKILL_NAMES:
        state, meta = load_checkpoint(skills_dir / f"skill_{name}.pt", {"kind": "skill_dsn", "skill": name})
        assert state["dsn"]["0.weight"].shape == (8, meta["local_dim"]) and meta["episodes"] == 2


def _shdrln_args(run_dir, skills_dir, **kw):
    from learning.sac import SacConfig

    return _args(run_dir, algo="shdrln", skills_dir=skills_dir, shdrln=SacConfig(**TINY_SAC), **kw)


def test_pretrain_skills_on_new_cities_every_episode(tmp_path):
    from learning.sac import SacConfig
    from skyfed.wiring import skills as pretrain_skills

    def run(name, new):
        out = tmp_path / name
        pretrain_skills.main(pretrain_skills.Args(skills=["cover_blocks"], episodes=2, n_uavs=2, horizon=4, out=out,
                                                  seed=3, new_cities_every_episode=new, sac=SacConfig(**TINY_SAC)))
        rows = _rows(out / "skills.csv")
        return [(r["eta"], r["coverage"]) for r in rows], json.loads((out / "provenance.json").read_text())

    fixed, prov_fixed = run("fixed", False)
    new, prov_new = run("new", True)
    again, _ = run("again", True)
    assert new == again and new != fixed
    assert prov_new["new_cities_every_episode"] and not prov_fixed["new_cities_every_episode"]
    assert "--new-cities-every-episode" in prov_new["command"]


def test_shdrln_kill_and_resume_gives_the_metrics_of_a_straight_run(tmp_path, skills_dir):
    straight = _shdrln_args(tmp_path / "s", skills_dir, episodes=3)
    train.main(straight)
    train.main(_shdrln_args(tmp_path / "p", skills_dir, episodes=2))
    train.main(_shdrln_args(tmp_path / "p", skills_dir, episodes=3, resume=True))
    a, b = _comparable(straight.run_dir / "metrics.csv"), _comparable(tmp_path / "p" / "metrics.csv")
    assert a == b and "critic_loss" in a[-1] and a[-1]["critic_loss"] != ""


def test_shdrln_on_fleet_skills_kill_and_resume_gives_the_metrics_of_a_straight_run(tmp_path):
    """The testbed's SHDRLN recipe: fleet DSNs (pretrain_skills.py --dsn-input fleet, a Legendre outcome head,
    two gradient steps a slot) under one shared SPN; its DSNs travel in the checkpoint and evaluate with it."""
    from learning.sac import SacConfig
    from skyfed.wiring import evaluation as evaluate
    from skyfed.wiring import skills as pretrain_skills

    skills = tmp_path / "skills"
    pretrain_skills.main(pretrain_skills.Args(episodes=1, n_uavs=2, horizon=6, out=skills, seed=3, dsn_input="fleet",
                                              gradient_steps=2,
                                              sac=SacConfig(**TINY_SAC, outcome_head="legendre")))
    _, meta = load_checkpoint(skills / "skill_cover_ues.pt", {"kind": "skill_dsn", "dsn_input": "fleet"})
    assert meta["gradient_steps"] == 2 and meta["local_dim"] == 48
    straight = _shdrln_args(tmp_path / "s", skills, episodes=3, sharing="shared")
    train.main(straight)
    train.main(_shdrln_args(tmp_path / "p", skills, episodes=2, sharing="shared"))
    train.main(_shdrln_args(tmp_path / "p", skills, episodes=3, sharing="shared", resume=True))
    a, b = _comparable(straight.run_dir / "metrics.csv"), _comparable(tmp_path / "p" / "metrics.csv")
    assert a == b and a[-1]["critic_loss"] != ""
    config = json.loads((tmp_path / "s" / "config.json").read_text())
    assert config["agent"]["dsn_inputs"] == ["fleet"] * 6
    # The run's DSNs are in its checkpoint: it evaluates with skills of another kind in --skills-dir.
    out = evaluate.main(evaluate.Args(policy=[str(tmp_path / "s")], backend="kinematic", n_uavs=2, episodes=1,
                                      seed=9, horizon=6, out=tmp_path / "ev"))
    assert out is not None


def test_shdrln_with_the_serve_skill_trains_exports_and_evaluates_with_its_seven_skills(tmp_path, skills_dir,
                                                                                        capsys):
    import shutil

    from learning.sac import SacConfig
    from learning.skills import SKILL_NAMES
    from skyfed.wiring import evaluation as evaluate
    from skyfed.wiring import export
    from skyfed.wiring import skills as pretrain_skills

    seven = tmp_path / "seven"
    shutil.copytree(skills_dir, seven)
    pretrain_skills.main(pretrain_skills.Args(skills=["serve"], episodes=1, n_uavs=2, horizon=6, out=tmp_path / "sv",
                                              seed=3, sac=SacConfig(**TINY_SAC)))
    shutil.copy(tmp_path / "sv" / "skill_serve.pt", seven)
    names = [*SKILL_NAMES, "serve"]
    run = _shdrln_args(tmp_path / "r", seven, episodes=2, skills=names)
    train.main(run)
    _, meta = load_checkpoint(tmp_path / "r" / "checkpoint.pt")
    assert [s["name"] for s in meta["agent"]["skills"]] == names and meta["run"]["skills"] == names
    assert len(meta["agent"]["dsn_dims"]) == 7
    usage = json.loads((tmp_path / "r" / "config.json").read_text())
    assert "--skills " + " ".join(names) in usage["command"]
    # A resume with another skill set is refused; the default run records no skill set at all.
    with pytest.raises(SystemExit):
        train.main(_shdrln_args(tmp_path / "r", seven, episodes=3, resume=True))
    assert "skills" in capsys.readouterr().err
    export.main(export.Args(tmp_path / "r", out=tmp_path / "m"))
    for policy in (tmp_path / "r", tmp_path / "m"):
        evaluate.main(evaluate.Args(policy=[str(policy)], backend="kinematic", n_uavs=2, episodes=1, seed=9,
                                    horizon=6, out=tmp_path / f"ev-{policy.name}"))
    with pytest.raises(SystemExit):
        train.main(_args(tmp_path / "sac", algo="sac", skills=names))
    assert "--skills: sac flies no skills" in capsys.readouterr().err
    # --init-from another skill set is refused in one line; the paper's six named in full are no skill set.
    with pytest.raises(SystemExit) as e:
        train.main(_shdrln_args(tmp_path / "i", seven, episodes=1, init_from=tmp_path / "r"))
    err = capsys.readouterr().err
    assert e.value.code == 2 and "--skills" in err and err.count("\n") == 1
    assert "skills" not in train.identity(_shdrln_args(tmp_path / "x", seven, skills=list(SKILL_NAMES)))


def test_pretrain_skills_refuses_an_outcome_head_on_local_dsns(tmp_path, capsys):
    from learning.sac import SacConfig
    from skyfed.wiring import skills as pretrain_skills

    with pytest.raises(SystemExit) as e:
        pretrain_skills.main(pretrain_skills.Args(episodes=1, n_uavs=2, horizon=4, out=tmp_path / "o",
                                                  sac=SacConfig(**TINY_SAC, outcome_head="legendre")))
    err = capsys.readouterr().err
    assert e.value.code == 2 and "--dsn-input fleet" in err and err.count("\n") == 1


def test_shdrln_refuses_a_wrong_skill_file(tmp_path, skills_dir, capsys):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(skills_dir, bad)
    shutil.copy(bad / "skill_cover_ues.pt", bad / "skill_save_energy.pt")
    with pytest.raises(SystemExit) as e:
        train.main(_shdrln_args(tmp_path / "r", bad, episodes=1))
    err = capsys.readouterr().err
    assert e.value.code == 2 and "--skills-dir" in err and "skill_save_energy.pt" in err and err.count("\n") == 1


def test_shdrln_checkpoint_evaluates_with_its_own_dsns(tmp_path, skills_dir):
    import shutil

    from skyfed.wiring import evaluation as evaluate

    copy = tmp_path / "skills"
    shutil.copytree(skills_dir, copy)
    run = _shdrln_args(tmp_path / "run", copy, episodes=1)
    train.main(run)
    ev = evaluate.Args(policy=[str(run.run_dir)], n_uavs=2, horizon=6, episodes=2, out=tmp_path / "ev")
    first = evaluate.main(ev)
    # The checkpoint carries its DSNs: evaluation needs no skills folder, and repeats exactly.
    shutil.rmtree(copy)
    again = evaluate.main(evaluate.Args(**{**vars(ev), "out": tmp_path / "ev2"}))
    assert first == again and 0 <= first[str(run.run_dir)]["coverage"][0] <= 1


def test_recorded_command_parses_back_to_the_same_arguments(tmp_path):
    import tyro

    from learning.sac import SacConfig

    args = train.Args(algo="shdrln", n_uavs=3, episodes=4, run_dir=tmp_path / "r", resume=True,
                      power_model="physical", shdrln=SacConfig(hidden=(8, 4), warmup=7, bf16=True))
    words = command_line("train.py", args).split()
    assert words[:2] == ["python", "scripts/train.py"]
    assert tyro.cli(train.Args, args=words[2:]) == args


# ------------------------------------------------------------ the flat baselines
def _flat_args(run_dir, algo, **kw):
    if algo == "sac":
        from learning.sac import SacConfig

        return _args(run_dir, **{"algo": "sac", "sac": SacConfig(**TINY_SAC), **kw})
    from learning.d3qn import D3qnConfig

    return _args(run_dir, algo="d3qn", d3qn=D3qnConfig(hidden=(8, 8), warmup=2, batch_size=4, buffer_size=64,
                                                      target_sync=3, eps_decay_slots=10), **kw)


@pytest.mark.parametrize("algo", ["sac", "d3qn"])
def test_flat_agents_resume_to_the_metrics_of_a_straight_run(tmp_path, algo):
    pytest.importorskip("learning.agents")
    straight = _flat_args(tmp_path / "s", algo, episodes=3, checkpoint_every=2)
    train.main(straight)
    train.main(_flat_args(tmp_path / "p", algo, episodes=2, checkpoint_every=2))
    train.main(_flat_args(tmp_path / "p", algo, episodes=3, checkpoint_every=2, resume=True))
    a, b = _comparable(straight.run_dir / "metrics.csv"), _comparable(tmp_path / "p" / "metrics.csv")
    assert a == b and len(a[0]) > len(train.BASE_COLUMNS) - 1  # the agent's losses are recorded
    # A changed hyperparameter is another run: refused on resume.
    other = _flat_args(tmp_path / "p", algo, episodes=4, resume=True)
    getattr(other, algo).gamma = 0.9
    with pytest.raises(SystemExit):
        train.main(other)


def test_a_checkpoint_recorded_before_a_hyperparameter_existed_resumes(tmp_path, capsys):
    from learning.sac import SacConfig

    def args(**kw):
        return _args(tmp_path / "old", algo="sac", sac=SacConfig(**TINY_SAC), **kw)

    train.main(args(episodes=1))
    path = tmp_path / "old" / "checkpoint.pt"
    state, meta = load_checkpoint(path, {})
    for later in ("target_entropy_start", "target_entropy_updates", "actor_delay"):
        del meta["run"]["config"][later]
    meta["content_version"] = 1  # as the code before content versions wrote it (skyfed.migrations)
    save_checkpoint(path, state, meta)
    assert train.main(args(episodes=2, resume=True))["rows"][-1]["episode"] == 2
    # A recorded value other than the new field's default is still a different run.
    state, meta = load_checkpoint(path, {})
    meta["run"]["config"]["actor_delay"] = 7
    save_checkpoint(path, state, meta)
    with pytest.raises(SystemExit):
        train.main(args(episodes=3, resume=True))
    # The one differing field, both values, on one line (not the two whole configs).
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("error: checkpoint ") and err.endswith("was made with --sac.actor-delay 7, this run has 0")


def test_every_float_hyperparameter_of_every_algorithm_is_refused_when_not_finite():
    # Walks every registered algorithm's fields, so that a new float field cannot skip the check.
    import re

    from learning import registry

    walked = 0
    for algo, entry in registry.ALGORITHMS.items():
        if entry.config_type is None:
            continue
        for name in registry.float_fields(entry.make_default()):
            for bad in (float("nan"), float("inf"), float("-inf")):
                config = entry.make_default()
                setattr(config, name, bad)  # past the dataclass's own checks: train.py's check alone
                flag = f"--{algo}.{name.replace('_', '-')}"
                with pytest.raises(ValueError, match=f"^{re.escape(flag)} must be a finite number, got "):
                    registry.check_finite(config, f"--{algo}.")
                walked += 1
    assert walked >= 3 * 30


@pytest.mark.parametrize("algo, flag, bad", [("sac", "--sac.target-entropy", "nan"), ("sac", "--sac.actor-lr", "inf"),
                                             ("shdrln", "--shdrln.target-entropy", "inf"),
                                             ("d3qn", "--d3qn.lr", "inf"), ("ppo", "--ppo.ent-coef", "inf")])
def test_a_non_finite_hyperparameter_exits_2_naming_its_flag_before_the_run_folder_exists(tmp_path, capsys, algo,
                                                                                         flag, bad):
    from skyfed import cli
    run_dir = tmp_path / "run"
    with pytest.raises(SystemExit) as e:
        train.main(cli.parse(train.args_for(algo), [f"--algo={algo}", f"--run-dir={run_dir}", "--n-uavs=2", flag, bad]))
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and flag in err, err
    assert not run_dir.exists()


def test_a_resume_whose_tensors_do_not_fit_fails_in_one_line_and_touches_nothing(tmp_path, capsys):
    import dataclasses

    from learning.sac import SacConfig

    args = _args(tmp_path / "r", algo="sac", sac=SacConfig(**TINY_SAC), episodes=2)
    train.main(args)
    path = tmp_path / "r" / "checkpoint.pt"
    state, meta = load_checkpoint(path, {})
    actor = state["agent"]["learner"]["actor"]
    key = sorted(actor)[0]
    actor[key] = torch.zeros(actor[key].shape[0], actor[key].shape[1] + 3, *actor[key].shape[2:])
    save_checkpoint(path, state, meta)
    before = {p.name: p.read_bytes() for p in (tmp_path / "r").iterdir() if p.is_file()}
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        train.main(dataclasses.replace(args, episodes=3, resume=True))
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"error: --resume: checkpoint {path} does not fit this run's agent"), err
    assert "Traceback" not in "\n".join(err)
    assert {p.name: p.read_bytes() for p in (tmp_path / "r").iterdir() if p.is_file()} == before


@pytest.mark.parametrize("algo, flags, message", [
    ("ppo", ["--ppo.n-steps=7", "--horizon=10"], r"--ppo.n-steps 7 does not divide --horizon 10"),
    ("sac", ["--sac.buffer-size=1000000000000"], r"--sac.buffer-size 1000000000000: 2 replay ring\(s\) of "
     r"1000000000000 entries need about [0-9.e+]+ GiB, more than 80% of this machine's"),
])
def test_values_valid_alone_but_not_together_are_refused_before_the_run_folder_exists(tmp_path, capsys, algo,
                                                                                     flags, message):
    import re

    from skyfed import cli
    run_dir = tmp_path / "run"
    with pytest.raises(SystemExit) as e:
        train.main(cli.parse(train.args_for(algo), [f"--algo={algo}", f"--run-dir={run_dir}", "--n-uavs=2", *flags]))
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and re.search(message, err), err
    assert not run_dir.exists()


def test_a_windy_run_records_its_wind_and_resumes_only_in_that_wind(tmp_path, capsys):
    windy = WindConfig(speed=5.0, direction=45.0, turbulence=0.5)
    train.main(_args(tmp_path / "r", episodes=1, wind=windy))
    config = json.loads((tmp_path / "r" / "config.json").read_text())
    assert config["args"]["wind"] == {"speed": 5.0, "direction": 45.0, "turbulence": 0.5, "shear": 0.0}
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        train.main(_args(tmp_path / "r", episodes=2, resume=True, wind=WindConfig(speed=5.0, direction=90.0,
                                                                                   turbulence=0.5)))
    assert e.value.code == 2 and "--wind.direction 45.0, this run has 90.0" in capsys.readouterr().err
    train.main(_args(tmp_path / "r", episodes=2, resume=True, wind=windy))
    assert len(_rows(tmp_path / "r" / "metrics.csv")) == 2


def test_random_wind_draws_each_episodes_wind_from_the_seed_and_resumes_exactly(tmp_path):
    kw = dict(random_wind=(2.0, 10.0), wind=WindConfig(turbulence=0.5), horizon=6)
    winds = [train.episode_wind(_args(tmp_path / "x", **kw), ep) for ep in range(4)]
    assert len({w.speed for w in winds}) == 4 and all(2.0 <= w.speed <= 10.0 for w in winds)
    assert all(0.0 <= w.direction < 360.0 and w.turbulence == 0.5 for w in winds)
    assert winds == [train.episode_wind(_args(tmp_path / "y", **kw), ep) for ep in range(4)]
    train.main(_args(tmp_path / "straight", episodes=3, **kw))
    train.main(_args(tmp_path / "cut", episodes=1, **kw))
    train.main(_args(tmp_path / "cut", episodes=3, resume=True, **kw))
    assert _comparable(tmp_path / "cut" / "metrics.csv") == _comparable(tmp_path / "straight" / "metrics.csv")
    still = _args(tmp_path / "still", episodes=3, horizon=6)
    train.main(still)
    assert _comparable(tmp_path / "still" / "metrics.csv") != _comparable(tmp_path / "straight" / "metrics.csv")


def test_still_air_share_calms_some_episodes_and_leaves_the_others_winds_as_drawn(tmp_path, capsys):
    kw = dict(random_wind=(2.0, 10.0), wind=WindConfig(turbulence=0.5, shear=0.01), horizon=6)
    windy = [train.episode_wind(_args(tmp_path / "x", **kw), ep) for ep in range(40)]
    mixed = [train.episode_wind(_args(tmp_path / "y", still_air_share=0.5, **kw), ep) for ep in range(40)]
    calm = [ep for ep, w in enumerate(mixed) if w.still]
    # A binomial(40, 0.5) draw outside 8..32 has odds below 1e-4; the draw is seeded, so this never flickers.
    assert 8 <= len(calm) <= 32
    assert all(mixed[ep] == windy[ep] for ep in range(40) if ep not in calm)
    assert all(mixed[ep] == WindConfig(turbulence=0.5) for ep in calm)      # no mean wind, no shear
    # Without a share every episode's wind is the first two draws of its stream, as before the flag: the
    # winds of the runs made then.
    for ep, w in enumerate(windy):
        rng = np.random.default_rng(np.random.SeedSequence([5, ep, 3]))
        speed, direction = rng.uniform(2.0, 10.0), rng.uniform(0.0, 360.0)
        assert (w.speed, w.direction, w.turbulence, w.shear) == (speed, direction, 0.5, 0.01)
    with pytest.raises(SystemExit) as e:
        train.main(_args(tmp_path / "r", episodes=1, horizon=6, still_air_share=0.3))
    assert e.value.code == 2 and "--still-air-share 0.3" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        train.main(_args(tmp_path / "r", episodes=1, still_air_share=1.5, **kw))
    assert e.value.code == 2 and "--still-air-share" in capsys.readouterr().err
    train.main(_args(tmp_path / "calm", episodes=1, still_air_share=0.5, **kw))
    with pytest.raises(SystemExit) as e:
        train.main(_args(tmp_path / "calm", episodes=2, resume=True, **kw))
    assert e.value.code == 2 and "--still-air-share" in capsys.readouterr().err


def test_a_fleet_that_observes_the_wind_resumes_exports_and_evaluates_in_its_own_observation(tmp_path, capsys):
    from skyfed.wiring import evaluation as evaluate
    from skyfed.wiring import export

    kw = dict(episodes=1, horizon=6, wind=WindConfig(speed=7.0, direction=30.0), observe_wind=True)
    train.main(_flat_args(tmp_path / "r", "sac", **kw))
    config = json.loads((tmp_path / "r" / "config.json").read_text())
    assert config["args"]["observe_wind"] is True and "--observe-wind" in config["command"]
    _, meta = load_checkpoint(tmp_path / "r" / "checkpoint.pt", {})
    assert [part[0] for part in meta["layout"]][-1] == "wind" and meta["obs_dim"] == 131
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        train.main(_flat_args(tmp_path / "r", "sac", **{**kw, "episodes": 2, "resume": True, "observe_wind": False}))
    assert e.value.code == 2 and "--observe-wind" in capsys.readouterr().err
    train.main(_flat_args(tmp_path / "r", "sac", **{**kw, "episodes": 2, "resume": True}))
    export.main(export.Args(checkpoint=tmp_path / "r", out=tmp_path / "model"))
    # The baselines fly the paper's state, the fleet its own, over the same cities, users and wind.
    base = dict(n_uavs=2, horizon=6, episodes=1, seed=4, wind=WindConfig(speed=7.0, direction=30.0))
    both = evaluate.main(evaluate.Args(policy=["manual", str(tmp_path / "model")], out=tmp_path / "ev", **base))
    alone = evaluate.main(evaluate.Args(policy=["manual"], out=tmp_path / "ev1", **base))
    assert both["manual"] == alone["manual"] and both[str(tmp_path / "model")]["eta"][0] > 0


def test_a_fleet_of_four_uavs_over_one_area_resumes_exactly_and_evaluates_at_other_layouts(tmp_path, capsys):
    from skyfed.wiring import evaluation as evaluate

    kw = dict(n_uavs=4, uavs_per_area=4, ues_per_area=30, horizon=6, sharing="shared-outcome")
    train.main(_flat_args(tmp_path / "straight", "sac", episodes=3, **kw))
    train.main(_flat_args(tmp_path / "cut", "sac", episodes=1, **kw))
    train.main(_flat_args(tmp_path / "cut", "sac", episodes=3, resume=True, **kw))
    assert _comparable(tmp_path / "cut" / "metrics.csv") == _comparable(tmp_path / "straight" / "metrics.csv")
    config = json.loads((tmp_path / "straight" / "config.json").read_text())
    assert config["args"]["uavs_per_area"] == 4 and config["args"]["ues_per_area"] == 30
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        train.main(_flat_args(tmp_path / "cut", "sac", episodes=4, resume=True, **{**kw, "uavs_per_area": 2}))
    assert e.value.code == 2 and "--uavs-per-area 4, this run has 2" in capsys.readouterr().err
    # It read three teammates: at two UAVs per area it flies with the third row padded.
    for k in (1, 2, 4):
        out = evaluate.main(evaluate.Args(policy=["manual", str(tmp_path / "straight")], n_uavs=4, uavs_per_area=k,
                                          ues_per_area=30, horizon=6, episodes=1, out=tmp_path / f"ev{k}"))
        assert ("uav" in out["manual"]["violations_by_cause"]) == (k > 1)


def test_a_fleet_trained_one_uav_per_area_flies_a_shared_area_blind_to_its_teammates(tmp_path):
    from skyfed.wiring import evaluation as evaluate

    run = _args(tmp_path / "run", episodes=1, n_uavs=4)
    train.main(run)
    args = evaluate.Args(policy=["manual", str(run.run_dir)], n_uavs=4, uavs_per_area=2, horizon=6, episodes=1,
                         out=tmp_path / "ev")
    out = evaluate.main(args)
    assert set(out[str(run.run_dir)]["violations_by_cause"]) == {"area", "building", "envelope", "wind", "uav"}
