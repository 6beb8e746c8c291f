"""The CLIs check every argument and --out before any work, and never mix two runs' files.

Each bad argument exits with status 2 and one ``error: --flag ...`` line on
stderr, and writes nothing; a second run into the same --out is refused
without --overwrite and replaces the first with it. Tiny settings throughout
(one or two UAVs, a few slots, the kinematic backend).
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mjsim.outputs import MANIFEST
from skyfed.commands import fly
from skyfed.wiring import evaluation as evaluate
from skyfed.wiring import rendering as render_rollout

ROOT = Path(__file__).resolve().parent.parent
TINY = {
    evaluate: dict(policy=["random"], backend="kinematic", episodes=1, horizon=3, n_uavs=1),
    fly: dict(n_uavs=1, slots=2),
    render_rollout: dict(policy="random", backend="kinematic", slots=2, width=32, height=24, n_uavs=2),
}
NAN = float("nan")
BAD = [
    (evaluate, dict(policy=[]), "--policy needs at least one name"),
    (evaluate, dict(policy=["random", "random"]), "--policy names each entry once; repeated: random"),
    (evaluate, dict(policy=["random", "sac"]), "unknown --policy 'sac'; valid: random, manual"),
    (evaluate, dict(n_uavs=0), "--n-uavs must be an integer in [1, inf], got 0"),
    (evaluate, dict(seed=-1), "--seed must be an integer in [0, inf], got -1"),
    (evaluate, dict(episodes=0), "--episodes"),
    (evaluate, dict(horizon=0), "--horizon"),
    (evaluate, dict(backend="gpu"), "unknown --backend 'gpu'; valid: mujoco, kinematic"),
    (evaluate, dict(power_model="exact"), "unknown --power-model 'exact'"),
    (evaluate, dict(backend="mujoco", power_model="paper"), "--power-model paper applies to the kinematic"),
    (fly, dict(slots=0), "--slots must be an integer in [1, inf], got 0"),
    (fly, dict(n_uavs=0), "--n-uavs"),
    (fly, dict(seed=-1), "--seed"),
    (render_rollout, dict(width=63, height=47), "--width must be an even number of pixels in [2, 4096]"),
    (render_rollout, dict(height=47), "--height must be an even number"),
    (render_rollout, dict(width=0), "--width must be an integer number of pixels in [1, 4096]"),
    (render_rollout, dict(height=10**6), "--height"),
    (render_rollout, dict(fps=NAN), "--fps must be a finite number"),
    (render_rollout, dict(fps=1e9), "--fps must lie in (0, 240]"),
    (render_rollout, dict(fps=0.0), "--fps must lie in (0, 240]"),
    (render_rollout, dict(still=999), "--still must be an integer in [1, 2], got 999"),
    (render_rollout, dict(still=0), "--still"),
    (render_rollout, dict(uav=2), "--uav must be an integer in [0, 1], got 2"),
    (render_rollout, dict(uav=-1), "--uav"),
    (render_rollout, dict(slots=0), "--slots must be an integer in [1, 150]"),
    (render_rollout, dict(slots=151), "--slots"),
    (render_rollout, dict(camera="side"), "unknown --camera 'side'; valid: chase, top"),
    (render_rollout, dict(policy="sac"), "unknown --policy 'sac'; valid: random, manual"),
    (render_rollout, dict(backend="gpu"), "--backend"),
    (render_rollout, dict(n_uavs=0), "--n-uavs"),
    (render_rollout, dict(seed=-1), "--seed"),
]


def run_main(module, out: Path, **change):
    kwargs = dict(TINY[module], out=out)
    kwargs.update(change)
    return module.main(module.Args(**kwargs))


def usage_error(capsys, module, out, **change) -> str:
    """Run ``module`` expecting a usage error; returns its one stderr line."""
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        run_main(module, out, **change)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.endswith("\n") and err.count("\n") == 1, err
    return err


@pytest.mark.parametrize("module, change, message", BAD,
                         ids=[f"{m.__name__}-{'-'.join(c)}" for m, c, _ in BAD])
def test_bad_argument_exits_2_naming_the_flag_and_writes_nothing(tmp_path, capsys, module, change, message):
    out = tmp_path / "out"
    err = usage_error(capsys, module, out, **change)
    assert message in err
    assert not out.exists()


@pytest.mark.parametrize("module", list(TINY), ids=lambda m: m.__name__)
def test_an_out_that_is_a_file_or_under_one_fails_before_work(tmp_path, capsys, module):
    f = tmp_path / "taken"
    f.write_text("keep")
    assert "--out" in usage_error(capsys, module, f) and "not a folder" in usage_error(capsys, module, f)
    assert "cannot create the folder" in usage_error(capsys, module, f / "sub")
    assert f.read_text() == "keep"


def read_all(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(out.iterdir())}


@pytest.mark.parametrize("module, files", [
    (evaluate, ["per_uav.csv", "per_uav.png", "provenance.json", "summary.json", "table.csv"]),
    (fly, ["provenance.json", "summary.json"]),
    (render_rollout, ["provenance.json", "render.json", "rollout.mp4"]),
], ids=lambda x: getattr(x, "__name__", ""))
def test_a_second_run_needs_overwrite(tmp_path, capsys, module, files):
    out = tmp_path / "out"
    run_main(module, out)
    assert sorted(os.listdir(out)) == sorted(files + [MANIFEST])
    assert json.loads((out / MANIFEST).read_text())["files"] == files
    first = read_all(out)
    err = usage_error(capsys, module, out)
    assert "--out" in err and "earlier run" in err and "--overwrite" in err
    assert read_all(out) == first
    run_main(module, out, overwrite=True)
    assert sorted(os.listdir(out)) == sorted(files + [MANIFEST])


@pytest.mark.parametrize("module, script", [(evaluate, "evaluate.py"), (fly, "fly.py")], ids=["evaluate", "fly"])
def test_every_output_folder_records_its_provenance(tmp_path, module, script):
    """How the files were made, in the folder beside them: the command that repeats the run, the process's
    arguments, the seed, the commit, the versions, the machine and the wall time."""
    out = tmp_path / "out"
    run_main(module, out)
    record = json.loads((out / "provenance.json").read_text())
    assert {"command", "argv", "commit", "versions", "machine", "started", "wall_seconds"} <= set(record)
    assert record["command"].startswith(f"python scripts/{script} ") and f"--out {out}" in record["command"]
    assert record["wall_seconds"] >= 0 and record["machine"]["cores"] >= 1 and "numpy" in record["versions"]
    if hasattr(module.Args(), "seed"):
        assert record["seed"] == dict(TINY[module]).get("seed", module.Args().seed)


def test_evaluate_summary_is_strict_json(tmp_path):
    def refuse(token):
        raise ValueError(token)
    summary = run_main(evaluate, tmp_path, policy=["random", "manual"])
    written = json.loads((tmp_path / "summary.json").read_text(), parse_constant=refuse)
    assert list(written) == ["random", "manual"]
    assert written["random"]["eta"] == pytest.approx(summary["random"]["eta"])
    table = (tmp_path / "table.csv").read_text().splitlines()
    assert table[0].startswith("policy,eta_mean") and [r.split(",")[0] for r in table[1:]] == ["random", "manual"]


def test_fly_summary_is_finite_json(tmp_path):
    summary = run_main(fly, tmp_path)
    written = json.loads((tmp_path / "summary.json").read_text())
    assert set(written) == {"mujoco", "kinematic"} == set(summary)
    assert all(v["slots"] == 2 and v["energy_kj_mean"] > 0 for v in written.values())


def test_tyro_parsed_empty_policy_list_is_a_usage_error(tmp_path):
    """The issue's case, through the real command line: ``--policy`` with no names."""
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "evaluate.py"), "--policy", "--out", str(out)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].startswith("error: --policy needs at least one name")
    assert not out.exists()


