import os

os.environ.setdefault("MUJOCO_GL", "egl")
# One thread per process, subprocesses included: `make test` runs two pytest
# workers on two cores, and a test's second OpenMP thread would wait for a
# core the other worker holds.
os.environ.setdefault("OMP_NUM_THREADS", "1")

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


@pytest.fixture(scope="session")
def skills_dir(tmp_path_factory):
    """Six tiny pretrained skills (2 episodes, 2 UAVs, 6 slots, seed 3, 8 x 8 DSNs), built once
    for every test that trains or evaluates SHDRLN."""
    import pretrain_skills

    from learning.sac import SacConfig

    out = tmp_path_factory.mktemp("skills") / "skills"
    pretrain_skills.main(pretrain_skills.Args(episodes=2, n_uavs=2, horizon=6, out=out, seed=3,
                                              sac=SacConfig(hidden=(8, 8), warmup=2, batch_size=4, buffer_size=64)))
    return out
