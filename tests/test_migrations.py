"""skyfed.migrations: every earlier content version of a checkpoint, and every version of a run's config.json,
reads as this code writes it."""

import copy
import dataclasses
import json

import pytest

from learning.checkpoint import CONTENT_VERSION, CheckpointError, load_checkpoint
from learning.sac import SacConfig
from mjsim.constants import MODELS_DIR
from mjsim.fleet import paper_fleet
from mjsim.reward import RewardWeights
from mjsim.wind import WindConfig
from skyfed import migrations
from skyfed.wiring import run_levels
from skyfed.wiring import training as train
from skyfed.wiring.policies import SHIPPED, checkpoint_n_step, checkpoint_sharing


def version_1() -> tuple[dict, dict]:
    """A federated SAC run's checkpoint as the code before content versions wrote it: none of the later
    settings recorded, a config without the hyperparameters added since."""
    config = {k: v for k, v in migrations.config_to_dict(SacConfig()).items() if k not in ("outcome_head", "bf16")}
    meta = {"algo": "sac", "n_agents": 2, "agent": {"algo": "sac"},
            "run": {"algo": "sac", "config": config, "federation": {"federation": "dfrl", "G": 2}}}
    state = {"agent": {"name": "sac", "learner": {}, "replay": {}},
             "federation": {"runtime": {"link": {"n_agents": 2, "success": 1.0, "rng": [1, 2]}}}}
    return state, meta


def test_version_1_gets_what_the_code_before_each_setting_did():
    state, meta = version_1()
    before = copy.deepcopy((state, meta))
    new_state, new_meta = migrations.upgrade(state, meta)
    assert (state, meta) == before  # the inputs are left as they were
    assert new_meta["content_version"] == CONTENT_VERSION == migrations.CURRENT
    assert checkpoint_sharing(new_meta) == "independent" and checkpoint_n_step(new_meta) == 1
    run = new_meta["run"]
    assert run["reward"] == RewardWeights().as_dict()
    assert {k: run[k] for k in ("sharing", "train_freq", "gradient_steps", "n_step")} == \
        {"sharing": "independent", "train_freq": 1, "gradient_steps": 1, "n_step": 1}
    assert run["config"]["outcome_head"] == SacConfig().outcome_head and run["config"]["bf16"] is False
    assert run["config"]["actor_lr"] == meta["run"]["config"]["actor_lr"]
    assert "link_mode" not in run["federation"]  # absent stands for separate draws in every version
    assert new_state["agent"]["warm_slots"] == 0 and "slots_seen" not in new_state["agent"]
    assert new_state["federation"]["runtime"]["link"]["mode"] == "separate"


def test_a_recorded_setting_is_kept_and_shdrln_gets_its_warm_up_count():
    state, meta = version_1()
    meta["algo"], meta["agent"]["sharing"] = "shdrln", "shared"
    state["agent"]["warm_slots"] = 7
    meta["run"].pop("config")
    new_state, new_meta = migrations.upgrade(state, meta)
    assert new_meta["agent"]["sharing"] == "shared" and "config" not in new_meta["run"]
    assert new_state["agent"]["warm_slots"] == 7 and new_state["agent"]["slots_seen"] == 0


def test_a_current_checkpoint_passes_as_it_is_and_a_newer_one_is_refused():
    state, meta = {"agent": {}}, {"algo": "sac", "content_version": CONTENT_VERSION, "agent": {"sharing": "shared"}}
    assert migrations.upgrade(state, meta) == (state, meta)
    with pytest.raises(CheckpointError, match=f"content version {CONTENT_VERSION + 1}.*newer"):
        migrations.upgrade(state, {**meta, "content_version": CONTENT_VERSION + 1}, "x.pt")


@pytest.mark.parametrize("name, sharing", [("shdrln-fleet20", "independent"), ("sac-shared-fleet20", "shared")])
def test_the_shipped_models_are_version_1_and_read_through_the_migration(name, sharing):
    """The SHDRLN fleet predates --sharing (its meta records none); the shared SAC fleet records its own."""
    state, meta = load_checkpoint(MODELS_DIR / name / SHIPPED)
    assert migrations.version_of(meta) == 1
    _, new = migrations.upgrade(state, meta)
    assert checkpoint_sharing(new) == sharing