# ------------------------------------------------ the command line: one line per error
def parse_error(capsys, kind, argv) -> str:
    """``cli.parse(kind, argv)`` expecting a usage error; returns its one stderr line."""
    from skyfed import cli
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        cli.parse(kind, argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.startswith("error: ") and err.count("\n") == 1, err
    return err


def _train():
    from skyfed.wiring import training as train

    return train.Args


def _pretrain():
    from skyfed.wiring import skills as pretrain_skills

    return pretrain_skills.Args


def _export():
    from skyfed.wiring import export as export_policy

    return export_policy.Args


PARSE_ERRORS = [
    (_train, ["--n-uavs", "2.5"], "--n-uavs must be an integer, got '2.5'"),
    (_train, ["--tau", "abc"], "--tau must be a number, got 'abc'"),
    (_train, ["--bogus", "1"], "unknown flag --bogus (with 1)"),
    (_train, ["--n-uavs"], "--n-uavs needs a value"),
    (_train, ["--resume", "3"], "unexpected argument 3"),
    (_train, ["--sac.actor-lr", "-1"], "--sac.actor-lr must be positive, got -1"),
    (_train, ["--shdrln.critic_lr=0"], "--shdrln.critic_lr must be positive, got 0"),
    (_train, ["--sac.gamma", "2"], "--sac.gamma must be in [0, 1], got 2"),
    (_train, ["--sac.tau", "0"], "--sac.tau must be in (0, 1], got 0"),
    (_train, ["--sac.hidden", "0", "64"], "--sac.hidden must hold positive widths, one layer at least; got (0, 64)"),
    (_train, ["--sac.hidden"], "--sac.hidden must hold positive widths, one layer at least; got ()"),
    (_train, ["--sac.hidden", "a", "b"], "--sac.hidden must be of the type --help shows"),
    (_train, ["--d3qn.lr", "0"], "--d3qn.lr must be positive, got 0"),
    (_train, ["--d3qn.eps-end", "0.9", "--d3qn.eps-start", "0.5"], "--d3qn.eps-end <= --d3qn.eps-start <= 1"),
    (_train, ["--d3qn.hidden"], "--d3qn.hidden needs at least one layer"),
    (_train, ["--reward.coverage", "-1"], "--reward.coverage must be >= 0 and finite, got -1"),
    (_pretrain, ["--sac.warmup", "0"], "--sac.warmup must be a positive integer, got 0"),
    (_pretrain, ["--sac.hidden", "8", "0"], "--sac.hidden must hold positive widths"),
    (_export, [], "missing checkpoint"),
    (lambda: evaluate.Args, ["--episodes", "x"], "--episodes must be an integer, got 'x'"),
    (lambda: evaluate.Args, ["--sample-actions", "yes"], "unexpected argument yes"),
]


@pytest.mark.parametrize("kind, argv, message", PARSE_ERRORS, ids=[" ".join(a) or "none" for _, a, _ in PARSE_ERRORS])
def test_every_parse_error_is_one_line_naming_the_flag_as_typed(capsys, kind, argv, message):
    assert message in parse_error(capsys, kind(), argv)


def test_valid_command_lines_parse_as_tyro_parses_them():
    import tyro

    from skyfed import cli
    argv = ["--algo", "sac", "--n-uavs", "3", "--sac.actor-lr", "0.01", "--sac.hidden", "16", "16",
            "--reward.coverage", "0.5", "--d3qn.eps-end", "0.1"]
    assert cli.parse(_train(), argv) == tyro.cli(_train(), args=argv)


def test_every_tyro_cli_parses_through_cli_run():
    """No command calls tyro.cli itself (its boxed errors would come back): cli.run parses and guards the run,
    for every command of ``skyfed`` (skyfed.commands.run_command) and for the scripts that are not among them."""
    sources = sorted((ROOT / "scripts").glob("*.py")) + sorted((ROOT / "skyfed").rglob("*.py"))
    direct = [p.name for p in sources if p.name != "cli.py" and "tyro.cli(" in p.read_text()]
    assert direct == []
    assert "cli.run(module.main, " in (ROOT / "skyfed" / "commands" / "__init__.py").read_text()
    # cli.parse needs tyro's (private) parse-error hook; without it the errors are boxes again.
    from tyro import _errors

    assert callable(_errors.on_parse_error)
    assert {"UnrecognizedArgs", "BadValue", "InstantiationFailure", "MissingArgs"} <= set(dir(_errors))


@pytest.mark.parametrize("script, argv, message", [
    ("train.py", ["--n-uavs", "2.5"], "--n-uavs must be an integer, got '2.5'"),
    ("train.py", ["--algo", "sac", "--sac.hidden", "0", "64"], "--sac.hidden must hold positive widths"),
    ("pretrain_skills.py", ["--sac.actor-lr", "-1"], "--sac.actor-lr must be positive, got -1"),
])
def test_a_bad_flag_on_the_real_command_line_is_one_line_and_makes_no_folder(tmp_path, script, argv, message):
    out = tmp_path / "out"
    flag = "--run-dir" if script == "train.py" else "--out"
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / script), *argv, flag, str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and message in proc.stderr, proc.stderr
    assert not out.exists()


