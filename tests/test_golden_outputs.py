"""Every command's outputs for the same seed stay byte-identical (timings and machine details aside).

tests/golden_outputs.py runs train.py (every algorithm, with and without
federation), evaluate.py, export_policy.py, pretrain_skills.py and the fig4
experiment at its smoke preset; tests/data/golden_outputs.json holds the
digests of what they wrote on each machine class that recorded them, the
digests of the portable files (those whose bits the code alone fixes: a run
with the numeric libraries held to AVX2 gave them too), and the shape of every
file (its columns and rows, keys, array shapes, image size). Every machine
must reproduce the shapes and the portable digests. A change that is meant to move an output
records new digests with ``python tests/golden_outputs.py --write`` and says
why in its commit.
"""

import json
import subprocess
import sys
import warnings
from pathlib import Path

import golden_outputs

HERE = Path(__file__).resolve().parent


def test_outputs_match_the_recorded_shapes_everywhere_and_digests_where_recorded(tmp_path):
    recorded = json.loads((HERE / "data" / "golden_outputs.json").read_text())
    res = subprocess.run([sys.executable, str(HERE / "golden_outputs.py"), str(tmp_path / "out")],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    got = json.loads(res.stdout)
    # On every machine: the same files, each with the same columns and rows, keys, arrays and image sizes.
    assert sorted(got["shapes"]) == sorted(recorded["shapes"]), "a command writes other files than before"
    reshaped = sorted(k for k in recorded["shapes"] if got["shapes"][k] != recorded["shapes"][k])
    assert not reshaped, f"outputs changed shape: {reshaped}"
    # On every machine, the bits of the files no instruction set changes (configs, settings, file lists).
    portable = recorded["portable"]
    assert portable, "no portable digests recorded (python tests/golden_outputs.py --write)"
    moved = sorted(k for k in portable if got["digests"][k] != portable[k])
    assert not moved, f"outputs differ from the recorded ones on any CPU: {moved}"
    # All the bits, on a machine of a class that recorded them (the CPU's kernels round floats their own way).
    here = golden_outputs.machine()
    mine = [m["digests"] for m in recorded["machines"] if m["machine"] == here]
    if not mine:
        float_files = len(got["digests"]) - len(portable)
        warnings.warn(f"golden digests not recorded for this machine ({here}; recorded: "
                      f"{[m['machine']['cpu'] for m in recorded['machines']]}): {len(portable)} portable files were "
                      f"compared bit for bit, the {float_files} float-dependent ones by shape only; record them on "
                      "the base commit here (python tests/golden_outputs.py --write) to compare every bit",
                      stacklevel=1)
        return
    want = mine[0]
    changed = sorted(k for k in want if got["digests"][k] != want[k])
    assert not changed, f"outputs differ from the recorded ones: {changed}"
