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

import evaluate
import fly
import pytest
import render_rollout

from mjsim.outputs import MANIFEST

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
    (evaluate, ["per_uav.csv", "per_uav.png", "summary.json", "table.csv"]),
    (fly, ["summary.json"]),
    (render_rollout, ["render.json", "rollout.mp4"]),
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