# ------------------------------------------------------------------- flower_demo.py
FLOWER_BAD = [
    (["--rounds", "0"], "--rounds must be an integer in [1, inf], got 0"),
    (["--nodes", "0"], "--nodes must be an integer in [1, inf], got 0"),
    (["--nodes", "3", "--uavs", "2"], "--nodes must be at most --uavs (2"),
    (["--uavs", "0"], "--uavs must be an integer in [1, inf], got 0"),
    (["--M", "0"], "--M must be an integer in [1, inf], got 0"),
    (["--G", "0"], "--G must be an integer in [1, 3], got 0"),
    (["--link-success", "1.5"], "--link-success must lie in [0, 1]"),
    (["--policy-rate", "-0.1"], "--policy-rate must lie in [0, 1]"),
    (["--timeout", "-1"], "--timeout must be positive and finite, got -1.0"),
    (["--timeout", "inf"], "--timeout must be a finite number"),
    (["--round-timeout", "0"], "--round-timeout must be positive and finite, got 0.0"),
    (["--seed", "-1"], "--seed must be an integer in [0, inf], got -1"),
    (["--kill-node", "3"], "--kill-node must be an integer in [0, 2], got 3"),
    (["--kill-node", "0", "--kill-round", "3"], "--kill-round must be an integer in [1, 2], got 3"),
    (["--kill-round", "1"], "--kill-round needs --kill-node"),
    (["--rounds", "2.5"], "argument --rounds: invalid int value: '2.5'"),
    (["--bogus"], "unrecognized arguments: --bogus"),
]


