"""learning.protocols: the roles agents and envs declare, and the registry's declared hyperparameters, instead of
attribute probing."""

import dataclasses
from types import SimpleNamespace

import pytest

from federation.flower.client_app import NodeStore
from federation.flower.node import NodeTrainer
from learning.agents import SacAgent
from learning.checkpoint import CheckpointError, save_checkpoint
from learning.protocols import MeasuredEnv, SacDecisionAgent, SkillAgent, SteppedAgent
from learning.registry import ALGORITHMS, Algorithm
from learning.sac import SacConfig
from learning.shdrln import ShdrlnAgent
from mjsim.env import FleetEnv
from mjsim.fleet import paper_fleet
from mjsim.observation import ObservationLayout


def test_shdrln_declares_its_skills_and_a_flat_agent_does_not():
    layout = ObservationLayout().slices
    shdrln = ShdrlnAgent(2, layout, SacConfig(hidden=(8,)), dsn_hidden=(8,), seed=0)
    sac = SacAgent(2, ObservationLayout().size, 17, SacConfig(hidden=(8,)), seed=0)
    assert isinstance(shdrln, SkillAgent) and isinstance(shdrln, SteppedAgent) and isinstance(shdrln, SacDecisionAgent)
    assert not isinstance(sac, SkillAgent) and isinstance(sac, SacDecisionAgent)
    assert shdrln.active.shape == (2,) and shdrln.active.dtype == bool


def test_an_env_with_metrics_is_a_measured_env():
    env = FleetEnv(paper_fleet(2), backend="kinematic", seed=0, horizon=4)
    assert isinstance(env, MeasuredEnv)
    bare = SimpleNamespace(num_envs=2, reset=lambda seed=None: None, step=lambda actions: None)
    assert not isinstance(bare, MeasuredEnv)


@pytest.mark.parametrize("name", sorted(ALGORITHMS))
def test_the_registry_declares_the_hyperparameters_train_py_checks(name):
    """Each built-in algorithm's declarations match its config's fields (a bf16 field means --precision, ...)."""
    entry = ALGORITHMS[name]
    fields = {f.name for f in dataclasses.fields(entry.config_type)}
    assert entry.bf16 == ("bf16" in fields) and entry.outcome_head == ("outcome_head" in fields)
    assert entry.replay_size == ("buffer_size" in fields) and entry.rollout == ("n_steps" in fields)


def test_an_algorithm_cannot_declare_a_hyperparameter_its_config_lacks():
    @dataclasses.dataclass
    class Plain:
        lr: float = 1e-3

    Algorithm(lambda *a: None, Plain)
    with pytest.raises(ValueError, match="bf16, buffer_size"):
        Algorithm(lambda *a: None, Plain, bf16=True, replay_size=True)


def test_a_node_trains_a_sac_decision_agent_only():
    env = SimpleNamespace(num_envs=1)
    with pytest.raises(TypeError, match="SacDecisionAgent"):
        NodeTrainer(env, object(), [0], 0)


def test_a_nodes_state_file_of_another_content_version_is_refused(tmp_path):
    """A node's file is its own state between two messages of one run: one another version wrote is refused
    by name (federation cannot apply skyfed.migrations)."""
    save_checkpoint(tmp_path / "node0_run3.pt", {"agent": {}, "rounds_trained": 1, "recent": None},
                    {"node": 0, "uavs": [0], "content_version": 1})
    store = NodeStore(lambda node, n_nodes, cfg: SimpleNamespace(agent=None))
    context = SimpleNamespace(run_id=3, node_config={"state-dir": str(tmp_path), "partition-id": 0,
                                                     "num-partitions": 1})
    with pytest.raises(CheckpointError, match="content version 1.*remove it"):
        store.get(context, {})
