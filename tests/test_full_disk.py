"""A disk that fills (or fails, or turns read-only) during a run: the run ends with one line naming the
file, exit status 1, removes its temporaries (``.partial-PID/`` folders, ``*.tmp`` files) and leaves the
earlier complete run as it was, or nothing; train.py keeps its last good checkpoint.

A small tmpfs (root only; skipped elsewhere) is a disk that really fills; monkeypatched writes give
the other errnos.
"""

import errno
import os
from pathlib import Path

import pytest
import test_train as tt

from learning import checkpoint as ckpt
from learning.checkpoint import read_checkpoint
from mjsim import outputs
from skyfed import cli
from skyfed.wiring import training as train

TINY_EVAL = ["--policy", "random", "manual", "--n-uavs", "4", "--horizon", "3", "--episodes", "1"]
TINY_TRAIN = ["--algo", "sac", "--n-uavs", "2", "--horizon", "8", "--episodes", "3", "--checkpoint-every", "1",
              "--sac.hidden", "8", "8", "--sac.warmup", "2", "--sac.batch-size", "4", "--sac.buffer-size", "64"]


def fill(disk: Path, leave: int) -> None:
    """Leave about ``leave`` bytes free on ``disk``'s file system."""
    st = os.statvfs(disk)
    free = st.f_bavail * st.f_frsize
    with open(disk / "filler", "wb") as f:
        f.write(b"\0" * max(0, free - leave))


def leftovers(root: Path) -> list[str]:
    """Temporaries anywhere under ``root``."""
    return sorted(str(p.relative_to(root)) for p in root.rglob("*")
                  if p.name.startswith(outputs.PARTIAL_PREFIX) or ".tmp" in p.name)


def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def write_error(capsys, call) -> str:
    """Run a CLI expecting a failed write; returns its one stderr line."""
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        call()
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == cli.WRITE_ERROR, err
    lines = [line for line in err if line.startswith("error: ")]
    assert len(lines) == 1 and "Traceback" not in "\n".join(err), err
    return lines[0]


def run_cli(script: str, argv: list[str]):
    """The command ``script`` as ``skyfed NAME`` runs it (parse, guard, run)."""
    from skyfed.commands import run_command

    return lambda: run_command(script, argv)


def test_evaluate_on_a_disk_that_fills_keeps_the_earlier_complete_run(tmpfs, capsys):
    out = tmpfs("96k") / "eval"  # one run (about 68 KiB of 4 KiB pages) fits, a second staging copy not
    run_cli("evaluate", [*TINY_EVAL, "--out", str(out)])()
    first = snapshot(out)
    assert outputs.MANIFEST in first  # the first run fits; a second one's staging copy cannot
    err = write_error(capsys, run_cli("evaluate", [*TINY_EVAL, "--out", str(out), "--overwrite"]))
    assert err.startswith(f"error: cannot write {out}/") and "No space left on device" in err
    assert snapshot(out) == first and leftovers(out.parent) == []


def test_train_on_a_disk_that_fills_keeps_its_last_good_checkpoint(tmpfs, capsys):
    # About 1.5 checkpoints fit: the first is written, the second's temporary copy is not.
    run_dir = tmpfs("320k") / "run"
    err = write_error(capsys, run_cli("train", [*TINY_TRAIN, "--run-dir", str(run_dir)]))
    assert err.startswith(f"error: cannot write {run_dir / 'checkpoint.pt'}: No space left on device"), err
    state, meta = read_checkpoint(run_dir / "checkpoint.pt")
    assert meta["episode"] == state["episode"] == 1 and len(state["metrics"]) == 1
    assert leftovers(run_dir.parent) == [] and not (run_dir / outputs.MANIFEST).exists()


def test_export_on_a_full_disk_leaves_no_partial_folder(tmp_path, tmpfs, capsys):
    args = tt._flat_args(tmp_path / "run", "sac", episodes=1)
    train.main(args)
    disk = tmpfs("1m")
    fill(disk, 6000)  # the probe's 4 KiB pass; model.pt and provenance.json do not
    out = disk / "model"
    err = write_error(capsys, run_cli("export_policy", [str(args.run_dir), "--out", str(out)]))
    assert f"error: cannot write {out}/" in err and "No space left on device" in err
    assert leftovers(disk) == [] and not [p for p in out.iterdir()]


