"""Checkpoints and run configs written by earlier code, brought to this code's content: the one place that
knows the past.

A checkpoint's meta records ``content_version`` (:data:`CURRENT` when this code
writes it; absent, version 1). :func:`upgrade` applies one step per version
until it is current, so that everything after it reads one shape and no
reader keeps a default "for checkpoints from before". A change that adds a
field to what a checkpoint holds adds a step here, bumps
``learning.checkpoint.CONTENT_VERSION``, and keeps a test of the old version
(tests/test_migrations.py).

A train.py run's ``config.json`` has its own versions and steps
(:func:`upgrade_config`, :data:`CONFIG_STEPS`).

Some run settings are left out of what train.py records while they have the
value they had before they were flags (:data:`IMPLIED_RUN_SETTINGS`,
:data:`IMPLIED_FEDERATION_SETTINGS`): absent means that value in every
version, so that a run made before a flag and one made since record the
same and a new run's files hold what they held then. No step adds them; a
reader that must show one takes its absence as the value here.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable, Mapping

from learning.checkpoint import CONTENT_VERSION, CheckpointError
from learning.registry import ALGORITHMS, config_to_dict
from learning.sharing import DEFAULT_SHARING
from mjsim.reward import RewardWeights
from mjsim.wind import WindConfig

#: This code's content version (what :func:`upgrade` brings a checkpoint to).
CURRENT = CONTENT_VERSION
#: How a training run learned before these settings were flags: every slot one update, one-step returns, the
#: independent networks of the paper.
LEARNING_SETTINGS_V1 = {"sharing": DEFAULT_SHARING, "train_freq": 1, "gradient_steps": 1, "n_step": 1}
#: What a version-1 run record (a checkpoint's ``run``, config.json's ``args``) lacks: Table II's reward weights,
#: which were constants before they were flags, and those learning settings.
RUN_SETTINGS_V1 = {"reward": RewardWeights().as_dict(), **LEARNING_SETTINGS_V1}

#: Still air, as config.json and a run's identity record a wind.
STILL_AIR = dataclasses.asdict(WindConfig())
#: What each of these run settings stands for when a run's identity (a checkpoint's ``run``) leaves it out:
#: the value every run had before it was a flag (Table II's first UAV, still air, ...).
IMPLIED_RUN_SETTINGS = {"init_from": None, "first_uav": 1, "random_airframes": False, "shard": None,
                        "wind": STILL_AIR, "random_wind": None, "still_air_share": 0.0, "skills": None,
                        "observe_wind": False, "uavs_per_area": 1, "ues_per_area": 100, "area_size": 500.0,
                        "team_reward": 0.0}
#: The same for the federation settings: eq. (28)'s policy rate as printed (None: --tau), and separate upload
#: and download draws, the only exchanges before --link-mode.
IMPLIED_FEDERATION_SETTINGS = {"policy_rate": None, "link_mode": "separate"}


def leave_out_implied(settings: Mapping, implied: Mapping) -> dict:
    """``settings`` without the entries whose value is what their absence stands for (``implied``), in order:
    what train.py records."""
    return {k: v for k, v in settings.items() if not (k in implied and v == implied[k])}


# ------------------------------------------------------------------ checkpoints
def _v1_to_v2(state: dict, meta: dict) -> None:
    """Version 1 is every checkpoint written before content versions: the settings added since were
    absent, and each stood for what the code did before it existed."""
    algo = meta.get("algo")
    agent = meta.setdefault("agent", {})
    if isinstance(agent, dict):
        agent.setdefault("sharing", DEFAULT_SHARING)  # before --sharing: a network set per UAV
        agent.setdefault("n_step", 1)  # before --n-step: one-step transitions
    run = meta.get("run")
    if isinstance(run, dict):
        for key, value in RUN_SETTINGS_V1.items():
            run.setdefault(key, copy.deepcopy(value))
        entry = ALGORITHMS.get(algo)
        if isinstance(run.get("config"), dict) and entry is not None and entry.config_type is not None:
            # Hyperparameters added since, at their defaults, which keep the behaviour of the code that wrote it.
            run["config"] = {**config_to_dict(entry.config_type()), **run["config"]}
    agent_state = state.get("agent")
    if isinstance(agent_state, dict):
        agent_state.setdefault("warm_slots", 0)  # before the update schedule: every warm slot updated
        if algo == "shdrln":
            agent_state.setdefault("slots_seen", 0)  # before the shardable warm-up
    federation = state.get("federation")
    if isinstance(federation, dict) and isinstance(federation.get("runtime"), dict):
        link = federation["runtime"].get("link")
        if isinstance(link, dict):
            link.setdefault("mode", "separate")


#: ``STEPS[v]`` brings a version-v checkpoint to version v + 1, in place.
STEPS: dict[int, Callable[[dict, dict], None]] = {1: _v1_to_v2}


def version_of(meta: dict) -> int:
    """A checkpoint's content version (1 when it records none)."""
    return int(meta.get("content_version", 1))


