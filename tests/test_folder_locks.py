"""One process owns an output folder: a second one is refused in one line naming the folder and the
holder's pid, with real processes and the OS's own lock (no mocks), and a dead holder blocks nothing."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mjsim import outputs

ROOT = Path(__file__).resolve().parent.parent
HOLD = ("import sys, time; from mjsim import outputs; outputs.prepare_out(sys.argv[1], names=['a.json']); "
        "print('held', flush=True); time.sleep(60)")


def _holder(folder):
    p = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    assert p.stdout.readline().strip() == "held"
    return p


def test_a_second_process_is_refused_while_the_first_holds_the_folder(tmp_path):
    p = _holder(tmp_path / "out")
    try:
        with pytest.raises(outputs.OutputError, match=rf"--out {tmp_path / 'out'} is in use by another process "
                                                      rf"\(pid {p.pid}, lock"):
            outputs.prepare_out(tmp_path / "out")
    finally:
        p.kill()
        p.wait()
    # kill -9 released it: no stale lock; and the lock wrote nothing into the folder.
    outputs.prepare_out(tmp_path / "out")
    assert list((tmp_path / "out").iterdir()) == []


def test_one_process_may_take_its_own_folder_again(tmp_path):
    outputs.prepare_out(tmp_path / "x")
    outputs.prepare_out(tmp_path / "x", overwrite=True)


def _train(run_dir, seed, episodes=6):
    return subprocess.Popen([sys.executable, "scripts/train.py", "--algo=sac", "--n-uavs=2", f"--episodes={episodes}",
                             "--horizon=20", f"--seed={seed}", f"--run-dir={run_dir}", "--sac.hidden", "16"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_two_train_runs_started_together_on_one_run_dir_one_runs_one_is_refused(tmp_path):
    run_dir = tmp_path / "run"
    a, b = _train(run_dir, 0), _train(run_dir, 1)
    results = [(p.wait(timeout=300), p.communicate()) for p in (a, b)]
    codes = sorted(r[0] for r in results)
    assert codes == [0, 2], results
    loser = next(r for r in results if r[0] == 2)
    assert loser[1][1].strip().count("\n") == 0 and "is in use by another process (pid" in loser[1][1]
    winner_seed = 0 if results[0][0] == 0 else 1
    config = json.loads((run_dir / "config.json").read_text())
    assert config["seed"] == winner_seed and (run_dir / outputs.MANIFEST).is_file()


def test_resume_while_another_process_trains_is_refused(tmp_path):
    run_dir = tmp_path / "run"
    a = _train(run_dir, 0, episodes=100_000)  # still training when the resume starts; killed below
    try:
        deadline = time.time() + 120
        while not (run_dir / "config.json").is_file() and time.time() < deadline:
            time.sleep(0.2)
        r = subprocess.run([sys.executable, "scripts/train.py", "--algo=sac", "--n-uavs=2", "--episodes=6",
                            "--horizon=20", "--seed=0", f"--run-dir={run_dir}", "--resume", "--sac.hidden", "16"],
                           cwd=ROOT, capture_output=True, text=True)
        assert a.poll() is None
        assert r.returncode == 2 and "is in use by another process" in r.stderr, r.stderr
        assert (run_dir / "config.json").is_file()  # the refused resume touched nothing
    finally:
        a.send_signal(signal.SIGKILL)
        a.wait()
