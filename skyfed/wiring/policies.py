"""Where mjsim meets learning for the CLIs: baselines by name, agents for an env, checkpoints by path.

learning's builders see a :class:`learning.registry.FleetSpec` (spaces, layout,
airframe numbers, the skills' context); :func:`fleet_spec` makes it from a
``FleetEnv``.

* :data:`POLICIES`: name -> factory(env, seed) of the policies that need no
  training (random, manual, greedy, one shipped skill alone).
* :func:`build_agent`: a registered algorithm's fleet agent for an env
  (:data:`learning.registry.ALGORITHMS`, also :data:`AGENTS` here).
* :func:`read_agent_checkpoint` and :func:`agent_from_checkpoint`: a checkpoint
  written by ``train.py`` (or a shipped model) -> the agent in it, refused
  (one line naming the file) when made for another fleet or layout.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path

import torch

from learning import registry
from learning.baselines import GreedyPolicy, ManualPolicy, RandomPolicy
from learning.checkpoint import CheckpointError, cast_floats, check_expected, layout_meta, load_checkpoint
from learning.loop import GreedyAgentPolicy
from learning.registry import (  # noqa: F401  (the experiments' names for them)
    FleetSpec,
    config_from_dict,
    config_to_dict,
    load_skill_dsns,
    skill_expectation,
    skill_file,
)
from learning.sharing import DEFAULT_SHARING, is_shared
from mjsim import constants
from mjsim.env import FleetEnv
from skyfed import migrations

#: The file a train.py run folder keeps its latest checkpoint in.
CHECKPOINT = "checkpoint.pt"
SHIPPED = "model.pt"
"""The policy-only model scripts/export_policy.py writes (what assets/models/ ship)."""


def make_random(env: FleetEnv, seed: int):
    return RandomPolicy(env.num_envs, seed=seed)


def make_manual(env: FleetEnv, seed: int):
    """The lawnmower at each airframe's speed of least energy per metre: it flies a fixed route, so this is
    its best (:meth:`learning.baselines.ManualPolicy.from_env`)."""
    return ManualPolicy.from_env(env)


SKILLS_DIR = constants.SKILLS_DIR
"""The shipped pretrained skill networks (scripts/pretrain_skills.py)."""


def _make_skill_alone(name: str):
    def make(env: FleetEnv, seed: int):
        from learning.shdrln import SkillAlonePolicy
        from learning.skills import SkillSet

        skill = next(s for s in SkillSet() if s.name == name)
        state, _ = load_checkpoint(skill_file(SKILLS_DIR, name), skill_expectation(skill, env.layout.slices))
        return SkillAlonePolicy(skill, env.layout.slices, state["dsn"], registry.dsn_fleet(fleet_spec(env)))
    return make


def _skill_names() -> tuple[str, ...]:
    from learning.skills import SKILL_NAMES

    return tuple(SKILL_NAMES)


def make_greedy(env: FleetEnv, seed: int):
    """The lawnmower that leaves its route for the observed backlog it can cover for the fewest joules
    (:class:`learning.baselines.GreedyPolicy`), at each airframe's least-energy speed."""
    return GreedyPolicy.from_env(env)


def make_oracle(env: FleetEnv, seed: int):
    """PRIVILEGED: the greedy route knowing every UE and the whole city (:mod:`skyfed.wiring.oracle`)."""
    from skyfed.wiring.oracle import OraclePolicy

    return OraclePolicy(env)


POLICIES = {"random": make_random, "manual": make_manual, "greedy": make_greedy, "oracle": make_oracle,
            **{f"skill:{n}": _make_skill_alone(n) for n in _skill_names()}}
"""Baselines by name; ``skill:<name>`` flies one shipped skill's DSN alone (Table III)."""


def skill_context(env: FleetEnv):
    """What the skills need from the simulator: each UAV's energy of one hover slot, and phi_4."""
    return FleetSpec.from_env(env).skill_context


AGENTS = registry.ALGORITHMS
"""The learning algorithms (:data:`learning.registry.ALGORITHMS`)."""


def fleet_expectation(env: FleetEnv) -> dict:
    """What a checkpoint must have been made for to act in ``env``."""
    return {"n_agents": env.num_envs, "obs_dim": int(env.single_observation_space.shape[0]),
            "n_actions": int(env.single_action_space.n), "layout": layout_meta(env.layout.slices)}


