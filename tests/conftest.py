import os

os.environ.setdefault("MUJOCO_GL", "egl")

import sys
from pathlib import Path

# The CLIs in scripts/ import their shared registry (scripts/policies.py) as a
# top-level module, as they do when run as scripts.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "scripts"))
