"""Atomic output files, strict JSON and run folders (mjsim.outputs)."""

import errno
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mjsim import outputs
from mjsim.outputs import MANIFEST, OutputError, atomic_path, prepare_out, write_csv, write_json, write_text

ROOT = Path(__file__).resolve().parent.parent


def strict_loads(text: str):
    """json.loads that refuses the NaN / Infinity tokens Python's json would accept."""
    def refuse(token):
        raise ValueError(f"non-standard JSON token {token}")
    return json.loads(text, parse_constant=refuse)


def listing(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


# ------------------------------------------------------------------ atomic files
def test_write_replaces_the_whole_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "summary.json"
    write_text(target, "old")
    write_text(target, "new and longer")
    assert target.read_text() == "new and longer"
    assert listing(tmp_path) == ["summary.json"]


def test_a_crash_mid_write_keeps_the_old_file(tmp_path):
    target = tmp_path / "summary.json"
    write_text(target, '{"old": 1}')
    with pytest.raises(RuntimeError, match="boom"):
        with atomic_path(target) as tmp:
            tmp.write_text('{"new": ')  # half a file
            raise RuntimeError("boom")
    assert target.read_text() == '{"old": 1}'
    assert listing(tmp_path) == ["summary.json"]


def test_the_temporary_keeps_the_suffix_so_libraries_pick_the_format(tmp_path):
    with atomic_path(tmp_path / "plot.png") as tmp:
        assert tmp.parent == tmp_path and tmp.suffix == ".png" and tmp.name.startswith(".")
        tmp.write_bytes(b"png")
    assert (tmp_path / "plot.png").read_bytes() == b"png"


def test_a_writer_that_writes_nothing_is_an_error(tmp_path):
    with pytest.raises(FileNotFoundError):
        with atomic_path(tmp_path / "video.mp4"):
            pass  # e.g. a VideoWriter that failed silently
    assert listing(tmp_path) == []


def test_kill_9_during_a_write_leaves_the_old_file_complete(tmp_path):
    target = tmp_path / "summary.json"
    # The module alone (no package import), so the child starts fast.
    child = f"""
import importlib.util, sys, time
spec = importlib.util.spec_from_file_location("outputs", {str(ROOT / "mjsim" / "outputs.py")!r})
outputs = importlib.util.module_from_spec(spec); spec.loader.exec_module(outputs)
outputs.write_json({str(target)!r}, {{"old": list(range(1000))}})
with outputs.atomic_path({str(target)!r}) as tmp, open(tmp, "w") as f:
    f.write('{{"new": [1, 2'); f.flush()
    print("ready", flush=True)
    time.sleep(60)
"""
    proc = subprocess.Popen([sys.executable, "-c", child], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    assert strict_loads(target.read_text()) == {"old": list(range(1000))}
    others = [n for n in listing(tmp_path) if n != "summary.json"]
    assert len(others) == 1 and others[0].startswith(".summary.") and others[0].endswith(".tmp.json")


# ------------------------------------------------------------------ strict JSON
def test_undefined_metrics_become_null_and_the_file_is_strict_json(tmp_path):
    obj = {"eta": float("nan"), "w": [1.5, float("inf"), -np.inf], "n": np.int64(3),
           "per_uav": np.array([0.5, np.nan], np.float32), "ok": np.float64(2.25), "pair": (1, None)}
    text = write_json(tmp_path / "s.json", obj).read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert strict_loads(text) == {"eta": None, "w": [1.5, None, None], "n": 3, "per_uav": [0.5, None],
                                  "ok": 2.25, "pair": [1, None]}


def test_undefined_values_can_be_refused_with_their_key(tmp_path):
    with pytest.raises(ValueError, match=r"\$\.a\.b\[1\] is nan"):
        write_json(tmp_path / "s.json", {"a": {"b": [1.0, float("nan")]}}, undefined="error")
    assert listing(tmp_path) == []
    assert outputs.dumps_json({"a": 1.0}, undefined="error") == '{\n  "a": 1.0\n}'


def test_csv_round_trip(tmp_path):
    import csv

    path = write_csv(tmp_path / "t.csv", ["policy", "eta"], [["random", "1.25"], ["manual", ""]])
    with open(path, newline="") as f:
        assert list(csv.reader(f)) == [["policy", "eta"], ["random", "1.25"], ["manual", ""]]


# ---------------------------------------------------------------- --out probing
def test_prepare_creates_the_folder_and_removes_its_probe(tmp_path):
    run = prepare_out(tmp_path / "a" / "b", names=["summary.json"])
    assert (tmp_path / "a" / "b").is_dir() and listing(tmp_path / "a" / "b") == []
    run.write_json("summary.json", {"x": 1})
    run.finish()
    assert listing(tmp_path / "a" / "b") == [MANIFEST, "summary.json"]


def test_an_out_that_is_a_file_fails_naming_the_flag(tmp_path):
    f = tmp_path / "file.txt"
    f.write_text("keep")
    with pytest.raises(OutputError, match=r"^--out .*file\.txt exists and is not a folder$"):
        prepare_out(f)
    with pytest.raises(OutputError, match=r"^--out .*file\.txt/sub: cannot create the folder: Not a directory"):
        prepare_out(f / "sub")
    assert f.read_text() == "keep"


def _refuse_writes_under(monkeypatch, folder: Path, err: int):
    """Root ignores chmod, so an unwritable folder is simulated at the system call."""
    real_open = os.open

    def fake_open(path, flags, *args, **kwargs):
        if Path(path).parent == folder and flags & os.O_CREAT:
            raise OSError(err, os.strerror(err), str(path))
        return real_open(path, flags, *args, **kwargs)
    monkeypatch.setattr(os, "open", fake_open)


def test_a_read_only_out_fails_before_any_work(tmp_path, monkeypatch):
    _refuse_writes_under(monkeypatch, tmp_path, errno.EACCES)
    with pytest.raises(OutputError, match=r"^--out .* is not writable: Permission denied$"):
        prepare_out(tmp_path)


def test_a_full_disk_fails_before_any_work(tmp_path, monkeypatch):
    def full(fd, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    monkeypatch.setattr(os, "write", full)
    with pytest.raises(OutputError, match="is not writable: No space left on device"):
        prepare_out(tmp_path, flag="--dir")
    monkeypatch.undo()
    assert listing(tmp_path) == []  # the probe is removed even when its write failed


# --------------------------------------------------------- earlier runs, --overwrite
def finished_run(out: Path, files: dict[str, str], overwrite=False, names=("a.json", "b.csv", "c.png")):
    run = prepare_out(out, overwrite, names, script="test")
    for name, text in files.items():
        run.write_text(name, text)
    return run.finish()


def test_an_earlier_run_is_refused_without_overwrite(tmp_path):
    finished_run(tmp_path, {"a.json": "1", "b.csv": "1"})
    with pytest.raises(OutputError, match=r"holds an earlier run's files \(manifest\.json, a\.json, b\.csv\); "
                                          r"pass --overwrite"):
        prepare_out(tmp_path, names=["a.json", "b.csv", "c.png"])
    assert (tmp_path / "a.json").read_text() == "1"


def test_overwrite_replaces_the_earlier_run_and_removes_its_other_files(tmp_path):
    finished_run(tmp_path, {"a.json": "1", "b.csv": "1", "c.png": "1"})
    paths = finished_run(tmp_path, {"a.json": "2"}, overwrite=True)
    assert paths == [tmp_path / "a.json", tmp_path / MANIFEST]
    assert listing(tmp_path) == ["a.json", MANIFEST]  # b.csv and c.png of the earlier run are gone
    assert (tmp_path / "a.json").read_text() == "2"
    manifest = strict_loads((tmp_path / MANIFEST).read_text())
    assert manifest["files"] == ["a.json"] and manifest["script"] == "test"


def test_a_run_killed_before_finishing_leaves_the_earlier_run_untouched(tmp_path):
    finished_run(tmp_path, {"a.json": "1", "b.csv": "1"})
    before = {n: (tmp_path / n).read_text() for n in listing(tmp_path)}
    run = prepare_out(tmp_path, True, ["a.json", "b.csv", "c.png"])
    run.write_text("a.json", "partial")  # ... and the process dies here
    top = {n: (tmp_path / n).read_text() for n in listing(tmp_path) if not n.startswith(".")}
    assert top == before
    # The next run sees the unfinished one and needs --overwrite, which clears it.
    with pytest.raises(OutputError, match=r"\.partial-"):
        prepare_out(tmp_path, names=["a.json"])
    finished_run(tmp_path, {"b.csv": "3"}, overwrite=True)
    assert listing(tmp_path) == ["b.csv", MANIFEST]


def test_a_crash_while_finishing_leaves_no_manifest_beside_a_mix(tmp_path, monkeypatch):
    finished_run(tmp_path, {"a.json": "1", "b.csv": "1"})
    run = prepare_out(tmp_path, True, ["a.json", "b.csv", "c.png"])
    run.write_text("a.json", "2")
    run.write_text("b.csv", "2")
    real_replace, calls = os.replace, []

    def dies_on_second(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise KeyboardInterrupt
        real_replace(src, dst)
    monkeypatch.setattr(os, "replace", dies_on_second)
    with pytest.raises(KeyboardInterrupt):
        run.finish()
    assert not (tmp_path / MANIFEST).exists()  # the folder claims no complete run


def test_files_not_from_a_run_are_kept(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    finished_run(tmp_path, {"a.json": "1"})
    finished_run(tmp_path, {"b.csv": "2"}, overwrite=True)
    assert listing(tmp_path) == ["b.csv", MANIFEST, "notes.txt"]
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_a_run_from_before_manifests_is_recognised_by_its_file_names(tmp_path):
    (tmp_path / "c.png").write_text("old plot")
    with pytest.raises(OutputError, match=r"\(c\.png\)"):
        prepare_out(tmp_path, names=["a.json", "c.png"])
    finished_run(tmp_path, {"a.json": "1"}, overwrite=True)
    assert listing(tmp_path) == ["a.json", MANIFEST]


def test_a_run_that_writes_nothing_leaves_nothing(tmp_path):
    prepare_out(tmp_path / "out", names=["a.json"])  # e.g. the work raised before writing
    prepare_out(tmp_path / "out", names=["a.json"])
    assert listing(tmp_path / "out") == []


def test_outputs_must_be_declared_and_written(tmp_path):
    run = prepare_out(tmp_path, names=["a.json", "b.csv"])
    with pytest.raises(ValueError, match="not one of this run's outputs"):
        run.path("other.txt")
    with pytest.raises(ValueError, match="plain file name"):
        prepare_out(tmp_path, names=["../escape.json"])
    run.path("b.csv")  # handed to a writer that never wrote it
    with pytest.raises(RuntimeError, match="never written"):
        run.finish()
    assert not (tmp_path / MANIFEST).exists()


def test_csv_cell_exact_or_to_significant_digits_and_empty_when_undefined():
    from mjsim.outputs import csv_cell

    assert [csv_cell(v) for v in (None, "a", 0.1 + 0.2, 3, float("nan"), float("inf"), True)] == \
        ["", "a", "0.30000000000000004", "3", "", "", "True"]
    assert [csv_cell(v, 6) for v in (None, "a", 0.1 + 0.2, 1234567, float("nan"), -float("inf"))] == \
        ["", "a", "0.3", "1.23457e+06", "", ""]


def test_seed_of_is_seedsequence_words_and_differs_between_episodes():
    import numpy as np

    from learning.loop import seed_of

    assert seed_of(5, 2) == int(np.random.SeedSequence([5, 2]).generate_state(1, np.uint64)[0] >> 1)
    assert len({seed_of(5, e) for e in range(50)} | {seed_of(5, 1, 2, e) for e in range(50)}) == 100
    assert all(0 <= seed_of(9, e) < 2**63 for e in range(20))