def default_expectation(n_agents: int, observe_wind: bool = False, teammates: int = 0) -> dict:
    """:func:`fleet_expectation` of an env of ``n_agents`` UAVs with the default observation layout (with
    ``teammates`` nearest teammates, with the wind estimate by ``observe_wind``), without building one (the
    CLIs check a checkpoint before any work)."""
    from mjsim.actions import N_ACTIONS
    from mjsim.observation import ObservationLayout

    layout = ObservationLayout(teammates=teammates, wind=observe_wind)
    return {"n_agents": int(n_agents), "obs_dim": layout.size, "n_actions": N_ACTIONS,
            "layout": layout_meta(layout.slices)}


def observation_options(meta: Mapping) -> dict:
    """The :class:`mjsim.env.FleetEnv` arguments of the observation a checkpoint was made for: how many
    ``teammates`` its layout holds (0 for a fleet that flew one UAV per area, which then flies a shared
    area without seeing its teammates), and ``observe_wind`` when it holds the wind estimate."""
    from mjsim.observation import TEAMMATE_FEATURES

    layout = meta.get("layout")
    parts = {p[0]: p[1:] for p in layout if isinstance(p, list) and len(p) == 3} if isinstance(layout, list) else {}
    start, stop = parts.get("teammates", (0, 0))
    out = {"teammates": (int(stop) - int(start)) // len(TEAMMATE_FEATURES)}
    if "wind" in parts:
        out["observe_wind"] = True
    return out


def checkpoint_file(path: str | Path) -> Path:
    """A checkpoint path, a train.py run folder (its latest checkpoint) or an
    export_policy.py folder (its model.pt)."""
    path = Path(path)
    if path.is_dir():
        return path / SHIPPED if (path / SHIPPED).exists() and not (path / CHECKPOINT).exists() else path / CHECKPOINT
    return path


def read_agent_checkpoint(path: str | Path, expect: Mapping) -> tuple[dict, dict]:
    """``(state, meta)`` of a train.py checkpoint made for ``expect``, its algorithm registered."""
    path = checkpoint_file(path)
    state, meta = migrations.upgrade(*load_checkpoint(path, {k: v for k, v in expect.items() if k != "n_agents"}),
                                     path)
    if "n_agents" in expect:
        fits_any = is_shared(checkpoint_sharing(meta)) and "policy" in state
        if not fits_any and meta.get("n_agents") != expect["n_agents"]:
            hint = " (a shared fleet's exported model.pt flies any fleet)" if is_shared(checkpoint_sharing(meta)) \
                else ""
            raise CheckpointError(f"checkpoint {path}: was made for n_agents={meta.get('n_agents')!r}, this run "
                                  f"needs n_agents={expect['n_agents']!r}{hint}")
    if meta.get("algo") not in AGENTS:
        raise CheckpointError(f"checkpoint {path}: algorithm {meta.get('algo')!r} is not one this code "
                              f"can build (valid: {', '.join(AGENTS) or 'none'})")
    if "agent" not in state and "policy" not in state:
        raise CheckpointError(f"checkpoint {path}: holds no agent state (not written by train.py or "
                              "export_policy.py)")
    check_agent_config(path, meta)
    return state, meta


def read_policy_checkpoints(labels, n_agents: int) -> dict[str, tuple[dict, dict]]:
    """The checkpoints among ``--policy`` labels, each read once and checked against a fleet of
    ``n_agents`` with the default layout, or with the wind estimate where the checkpoint reads it
    (:func:`observation_options` says which env each needs): {label: (state, meta)}. ValueError naming
    ``--policy`` and the file for one that does not fit (the CLIs turn it into one line, exit 2)."""
    loaded = {}
    for name in labels:
        if is_checkpoint_label(name):
            try:
                state, meta = read_agent_checkpoint(name, {"n_agents": n_agents})
                expect = default_expectation(n_agents, **observation_options(meta))
                check_expected(checkpoint_file(name), meta, {k: v for k, v in expect.items() if k != "n_agents"})
                loaded[name] = state, meta
            except CheckpointError as e:
                raise ValueError(f"--policy {name}: {e}") from None
    return loaded


def check_agent_config(path, meta: Mapping) -> None:
    """CheckpointError (one line) when a checkpoint's recorded hyperparameters cannot build its agent."""
    try:
        config_from_dict(meta["algo"], meta.get("config"))
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint {path}: malformed config ({' '.join(str(e).split())})") from None


def checkpoint_sharing(meta: Mapping) -> str:
    """How an (upgraded: :func:`skyfed.migrations.upgrade`) checkpoint's agent shares networks, as its
    ``config()`` records it; absent, in every version, for an agent without the option and with a network
    set per UAV (Stable-Baselines3's one policy records ``shared``)."""
    return str(meta["agent"].get("sharing", DEFAULT_SHARING))


def checkpoint_n_step(meta: Mapping) -> int:
    """The n of an upgraded checkpoint's n-step returns; its replay's fields depend on it. An algorithm
    without n-step returns (:attr:`learning.registry.Algorithm.n_step`: SHDRLN, the SB3 agents) has 1."""
    return int(meta["agent"]["n_step"]) if registry.algorithm(meta["algo"]).n_step else 1


def fleet_spec(env: FleetEnv, device: str = "cpu") -> FleetSpec:
    """What learning's builders see of ``env`` (:meth:`learning.registry.FleetSpec.from_env`), to learn on
    ``device``."""
    return dataclasses.replace(FleetSpec.from_env(env), device=device)


def build_agent(algo: str, env: FleetEnv, config, seed: int, skills_dir: Path | None = None,
                sharing: str = DEFAULT_SHARING, schedule=None, n_step: int = 1, device: str = "cpu", skills=None):
    """``algo``'s fleet agent for ``env`` (:func:`learning.registry.build_agent` on its :func:`fleet_spec`)."""
    return registry.build_agent(algo, fleet_spec(env, device), config, seed, skills_dir, sharing=sharing,
                                schedule=schedule, n_step=n_step, skills=skills)


def checkpoint_skills(meta: dict) -> list[str] | None:
    """The skill names an agent of skills flew, as its checkpoint's agent config lists them; None when it is
    the paper's six (or the agent flies none)."""
    from learning.skills import chosen_skills

    agent = meta.get("agent")
    names = [s["name"] for s in agent.get("skills", [])] if isinstance(agent, dict) else []
    return chosen_skills(names) if names else None


def agent_from_checkpoint(state: dict, meta: dict, env: FleetEnv, skills_dir: Path | None = None,
                          device: str = "cpu"):
    """Rebuild the agent a checkpoint holds (its algorithm, hyperparameters, sharing) and load its state.

    A shared network flies any fleet (it reads each UAV's airframe); its full training state
    holds per-UAV bookkeeping, so a fleet of another size needs its exported model (model.pt).
    """
    algo = meta["algo"]
    agent = build_agent(algo, env, config_from_dict(algo, meta.get("config")), int(meta.get("seed", 0)),
                        skills_dir, sharing=checkpoint_sharing(meta), n_step=checkpoint_n_step(meta), device=device,
                        skills=checkpoint_skills(meta))
    if "policy" in state:  # a shipped model (scripts/export_policy.py): acting only, maybe float16
        agent.load_policy_state(cast_floats(state["policy"], torch.float32))
    else:
        agent.load_state_dict(state["agent"])
    return agent


def is_checkpoint_label(name: str) -> bool:
    """Whether a ``--policy`` entry names a checkpoint (a path) rather than a baseline."""
    return name not in POLICIES and ("/" in name or name.endswith(".pt") or Path(name).exists())


def check_policy(name: str) -> str:
    """``name`` if it is a registered baseline or a checkpoint path; ValueError naming ``--policy`` otherwise."""
    if is_checkpoint_label(name):
        return name
    if name not in POLICIES:
        raise ValueError(f"unknown --policy {name!r}; valid: {', '.join(POLICIES)}, or a checkpoint path "
                         f"(a .pt file or a train.py run folder)")
    return name


def make_policy(name: str, env: FleetEnv, seed: int, loaded: Mapping[str, tuple[dict, dict]] | None = None,
                sample: bool = False):
    """Build policy ``name`` for ``env``: a baseline, or the agent of a checkpoint path,
    acting greedily (or, with ``sample``, drawing from its policy).

    ``loaded`` maps checkpoint labels to ``(state, meta)`` read earlier (so a
    checkpoint is read once); others are read now, checked against ``env``.
    """
    check_policy(name)
    if name in POLICIES:
        return POLICIES[name](env, seed)
    state, meta = (loaded or {}).get(name) or read_agent_checkpoint(name, fleet_expectation(env))
    return GreedyAgentPolicy(agent_from_checkpoint(state, meta, env), greedy=not sample)