def upgrade(state: dict, meta: dict, path="checkpoint") -> tuple[dict, dict]:
    """``(state, meta)`` of a checkpoint as this code writes them (copies; the inputs are untouched).
    CheckpointError for a version this code does not know (written by newer code)."""
    version = version_of(meta)
    if not 1 <= version <= CURRENT:
        raise CheckpointError(f"checkpoint {path}: content version {version}; this code reads versions "
                              f"1 to {CURRENT} (written by a newer SkyFed?)")
    if version == CURRENT:
        return state, meta
    state, meta = copy.copy(state), copy.deepcopy(meta)
    for key in ("agent", "federation"):
        if isinstance(state.get(key), dict):
            state[key] = copy.copy(state[key])
    if isinstance(state.get("federation"), dict) and isinstance(state["federation"].get("runtime"), dict):
        runtime = state["federation"]["runtime"] = copy.copy(state["federation"]["runtime"])
        if isinstance(runtime.get("link"), dict):
            runtime["link"] = dict(runtime["link"])
    for v in range(version, CURRENT):
        STEPS[v](state, meta)
    meta["content_version"] = CURRENT
    return state, meta


# ------------------------------------------------------------------ run configs
class ConfigError(ValueError):
    """A run's config.json that this code cannot read (one line naming the file)."""


#: The train.py flags added since the first runs besides :data:`RUN_SETTINGS_V1`, each at the value that stands
#: for what the code did before it: what a version-1 config.json's ``args`` may lack. A new flag adds its own
#: (tests/test_migrations.py checks that every flag has a value here or in every config.json).
ARGS_V1 = {"first_uav": None, "init_from": None, "random_airframes": False, "shard": None, "shards": 1,
           "wind": STILL_AIR, "random_wind": None, "precision": None, "device": "cpu", "skills": None,
           "observe_wind": False, "uavs_per_area": 1, "ues_per_area": 100, "area_size": 500.0,
           "team_reward": 0.0, "still_air_share": 0.0}


def _config_v1_to_v2(config: dict) -> None:
    """Version 1 is every config.json without a ``config_version``, this code's too: ``args`` holds the
    flags of the code that wrote it, and each flag added since gets the value it stands for."""
    args = config.get("args")
    if isinstance(args, dict):
        for key, value in {**RUN_SETTINGS_V1, **ARGS_V1}.items():
            args.setdefault(key, copy.deepcopy(value))
    algo_config = config.get("algo_config")
    # Before --precision and --device: the algorithm's own bf16 setting (float32 without one), on the CPU.
    config.setdefault("precision", "bf16" if isinstance(algo_config, dict) and algo_config.get("bf16") else "float32")
    config.setdefault("device", "cpu")


#: This code's config.json version. train.py records none in the file, so that a new run's config.json stays
#: byte for byte what earlier code wrote: every file reads as version 1, and version 1's step only fills in
#: what is absent, so a file this code wrote comes through it as it is. A change a fill-in cannot express
#: makes train.py write ``"config_version": 3`` and adds a step here.
CONFIG_CURRENT = 2
#: ``CONFIG_STEPS[v]`` brings a version-v config.json to version v + 1, in place.
CONFIG_STEPS: dict[int, Callable[[dict], None]] = {1: _config_v1_to_v2}


def config_version_of(config: Mapping) -> int:
    """A run config's version (1 when it records none, as every config.json so far)."""
    return int(config.get("config_version", 1))


def upgrade_config(config: dict, path="config.json") -> dict:
    """A train.py run's config.json (parsed) as this code reads it: a copy, every flag of ``args`` present,
    and ``config_version`` :data:`CONFIG_CURRENT` (the inputs are untouched). ConfigError for a version this
    code does not know (written by newer code)."""
    if not isinstance(config, dict):
        raise ConfigError(f"{path} is not a train.py run's config (it holds a {type(config).__name__})")
    try:
        version = config_version_of(config)
    except (TypeError, ValueError):
        raise ConfigError(f"{path}: config_version {config['config_version']!r} is not a version number") from None
    if not 1 <= version <= CONFIG_CURRENT:
        raise ConfigError(f"{path}: config version {version}; this code reads versions 1 to {CONFIG_CURRENT} "
                          "(written by a newer SkyFed?)")
    config = copy.deepcopy(config)
    for v in range(version, CONFIG_CURRENT):
        CONFIG_STEPS[v](config)
    config["config_version"] = CONFIG_CURRENT
    return config