@pytest.fixture
def no_deployment(monkeypatch):
    from skyfed.commands import flower_demo

    def started(*a, **k):
        raise AssertionError("a deployment was started")

    monkeypatch.setattr(flower_demo, "deploy", started)
    monkeypatch.setattr(flower_demo, "make_tls", started)
    return flower_demo


@pytest.mark.parametrize("argv, message", FLOWER_BAD, ids=[" ".join(a) for a, _ in FLOWER_BAD])
def test_flower_demo_checks_each_flag_on_its_own_before_starting_anything(tmp_path, capsys, no_deployment,
                                                                         argv, message):
    out = tmp_path / "flower"
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        no_deployment.main([*argv, "--out", str(out)])
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.startswith("error: ") and err.count("\n") == 1, err
    assert message in err
    assert not out.exists()


def test_flower_demo_refuses_an_out_that_is_a_file_or_read_only(tmp_path, capsys, no_deployment, read_only_dir):
    f = tmp_path / "taken"
    f.write_text("keep")
    for out, words in ((f, "exists and is not a folder"), (read_only_dir, "is not writable"),
                       (read_only_dir / "sub", "cannot create the folder")):
        capsys.readouterr()
        with pytest.raises(SystemExit) as e:
            no_deployment.main(["--out", str(out)])
        err = capsys.readouterr().err
        assert e.value.code == 2 and err.count("\n") == 1 and f"--out {out}" in err and words in err, err
    assert f.read_text() == "keep"