def test_render_rollout_on_a_full_disk_names_the_video(tmpfs, capsys):
    disk = tmpfs("1m")
    fill(disk, 6000)
    out = disk / "render"
    err = write_error(capsys, run_cli("render_rollout", ["--policy", "random", "--backend", "kinematic", "--slots",
                                                         "12", "--width", "96", "--height", "72", "--n-uavs", "1",
                                                         "--out", str(out)]))
    assert f"error: cannot write {out}/" in err and "No space left on device" in err
    assert leftovers(disk) == [] and not [p for p in out.iterdir()]


def test_flower_demo_on_a_full_disk_leaves_no_temporary_certificate(tmpfs, capsys, monkeypatch):
    from skyfed.commands import flower_demo

    def started(*a, **k):
        raise AssertionError("a process was started")

    monkeypatch.setattr(flower_demo.Deployment, "start", started)
    disk = tmpfs("1m")
    fill(disk, 6000)
    out = disk / "flower"
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        cli.guard(lambda: flower_demo.main(["--out", str(out)]))
    err = capsys.readouterr().err
    assert e.value.code == cli.WRITE_ERROR and err.count("\n") == 1, err
    assert f"error: cannot write {out}/certs/" in err and "No space left on device" in err
    assert leftovers(disk) == []


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EIO, errno.EROFS])
def test_each_kind_of_failed_write_ends_evaluate_in_one_line(tmp_path, capsys, monkeypatch, code):
    out = tmp_path / "eval"
    run_cli("evaluate", [*TINY_EVAL, "--out", str(out)])()
    first = snapshot(out)
    real = outputs._fsync_path

    def failing(path, directory=False):
        if not directory and outputs.PARTIAL_PREFIX in str(path) and Path(path).name.endswith(".png"):
            raise OSError(code, os.strerror(code))
        return real(path, directory)

    monkeypatch.setattr(outputs, "_fsync_path", failing)
    err = write_error(capsys, run_cli("evaluate", [*TINY_EVAL, "--out", str(out), "--overwrite"]))
    assert err.startswith(f"error: cannot write {out / 'per_uav.png'}: {os.strerror(code)}"), err
    assert snapshot(out) == first and leftovers(tmp_path) == []


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EIO, errno.EROFS])
def test_each_kind_of_failed_checkpoint_write_keeps_the_last_good_one(tmp_path, capsys, monkeypatch, code):
    """torch's zip writer reports a failed write as a RuntimeError; the run names the file and the errno."""
    run_dir = tmp_path / "run"
    real, calls = ckpt._Sink.write, []

    def write(self, data):
        if len(calls) and calls[-1] >= 2:  # the checkpoint after episode 2 fails part-way
            raise OSError(code, os.strerror(code))
        return real(self, data)

    real_save = train.save_checkpoint

    def save(path, state, meta):
        calls.append(meta["episode"])
        return real_save(path, state, meta)

    monkeypatch.setattr(ckpt._Sink, "write", write)
    monkeypatch.setattr(train, "save_checkpoint", save)
    err = write_error(capsys, run_cli("train", [*TINY_TRAIN, "--run-dir", str(run_dir)]))
    assert err.startswith(f"error: cannot write {run_dir / 'checkpoint.pt'}: {os.strerror(code)}"), err
    assert read_checkpoint(run_dir / "checkpoint.pt")[1]["episode"] == 1
    assert leftovers(tmp_path) == []


def test_a_failed_write_inside_a_with_block_drops_the_staging_folder(tmp_path):
    run = outputs.prepare_out(tmp_path / "out")
    with pytest.raises(OSError), run:
        run.write_text("a.txt", "kept only if the run finishes")
        raise OSError(errno.ENOSPC, "No space left on device", str(run.path("b.txt")))
    assert leftovers(tmp_path) == [] and sorted(os.listdir(tmp_path / "out")) == []


def test_a_figure_whose_writer_raises_a_bare_enospc_is_named(tmp_path, capsys, monkeypatch):
    # PIL's PNG writer fails with an ENOSPC that names no file; the one line must still name it.
    import matplotlib.figure

    def full(self, *args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", full)
    out = tmp_path / "eval"
    err = write_error(capsys, run_cli("evaluate", [*TINY_EVAL, "--out", str(out)]))
    assert err.startswith(f"error: cannot write {out / 'per_uav.png'}: No space left on device"), err
    assert leftovers(tmp_path) == []