# ------------------------------------------------------------------ run configs (config.json)
def config_version_1() -> dict:
    """A train.py run's config.json as the code before --first-uav, the reward weights, --sharing, the
    update schedule, --n-step, wind, shards, --precision and --device wrote it."""
    args = {"algo": "sac", "backend": "kinematic", "n_uavs": 2, "episodes": 3, "seed": 5, "run_dir": "out/sac",
            "checkpoint_every": 10, "resume": False, "overwrite": False, "new_cities_every_episode": True,
            "skills_dir": "assets/models/skills", "horizon": 8, "power_model": None, "torch_threads": 1,
            "federation": "none", "G": None, "M": 100, "epochs": 1, "tau": 0.01, "policy_rate": None,
            "link_success": 1.0, "link_mode": "exchange", "virtual_states": "box", "upload_max_norm": 1000.0}
    return {"command": "train.py", "args": args, "algo_config": {"actor_lr": 3e-4}, "agent": {"algo": "sac"},
            "federation": None, "seed": 5, "resumed_at_episodes": []}


def test_config_version_1_gets_what_the_code_before_each_flag_did():
    config = config_version_1()
    before = copy.deepcopy(config)
    new = migrations.upgrade_config(config, "run/config.json")
    assert config == before  # the input is left as it was
    assert migrations.config_version_of(config) == 1 and new["config_version"] == migrations.CONFIG_CURRENT == 2
    args = new["args"]
    assert args["reward"] == RewardWeights().as_dict()
    assert {k: args[k] for k in ("sharing", "train_freq", "gradient_steps", "n_step")} == \
        migrations.LEARNING_SETTINGS_V1
    assert (args["first_uav"], args["init_from"], args["random_airframes"], args["shard"], args["shards"]) == \
        (None, None, False, None, 1)
    assert args["wind"] == dataclasses.asdict(WindConfig()) and args["random_wind"] is None
    assert (args["precision"], args["device"]) == (None, "cpu")
    assert (new["precision"], new["device"]) == ("float32", "cpu")
    # What was recorded is kept, and every flag of this code's train.py is there (a new flag adds the value
    # that stands for what the code did before it to migrations.ARGS_V1).
    assert {k: args[k] for k in before["args"]} == before["args"]
    assert set(args) == {f.name for f in dataclasses.fields(train.Args)} - set(train.AGENTS)


def test_a_config_this_code_writes_passes_as_it_is_and_a_newer_one_is_refused():
    args = train.Args(first_uav=3, precision="float32", device="cpu", n_step=2)
    argv = json.loads(json.dumps({k: v for k, v in dataclasses.asdict(args).items() if k not in train.AGENTS},
                                 default=str))
    config = {"args": argv, "algo_config": {"bf16": True}, "precision": "bf16", "device": "cpu"}
    assert migrations.upgrade_config(config) == {**config, "config_version": migrations.CONFIG_CURRENT}
    with pytest.raises(migrations.ConfigError, match="config version 3.*newer"):
        migrations.upgrade_config({**config, "config_version": 3}, "x/config.json")
    with pytest.raises(migrations.ConfigError, match="not a train.py run's config"):
        migrations.upgrade_config([config])


def test_baselines_on_run_reads_a_version_1_config(tmp_path):
    """run_levels reads the flags a version-1 config.json lacks from the migration: Table II's first UAV and
    reward weights."""
    (tmp_path / "config.json").write_text(json.dumps(config_version_1()))
    args, fleet = run_levels.run_settings(tmp_path)
    assert args.first_uav is None and args.reward == RewardWeights() and fleet == paper_fleet(2)


# ------------------------------------------------------------------ settings absent in every version
def test_a_setting_at_what_its_absence_stands_for_is_left_out_of_the_identity():
    """So that a run made before each flag and one made since record the same (a resume compares them)."""
    plain = train.identity(train.Args())
    assert not set(plain) & set(migrations.IMPLIED_RUN_SETTINGS)
    assert set(migrations.LEARNING_SETTINGS_V1) == set(train.LEARNING_SETTINGS) <= set(plain)
    still = train.identity(train.Args(first_uav=1, wind=WindConfig(direction=90.0, turbulence=0.5)))
    assert still == plain  # Table II's first UAV and any still air are what their absence stands for
    shifted = train.identity(train.Args(first_uav=12, random_airframes=True, wind=WindConfig(speed=5.0)))
    assert (shifted["first_uav"], shifted["random_airframes"], shifted["wind"]["speed"]) == (12, True, 5.0)
    fed = train.federation_settings(train.Args(federation="dfrl", link_mode="exchange", link_success=1.0))
    assert not set(fed) & set(migrations.IMPLIED_FEDERATION_SETTINGS)  # at V = 1 every mode is the same
    fed = train.federation_settings(train.Args(federation="dfrl", link_mode="separate", link_success=0.5,
                                               policy_rate=0.2))
    assert fed["policy_rate"] == 0.2 and "link_mode" not in fed


def test_the_n_step_of_an_algorithm_without_n_step_returns_is_one():
    assert checkpoint_n_step({"algo": "shdrln", "agent": {"sharing": "shared"}}) == 1
    assert checkpoint_n_step({"algo": "sac", "agent": {"sharing": "shared", "n_step": 3}}) == 3