def test_progress_writes_lines_at_most_every_few_seconds_outside_a_terminal(monkeypatch):
    import io

    from skyfed import cli
    class Stream(io.StringIO):
        def __init__(self, tty):
            super().__init__()
            self.tty = tty

        def isatty(self):
            return self.tty

    clock = iter(range(0, 10_000, 1))  # each call of tqdm's clock: one more second
    monkeypatch.setattr("tqdm.std.time", lambda: float(next(clock)))
    log = Stream(False)
    monkeypatch.setattr(cli.sys, "stderr", log)
    for _ in cli.progress(range(200), desc="work"):
        pass
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue() and all(line.startswith("work:") for line in lines)
    assert 2 <= len(lines) <= 2 + 200 // cli.LOG_PROGRESS_INTERVAL  # the first, one per interval, the last
    assert lines[-1].startswith("work: 100%")
    # In a terminal the bar redraws one line in place.
    term = Stream(True)
    monkeypatch.setattr(cli.sys, "stderr", term)
    for _ in cli.progress(range(50), desc="work", file=term):
        pass
    assert "\r" in term.getvalue() and term.getvalue().count("\n") <= 1


def test_a_nested_progress_bar_leaves_no_cursor_movements_in_a_log(monkeypatch):
    """experiments.py's cells bar holds train.py's slots bar: in a log, both write plain lines."""
    import io

    from skyfed import cli
    log = io.StringIO()
    monkeypatch.setattr(cli.sys, "stderr", log)
    monkeypatch.setattr(cli, "LOG_PROGRESS_INTERVAL", 0.0)
    with cli.progress(total=2, desc="outer") as outer:
        for _ in range(2):
            for _ in cli.progress(range(3), desc="inner"):
                pass
            outer.update(1)
    text = log.getvalue()
    assert "\x1b" not in text and "\r" not in text
    lines = text.splitlines()
    assert all(line.startswith(("outer:", "inner:")) for line in lines) and any("inner: 100%" in x for x in lines)


