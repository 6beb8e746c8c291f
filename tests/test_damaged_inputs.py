"""Mismatched and damaged inputs are refused the same way by every CLI: one ``error:`` line naming the
flag and the file, exit status 2, before --out (or --run-dir) is touched.

The checkpoints here are well formed (their digest matches): what is wrong is what they say.
"""

import shutil
from pathlib import Path

import pytest
import test_train as tt

from learning.checkpoint import read_checkpoint, save_checkpoint
from mjsim.outputs import PARTIAL_PREFIX
from wiring import training as train


@pytest.fixture(scope="module")
def sac_run(tmp_path_factory) -> Path:
    """A one-episode SAC run of two UAVs (its run folder: checkpoint.pt, config.json, ...)."""
    args = tt._flat_args(tmp_path_factory.mktemp("sac") / "run", "sac", episodes=1)
    train.main(args)
    return args.run_dir


def rewritten(run: Path, dest: Path, **meta_changes) -> Path:
    """A copy of ``run`` whose checkpoint's meta has ``meta_changes`` (``config__x`` edits config's x),
    saved afresh: a file whose digest matches."""
    shutil.copytree(run, dest)
    state, meta = read_checkpoint(dest / "checkpoint.pt")
    for key, value in meta_changes.items():
        if key.startswith("config__"):
            meta["config"][key[len("config__"):]] = value
        else:
            meta[key] = value
    save_checkpoint(dest / "checkpoint.pt", state, meta)
    return dest


def one_line(capsys, call) -> str:
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        call()
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.startswith("error: ") and err.count("\n") == 1, err
    return err


def no_partials(root: Path) -> bool:
    return not any(p.name.startswith(PARTIAL_PREFIX) for p in root.rglob("*"))


def evaluate_with(policy: str, out: Path, n_uavs: int = 2):
    from wiring import evaluation as evaluate

    return lambda: evaluate.main(evaluate.Args(policy=[policy], n_uavs=n_uavs, horizon=3, episodes=1, out=out))


def render_with(policy: str, out: Path, n_uavs: int = 2):
    from wiring import rendering as render_rollout

    return lambda: render_rollout.main(render_rollout.Args(policy=policy, backend="kinematic", slots=2, width=32,
                                                           height=24, n_uavs=n_uavs, out=out))


def export_with(policy: str, out: Path):
    from wiring import export as export_policy

    return lambda: export_policy.main(export_policy.Args(checkpoint=Path(policy), out=out))


CLIS = {"evaluate": evaluate_with, "render_rollout": render_with, "export_policy": export_with}


def test_render_rollout_refuses_a_checkpoint_of_another_fleet_size_as_evaluate_does(tmp_path, capsys, sac_run):
    ckpt = str(sac_run / "checkpoint.pt")
    for name, cli in (("render", render_with), ("evaluate", evaluate_with)):
        out = tmp_path / name
        err = one_line(capsys, cli(ckpt, out, n_uavs=3))
        assert f"--policy {ckpt}" in err and "n_agents=2, this run needs n_agents=3" in err
        assert not out.exists()


MALFORMED = {
    "a learning rate that is a word": dict(config__actor_lr="fast"),
    "hidden widths that are a word": dict(config__hidden="wide"),
    "a hidden width of zero": dict(config__hidden=[0, 8]),
    "a field SAC does not have": dict(config__momentum=0.9),
    "a config that is a list": dict(config=[1, 2]),
    "an episode that is a word": dict(episode="three"),
    "a seed that is negative": dict(seed=-4),
    "versions that are a string": dict(versions="latest"),
}
WORDS = {"a learning rate that is a word": "'actor_lr' is 'fast', expected a number",
         "hidden widths that are a word": "'hidden' is 'wide', expected a list of integers",
         "a hidden width of zero": "hidden must hold positive widths",
         "a field SAC does not have": "no field(s) momentum",
         "a config that is a list": "meta 'config' is [1, 2], expected a JSON object",
         "an episode that is a word": "meta 'episode' is \"three\", expected an integer >= 0",
         "a seed that is negative": "meta 'seed' is -4, expected an integer >= 0",
         "versions that are a string": "meta 'versions' is \"latest\", expected a JSON object"}


@pytest.mark.parametrize("cli", sorted(CLIS))
@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_a_checkpoint_with_a_malformed_meta_or_config_is_refused_before_any_work(tmp_path, capsys, sac_run,
                                                                                 cli, case):
    run = rewritten(sac_run, tmp_path / "run", **MALFORMED[case])
    out = tmp_path / "out"
    err = one_line(capsys, CLIS[cli](str(run / "checkpoint.pt"), out))
    assert "checkpoint.pt" in err and "malformed" in err and WORDS[case] in err
    assert not out.exists() and no_partials(tmp_path)


def test_train_resume_refuses_a_checkpoint_with_a_malformed_meta(tmp_path, capsys, sac_run):
    run = rewritten(sac_run, tmp_path / "run", episode="three")
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    args = tt._flat_args(run, "sac", episodes=2, resume=True)
    err = one_line(capsys, lambda: train.main(args))
    assert "checkpoint.pt" in err and "meta 'episode' is \"three\"" in err
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before


@pytest.mark.parametrize("damage", [b"{\"seed\": 5, ", b"\xff\xfe not text", b""])
def test_export_refuses_a_run_whose_config_json_is_damaged(tmp_path, capsys, sac_run, damage):
    run = tmp_path / "run"
    shutil.copytree(sac_run, run)
    (run / "config.json").write_bytes(damage)
    out = tmp_path / "model"
    err = one_line(capsys, export_with(str(run), out))
    assert "config.json cannot be read" in err and str(run / "checkpoint.pt") in err
    assert not out.exists() and no_partials(tmp_path)
