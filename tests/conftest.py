import os

os.environ.setdefault("MUJOCO_GL", "egl")

import sys
from pathlib import Path

# The CLIs in scripts/ import their shared registry (scripts/policies.py) as a
# top-level module, as they do when run as scripts.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "scripts"))


import pytest  # noqa: E402


@pytest.fixture(autouse=True, scope="session")
def one_torch_thread():
    """Small tensors gain nothing from threads, and on a shared 2-core machine
    a second OpenMP thread waiting for a busy core slows each op 10-20 x."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