def test_train_offers_the_chosen_algorithms_hyperparameters_only(tmp_path):
    run = [sys.executable, str(ROOT / "scripts" / "train.py")]
    env = {**os.environ, "COLUMNS": "200"}
    help_sac = subprocess.run([*run, "--algo", "sac", "--help"], capture_output=True, text=True, timeout=120,
                              env=env).stdout
    assert "--sac.actor-lr" in help_sac and "--d3qn.lr" not in help_sac and "--shdrln.actor-lr" not in help_sac
    proc = subprocess.run([*run, "--algo", "sac", "--d3qn.lr", "0.1", "--run-dir", str(tmp_path / "r")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "--d3qn.lr" in proc.stderr, proc.stderr
    assert not (tmp_path / "r").exists()


def test_a_one_algorithm_run_records_a_command_that_parses_back():
    from skyfed import cli
    from skyfed.wiring.provenance import command_line
    from skyfed.wiring.training import args_for

    kind = args_for("d3qn")
    args = cli.parse(kind, ["--algo", "d3qn", "--n-uavs", "3", "--d3qn.lr", "0.002"])
    words = command_line("train.py", args).split()[2:]
    assert "--sac.actor-lr" not in words and cli.parse(kind, words) == args
    # A run built with every algorithm's groups (the experiments' cells) records a command train.py takes.
    from skyfed.wiring.training import Args

    full = cli.parse(Args, ["--algo", "d3qn", "--n-uavs", "3", "--d3qn.lr", "0.002"])
    assert command_line("train.py", full).split()[2:] == words


@pytest.mark.parametrize("script, flags, message", [
    ("train.py", ["--first-uav=32", "--n-uavs=2"], "--first-uav 32 with --n-uavs 2: the fleet would end at j = 33, "
     r"past Table II's airframes that fly \(j = 1..31\); with --n-uavs 2 --first-uav must be in \[1, 30\]"),
    ("evaluate.py", ["--policy", "random", "--first-uav=30", "--n-uavs=3"], r"--first-uav must be in \[1, 29\]"),
    ("train.py", ["--n-uavs=40"], r"^error: --n-uavs 40: at most 31 UAVs"),
])
def test_a_fleet_past_table_iis_airframes_names_the_flags_given_and_the_valid_range(tmp_path, script, flags,
                                                                                   message):
    import re

    out = ["--run-dir" if script == "train.py" else "--out", str(tmp_path / "o")]
    r = subprocess.run([sys.executable, f"scripts/{script}", *flags, *out], capture_output=True, text=True,
                       cwd=Path(__file__).resolve().parent.parent)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert re.search(message, r.stderr.strip()), r.stderr
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("argv", [["--nodes", "1"], ["--nodes", "1", "--rounds", "1"],
                                  ["--nodes", "1", "--strategy", "fedavg"]])
def test_flower_demo_with_one_node_gets_past_its_checks_with_g_following_the_fleet(tmp_path, monkeypatch, argv):
    from skyfed.commands import flower_demo

    got = {}

    def deploy(s, spec, out, kill, timeout, isolation):
        got["settings"] = s
        raise SystemExit(0)  # the checks passed; no deployment here

    monkeypatch.setattr(flower_demo, "deploy", deploy)
    with pytest.raises(SystemExit) as e:
        flower_demo.main([*argv, "--out", str(tmp_path / "f")])
    assert e.value.code == 0
    assert got["settings"].G is None and got["settings"].group_size == 1  # G = U = 1, not the old default 2


def test_a_bad_input_met_through_the_api_ends_an_experiment_as_a_command_would(capsys):
    """Inside cli.raising a usage error is a UsageError (a ValueError); the engine turns it back into
    `error:` and exit 2, and lets any other ValueError through as the bug it is."""
    from skyfed import cli
    from skyfed.experiment import running

    with cli.raising(), pytest.raises(cli.UsageError, match="bad flag"):
        cli.fail("bad  flag")
    with pytest.raises(SystemExit) as e, running._as_command():
        raise cli.UsageError("--resume refused")
    assert e.value.code == 2 and capsys.readouterr().err.strip() == "error: --resume refused"
    with pytest.raises(ValueError, match="a bug"), running._as_command():
        raise ValueError("a bug")


def test_a_command_line_of_changed_flags_names_what_differs_from_each_default():
    from dataclasses import dataclass, field

    from skyfed.wiring.provenance import command_line

    @dataclass
    class Wind:
        speed: float = 0.0
        direction: float = 0.0

    @dataclass
    class Flags:
        name: str = "fig4"
        gusty: Wind = field(default_factory=lambda: Wind(speed=3.0))
        calm: Wind = field(default_factory=Wind)
        resume: bool = False

    line = lambda flags: command_line("x.py", flags, changed_only=True, positional=("name",))  # noqa: E731
    assert line(Flags()) == "python scripts/x.py fig4"
    # Against the outer field's default, not the nested class's: calm air where the default is a 3 m/s wind.
    assert line(Flags(gusty=Wind())) == "python scripts/x.py fig4 --gusty.speed 0.0"
    assert line(Flags(gusty=Wind(3.0, 10.0), calm=Wind(1.0), resume=True)) == \
        "python scripts/x.py fig4 --gusty.direction 10.0 --calm.speed 1.0 --resume"
