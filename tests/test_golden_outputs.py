"""Every command's outputs for the same seed stay byte-identical (timings and machine details aside).

tests/golden_outputs.py runs train.py (every algorithm, with and without
federation), evaluate.py, export_policy.py, pretrain_skills.py and the fig4
experiment at its smoke preset; tests/data/golden_outputs.json holds the
digests of what they wrote. A change that is meant to move an output records
new digests with ``python tests/golden_outputs.py --write`` and says why in
its commit.
"""

import json
import subprocess
import sys
from pathlib import Path

import golden_outputs
import pytest

HERE = Path(__file__).resolve().parent


def test_outputs_match_the_recorded_digests(tmp_path):
    recorded = json.loads((HERE / "data" / "golden_outputs.json").read_text())
    if recorded["machine"] != golden_outputs.machine():
        pytest.skip(f"digests recorded on {recorded['machine']}, not this machine's {golden_outputs.machine()}: "
                    "record them on the base commit here (python tests/golden_outputs.py --write), then compare")
    res = subprocess.run([sys.executable, str(HERE / "golden_outputs.py"), str(tmp_path / "out")],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    got = json.loads(res.stdout)
    want = recorded["digests"]
    assert sorted(got) == sorted(want), "a command writes other files than before"
    changed = sorted(k for k in want if got[k] != want[k])
    assert not changed, f"outputs differ from the recorded ones: {changed}"
