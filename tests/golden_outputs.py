"""Run every command of SkyFed on tiny settings and digest what it writes.

    python tests/golden_outputs.py --write     # record this machine's digests in tests/data/golden_outputs.json
    python tests/golden_outputs.py OUT_DIR     # run into OUT_DIR, print the digests and shapes as JSON

tests/test_golden_outputs.py runs it and compares the digests with the
recorded ones, so a refactor that changes any output for the same seed (a
metric, a CSV cell, a figure) fails. ``--write`` also runs every command a
second time with the numeric libraries held to AVX2 (:func:`avx2_limits`): the
settings files (:data:`SETTINGS_FILES`: configs, records, file lists) whose
digests agree are *portable*, their bits fixed by the code alone, and every
machine compares those; the others are float-dependent and compared bit for
bit on the machine classes recorded. Timings, commits, versions, machine and
command lines change from run to run and are left out of the digests
(:data:`VOLATILE`), and so is where the repository lies; every other byte counts.

The commands run in one process, one after another, each through ``runpy``
as ``python scripts/NAME.py ARGS`` would run it.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import re
import runpy
import sys
from contextlib import redirect_stdout
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
GOLDEN = ROOT / "tests" / "data" / "golden_outputs.json"
SKILLS = "assets/models/skills"
#: Keys (JSON) and columns (CSV) whose values are timings or describe the machine or the run's invocation.
VOLATILE = re.compile(r"(^|_)(seconds|second|wall|time_s|elapsed|commit|versions|machine|command|argv|host|"
                      r"hostname|python|platform|date|started|finished|created|cpu|threads_available)($|_)")
#: Files whose bytes hold timings or paths (a video's encoder clock, a recording's ids, a checkpoint's pickled meta).
SKIPPED_SUFFIXES = {".pt", ".mp4", ".rrd"}

TINY = ["--backend", "kinematic", "--n-uavs", "2", "--horizon", "6", "--episodes", "3", "--seed", "3",
        "--checkpoint-every", "1"]


def commands() -> list[tuple[str, list[str]]]:
    """(script, argv) of every run, in the output folder (holding a link to the repository's assets)."""
    return [
        ("train", ["--algo", "sac", *TINY, "--sac.warmup", "4", "--sac.batch-size", "4", "--sac.hidden", "16", "16",
                   "--run-dir", "sac"]),
        ("train", ["--algo", "d3qn", *TINY, "--d3qn.warmup", "4", "--d3qn.batch-size", "4", "--d3qn.hidden", "16",
                   "16", "--run-dir", "d3qn"]),
        ("train", ["--algo", "shdrln", *TINY, "--skills-dir", SKILLS, "--shdrln.warmup", "2",
                   "--shdrln.batch-size", "2", "--shdrln.hidden", "16", "16", "--run-dir", "shdrln"]),
        ("train", ["--algo", "sac", *TINY, "--sharing", "shared", "--n-step", "2", "--sac.warmup", "4",
                   "--sac.batch-size", "4", "--sac.hidden", "16", "16", "--run-dir", "sac-shared"]),
        ("train", ["--algo", "ppo", *TINY, "--ppo.n-steps", "6", "--ppo.batch-size", "6", "--ppo.net-arch", "16",
                   "16", "--run-dir", "ppo"]),
        ("train", ["--algo", "dqn", *TINY, "--dqn.learning-starts", "4", "--dqn.batch-size", "4",
                   "--dqn.net-arch", "16", "16", "--run-dir", "dqn"]),
        ("train", ["--algo", "shdrln", *TINY, "--skills-dir", SKILLS, "--shdrln.warmup", "2",
                   "--shdrln.batch-size", "2", "--shdrln.hidden", "16", "16", "--federation", "dfrl", "--G", "2",
                   "--epochs", "1", "--run-dir", "shdrln-dfrl"]),
        ("train", ["--algo", "sac", *TINY, "--sac.warmup", "4", "--sac.batch-size", "4", "--sac.hidden", "16", "16",
                   "--federation", "fedavg", "--G", "2", "--run-dir", "sac-fedavg"]),
        ("evaluate", ["--policy", "random", "manual", "sac", "shdrln", "ppo", "--backend", "kinematic",
                      "--n-uavs", "2", "--episodes", "2", "--horizon", "6", "--seed", "1000", "--out", "eval"]),
        ("export_policy", ["shdrln", "--out", "export"]),
        ("pretrain_skills", ["--skills", "cover_ues", "save_energy", "--backend", "kinematic",
                             "--n-uavs", "2", "--horizon", "6", "--episodes", "2", "--seed", "3", "--sac.warmup", "4",
                             "--sac.batch-size", "4", "--sac.hidden", "8", "8", "--out", "skills"]),
        ("experiments", ["fig4", "--preset", "smoke", "--out", "fig4"]),
    ]


def _scrub(obj):
    if isinstance(obj, dict):
        return {k: _scrub(v) for k, v in obj.items() if not VOLATILE.search(str(k))}
    if isinstance(obj, list):
        return [_scrub(v) for v in obj]
    if isinstance(obj, str):  # where the repository lies (a path a command recorded) is not an output
        return obj.replace(str(ROOT), "ROOT")
    return obj


def digest(path: Path) -> str:
    """sha256 of a file's content, with volatile JSON keys and CSV columns removed."""
    data = path.read_bytes()
    if path.suffix == ".npz":  # the arrays, not the zip's member timestamps
        import numpy as np

        with np.load(path) as z:
            data = b"".join(k.encode() + str(z[k].dtype).encode() + str(z[k].shape).encode() + z[k].tobytes()
                            for k in sorted(z.files))
    elif path.suffix == ".json":
        data = json.dumps(_scrub(json.loads(data)), sort_keys=True).encode()
    elif path.suffix == ".csv":
        rows = list(csv.reader(io.StringIO(data.decode())))
        keep = [i for i, name in enumerate(rows[0] if rows else []) if not VOLATILE.search(name)]
        data = "\n".join(",".join(r[i] for i in keep if i < len(r)) for r in rows).encode()
    return hashlib.sha256(data).hexdigest()


def shape(path: Path) -> str:
    """What a file is, independent of the CPU's float bits: a CSV's header and row count, a JSON file's
    key paths and value kinds, an .npz's array names, dtypes and shapes, a PNG's size, a text file's
    line count. Compared on every machine, where the digests hold only on the one
    that recorded them."""
    data = path.read_bytes()
    if path.suffix == ".csv":
        rows = list(csv.reader(io.StringIO(data.decode())))
        keep = [i for i, name in enumerate(rows[0] if rows else []) if not VOLATILE.search(name)]
        return f"csv {[rows[0][i] for i in keep] if rows else []} rows={max(len(rows) - 1, 0)}"
    if path.suffix == ".json":
        return "json " + json.dumps(_kinds(_scrub(json.loads(data))), sort_keys=True)
    if path.suffix == ".npz":
        import numpy as np

        with np.load(path) as z:
            return "npz " + ";".join(f"{k}:{z[k].dtype}:{z[k].shape}" for k in sorted(z.files))
    if path.suffix == ".png":
        import struct

        width, height = struct.unpack(">II", data[16:24])
        return f"png {width}x{height}"
    # A text file (a cell's log of printed tables): its line count; its numbers are the CPU's.
    return f"text lines={len(data.splitlines())}"


def _kinds(obj):
    """A JSON value with every number replaced by its kind (strings and structure kept)."""
    if isinstance(obj, dict):
        return {k: _kinds(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_kinds(v) for v in obj]
    if isinstance(obj, bool) or obj is None:
        return obj
    if isinstance(obj, int):
        return "int"
    if isinstance(obj, float):
        return "float"
    return obj


def run_all(out: Path) -> dict[str, str]:
    """Run :func:`commands` into ``out``; the digest of every file they wrote, by path under ``out``."""
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    # Paths relative to the output folder, so that no output holds the folder's own name.
    (out / "assets").symlink_to(ROOT / "assets")
    os.chdir(out)
    for script, argv in commands():
        sys.argv = [f"scripts/{script}.py", *argv]
        try:
            with redirect_stdout(sys.stderr):
                runpy.run_path(str(ROOT / "scripts" / f"{script}.py"), run_name="__main__")
        except SystemExit as e:
            if e.code not in (0, None):
                raise RuntimeError(f"{script}.py {' '.join(argv)} exited {e.code}") from None
    (out / "assets").unlink()
    return {str(p.relative_to(out)): digest(p) for p in outputs_of(out)}


def outputs_of(out: Path) -> list[Path]:
    """The files :func:`run_all` wrote that count (no checkpoints, videos, recordings or hidden files)."""
    return [p for p in sorted(Path(out).rglob("*"))
            if p.is_file() and p.suffix not in SKIPPED_SUFFIXES and not any(s.startswith(".") for s in p.parts)]


def record(out: Path) -> dict:
    """Run every command into ``out``: this machine's digests and every file's shape (:func:`shape`)."""
    digests = run_all(out)
    return {"digests": digests, "shapes": {str(p.relative_to(Path(out).resolve())): shape(p)
                                           for p in outputs_of(Path(out).resolve())}}


def avx2_limits() -> dict[str, str]:
    """Environment that holds torch, MKL, oneDNN, numba and numpy to AVX2 kernels on a CPU with more: a
    second run under it tells the files whose bits depend on the instruction set from those that do not."""
    from numpy._core._multiarray_umath import __cpu_features__

    wider = [f for f in ("X86_V4", "AVX512_ICL", "AVX512_SPR") if __cpu_features__.get(f)]
    limits = {"ATEN_CPU_CAPABILITY": "avx2", "MKL_ENABLE_INSTRUCTIONS": "AVX2", "ONEDNN_MAX_CPU_ISA": "AVX2",
              "NUMBA_CPU_NAME": "haswell"}
    return {**limits, "NPY_DISABLE_CPU_FEATURES": " ".join(wider)} if wider else limits


#: The files that hold settings, records and file lists, not computed floats: the only candidates for portable
#: digests. The emulated AVX2 run reproduces most metrics here too, but a real CPU of another class need not.
SETTINGS_FILES = {"config.json", "cell.json", "manifest.json", "provenance.json", "started.json", "experiment.json",
                  "cells.csv"}


def portable_digests(digests: dict[str, str]) -> dict[str, str]:
    """The digests of the settings files (:data:`SETTINGS_FILES`) that a second run of every command under
    :func:`avx2_limits` reproduces."""
    import subprocess
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        # By its absolute path and from the repository: the first run left the current folder elsewhere.
        res = subprocess.run([sys.executable, str(ROOT / "tests" / "golden_outputs.py"), str(Path(d) / "out")],
                             capture_output=True, text=True, env={**os.environ, **avx2_limits()}, cwd=ROOT, check=True)
    limited = json.loads(res.stdout)["digests"]
    return {k: v for k, v in digests.items() if Path(k).name in SETTINGS_FILES and limited.get(k) == v}


def machine() -> dict:
    """What the recorded bits depend on besides the code: the CPU and the numeric libraries' builds
    (torch's kernels differ between instruction sets, matplotlib's rasteriser between versions)."""
    import platform
    from importlib.metadata import version

    import torch

    cpu = platform.processor()
    try:
        # "AMD EPYC" names several generations with different instruction sets: the family and model tell them apart.
        info = dict(line.split(":", 1) for line in Path("/proc/cpuinfo").read_text().split("\n\n")[0].splitlines()
                    if ":" in line)
        info = {k.strip(): v.strip() for k, v in info.items()}
        cpu = f"{info['model name']} (family {info['cpu family']}, model {info['model']})"
    except (OSError, KeyError):
        pass
    return {"cpu": cpu, "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
            **{p: version(p) for p in ("torch", "numpy", "mujoco", "matplotlib", "numba")}}


def main() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    sys.path.insert(0, str(ROOT / "scripts"))
    import torch

    torch.set_num_threads(1)
    if sys.argv[1:] == ["--write"]:
        import tempfile

        with tempfile.TemporaryDirectory() as d:
            got = record(Path(d))
        GOLDEN.parent.mkdir(exist_ok=True)
        # One record of digests per machine class; the shapes, which every machine must give, once.
        here = machine()
        earlier = json.loads(GOLDEN.read_text()) if GOLDEN.is_file() else {}
        machines = [m for m in earlier.get("machines", []) if m["machine"] != here]
        machines.append({"machine": here, "digests": got["digests"]})
        portable = portable_digests(got["digests"])
        GOLDEN.write_text(json.dumps({"shapes": got["shapes"], "machines": machines, "portable": portable},
                                     indent=1, sort_keys=True) + "\n")
        print(f"written: {GOLDEN} ({len(got['digests'])} files, {len(portable)} of them portable; digests for "
              f"{len(machines)} machine(s))", file=sys.stderr)
    elif len(sys.argv) == 2:
        print(json.dumps(record(Path(sys.argv[1])), sort_keys=True))
    else:
        raise SystemExit(__doc__)


if __name__ == "__main__":
    main()
