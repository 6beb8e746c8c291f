"""The learning algorithms by name: each one's hyperparameter dataclass and how its fleet agent is built.

A new algorithm is a module of ``learning/`` plus one :func:`register` call
(here for the built-in ones, or in the code that adds it). The builders see a
:class:`FleetSpec`, plain data about the fleet (spaces, observation layout,
airframe numbers, what the skills need), never the simulator.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from learning.sharing import DEFAULT_SHARING, OUTCOME_SHARING, SHARING, SPEED_SHARING, is_shared

__all__ = ["FleetSpec", "Algorithm", "ALGORITHMS", "register", "algorithm", "build_agent", "config_from_dict",
           "config_to_dict", "float_fields", "check_finite", "skill_file", "skill_expectation", "dsn_fleet",
           "load_skill_dsns"]


@dataclass(frozen=True)
class FleetSpec:
    """What a fleet agent is built from."""

    env: Any
    """The fleet's env in Gymnasium's vector form (Stable-Baselines3's learners collect through it)."""
    n_agents: int
    """U, the UAVs (one row of every observation and action each)."""
    obs_dim: int
    """Length of one UAV's observation."""
    n_actions: int
    """Size of the discrete action set."""
    layout: Mapping[str, slice]
    """The observation layout: part name -> slice of an observation row."""
    airframes: np.ndarray
    """(U, F) each UAV's airframe numbers (a shared network reads them beside the observation)."""
    speed_scale: np.ndarray | None = None
    """(U,) V_max / V_me: the observed velocity (over V_max) in units of each UAV's least-energy speed
    (``--sharing shared-speed`` reads it); None: the env does not say."""
    action_table: np.ndarray | None = None
    """(A, 2) each action's acceleration per unit alpha_c; None: the env does not say."""
    velocity_step: np.ndarray | None = None
    """(U,) alpha_c x slot over the observed velocity's unit: what a full-thrust action adds to the
    observed velocity (``--sharing shared-outcome`` reads it and the table); None: the env does not say."""
    skill_context: Any = None
    """The skills' ``learning.skills.SkillContext`` (SHDRLN's skill ends and rewards need it)."""
    rows: Any = None
    """The UAVs are these rows of a larger fleet (``learning.batched.FleetRows``: a shard); None: the whole fleet."""
    device: str = "cpu"
    """Where the agent's networks learn (``learning.batched.DEVICES``): a placement, not a hyperparameter."""

    @classmethod
    def from_env(cls, env) -> FleetSpec:
        """The spec of a fleet env that describes itself as plain data (``env.agent_spec()``: n_agents,
        obs_dim, n_actions, layout, airframes, hover_energy_j, penalty_weight; velocity_unit and
        least_energy_speed, each (U,) m/s, action_table and velocity_step, when it has them)."""
        from learning.skills import SkillContext

        d = env.agent_spec()
        context = SkillContext(hover_energy_j=d["hover_energy_j"], penalty_weight=d["penalty_weight"])
        speed_scale = None
        if "least_energy_speed" in d:
            speed_scale = np.asarray(d["velocity_unit"], float) / np.asarray(d["least_energy_speed"], float)
        optional = {k: np.asarray(d[k], float) for k in ("action_table", "velocity_step") if k in d}
        if "fleet_rows" in d:
            from learning.batched import FleetRows

            optional["rows"] = FleetRows(**d["fleet_rows"])
        return cls(env=env, n_agents=int(d["n_agents"]), obs_dim=int(d["obs_dim"]), n_actions=int(d["n_actions"]),
                   layout=d["layout"], airframes=np.asarray(d["airframes"]), skill_context=context,
                   speed_scale=speed_scale, **optional)


@dataclass(frozen=True)
class Algorithm:
    """How to build one learning algorithm's fleet agent."""

    build: Callable[..., Any]
    """``build(spec, config, seed, skills_dir) -> FleetAgent``; with ``sharing`` and ``schedule`` (and
    ``n_step``) keywords when :attr:`sharing` (and :attr:`n_step`) say it has them."""
    config_type: type | None = None
    """The dataclass of its hyperparameters (train.py's ``--<algo>.*`` flags); None: it has none."""
    default_config: Callable[[], Any] | None = None
    """Its default hyperparameters (default: ``config_type()``)."""
    federates: str | None = None
    """The network train.py's --federation shares (e.g. "the SAC actor"); None: it cannot be federated."""
    sharing: tuple[str, ...] = ()
    """The --sharing modes it has; empty: its own learner decides (Stable-Baselines3's: one policy for the fleet)."""
    n_step: bool = False
    """Whether it learns from n-step returns."""
    new_airframes: bool = False
    """Whether its shared network can fly other airframes from one episode to the next (``set_airframes``)."""
    # What its hyperparameters hold that train.py's checks read, declared rather than probed for, so that
    # a field of the same name in another algorithm's config means nothing to them until it says so.
    bf16: bool = False
    """Whether its config's ``bf16`` runs its matrix multiplies in bf16 (what --precision sets)."""
    outcome_head: bool = False
    """Whether its config's ``outcome_head`` picks the head of --sharing shared-outcome's networks."""
    replay_size: bool = False
    """Whether its config's ``buffer_size`` is the entries of each replay ring (train.py checks the rings
    fit the machine's memory)."""
    rollout: bool = False
    """Whether its config's ``n_steps`` is the length of an on-policy rollout (train.py: it must divide
    the horizon)."""
    skill_set: bool = False
    """Whether it flies skills and its builder takes their names (``skills``)."""

    def __post_init__(self):
        declared = {"bf16": self.bf16, "outcome_head": self.outcome_head, "buffer_size": self.replay_size,
                    "n_steps": self.rollout}
        wanted = [k for k, on in declared.items() if on]
        if not wanted:
            return
        fields = set() if self.config_type is None else {f.name for f in dataclasses.fields(self.config_type)}
        missing = [k for k in wanted if k not in fields]
        if missing:
            raise ValueError(f"an algorithm declares hyperparameters its config has not: {', '.join(missing)}")

    def make_default(self):
        """The default hyperparameters (None when it has none)."""
        if self.default_config is not None:
            return self.default_config()
        return None if self.config_type is None else self.config_type()


ALGORITHMS: dict[str, Algorithm] = {}
"""Algorithm name -> :class:`Algorithm`: what train.py's --algo offers and checkpoints name."""


def register(name: str, entry: Algorithm) -> None:
    """Offer ``entry`` under ``name`` (replacing an earlier one of that name)."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"an algorithm's name must be a non-empty string, got {name!r}")
    ALGORITHMS[name] = entry


def algorithm(name: str, flag: str = "--algo") -> Algorithm:
    """The registered algorithm ``name``; ValueError naming ``flag`` and the valid names otherwise."""
    if name not in ALGORITHMS:
        raise ValueError(f"unknown {flag} {name!r}; valid: {', '.join(ALGORITHMS) or 'none'}")
    return ALGORITHMS[name]


def build_agent(name: str, spec: FleetSpec, config, seed: int, skills_dir: Path | None = None,
                sharing: str = DEFAULT_SHARING, schedule=None, n_step: int = 1, skills=None):
    """Algorithm ``name``'s fleet agent; the sharing, schedule, n-step and skill names go to algorithms that
    have them (``skills`` None: the algorithm's own; ValueError for one that flies no skills)."""
    entry = algorithm(name)
    if skills is not None and not entry.skill_set:
        raise ValueError(f"{name} flies no skills; only an algorithm of skills takes a skill set")
    if not entry.sharing:
        return entry.build(spec, config, seed, skills_dir)
    extra = {"n_step": n_step} if entry.n_step else {}
    if skills is not None:
        extra["skills"] = skills
    return entry.build(spec, config, seed, skills_dir, sharing=sharing, schedule=schedule, **extra)


# ------------------------------------------------------------ hyperparameters as JSON
def _json_kind_problem(default, value) -> str | None:
    """What ``value`` should have been to stand for a field whose default is ``default``, or None."""
    def number(v, kinds):
        return isinstance(v, kinds) and not isinstance(v, bool)

    if default is None:
        return None
    if isinstance(default, bool):
        return None if isinstance(value, bool) else "true or false"
    if isinstance(default, int):
        return None if number(value, int) else "an integer"
    if isinstance(default, float):
        return None if number(value, (int, float)) else "a number"
    if isinstance(default, str):
        return None if isinstance(value, str) else "a string"
    if isinstance(default, tuple):
        return None if isinstance(value, (list, tuple)) and all(number(v, int) for v in value) else \
            "a list of integers"
    return None


def config_from_dict(name: str, data: Mapping | None):
    """The hyperparameter dataclass of algorithm ``name`` from its JSON form (lists back to tuples).

    ValueError for a field it does not have, a value of another kind than the
    field's default (a string for a learning rate), or one its own checks refuse.
    """
    entry = algorithm(name)
    kind = entry.config_type
    if kind is None:
        return None
    if data is not None and not isinstance(data, Mapping):
        raise ValueError(f"{name} config is {type(data).__name__}, not a mapping of fields")
    fields = {f.name: f for f in dataclasses.fields(kind)}
    unknown = sorted(set(data or {}) - set(fields))
    if unknown:
        raise ValueError(f"{name} config has no field(s) {', '.join(unknown)}")
    defaults = entry.make_default()
    for k, v in (data or {}).items():
        want = _json_kind_problem(getattr(defaults, k), v)
        if want is not None:
            raise ValueError(f"{name} config field {k!r} is {v!r}, expected {want}")
    return kind(**{k: tuple(v) if isinstance(v, list) else v for k, v in (data or {}).items()})


def float_fields(config) -> list[str]:
    """The fields of a hyperparameter dataclass that hold a float (those whose value is one now, or whose
    type says float): what :func:`check_finite` checks."""
    out = []
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
        if (isinstance(value, float) or "float" in str(kind)) and not isinstance(value, bool):
            out.append(f.name)
    return out


def check_finite(config, flag_prefix: str) -> None:
    """ValueError naming the flag (``flag_prefix`` + the field, dashed) of the first float field of
    ``config`` that is NaN or infinite; None stays allowed where a field takes it."""
    import math

    for name in float_fields(config):
        value = getattr(config, name)
        if value is None:
            continue
        try:
            finite = math.isfinite(float(value))
        except (TypeError, ValueError):
            finite = False
        if not finite:
            raise ValueError(f"{flag_prefix}{name.replace('_', '-')} must be a finite number, got {value!r}")


def config_to_dict(config) -> dict:
    """JSON-able form of a hyperparameter dataclass (None -> {})."""
    return {} if config is None else dataclasses.asdict(config)


# ------------------------------------------------------------ pretrained skills
def skill_file(skills_dir: str | Path, name: str) -> Path:
    """Where scripts/pretrain_skills.py writes skill ``name``'s DSN."""
    return Path(skills_dir) / f"skill_{name}.pt"


def skill_expectation(skill, layout) -> dict:
    """What a skill's DSN checkpoint must have been made for (``layout``: as :meth:`learning.skills.Skill.local_dim`
    takes it)."""
    from learning.shdrln import N_ATOMIC

    return {"kind": "skill_dsn", "skill": skill.name, "parts": list(skill.parts),
            "local_dim": int(skill.local_dim(layout)), "n_actions": N_ATOMIC}


def dsn_fleet(spec: FleetSpec):
    """What ``fleet`` DSNs read of ``spec``'s fleet (``learning.dsn.DsnFleet``); None where the env does not say
    what its actions do."""
    from learning.dsn import DsnFleet

    if spec.action_table is None or spec.velocity_step is None:
        return None
    return DsnFleet(spec.airframes, spec.velocity_step, spec.action_table)


def load_skill_dsns(skills_dir: str | Path, skills, layout) -> dict:
    """skill name -> DSN weights from ``skills_dir``; CheckpointError (one line) for a missing or wrong file."""
    from learning.checkpoint import load_checkpoint

    out = {}
    for skill in skills:
        state, _ = load_checkpoint(skill_file(skills_dir, skill.name), skill_expectation(skill, layout))
        out[skill.name] = state["dsn"]
    return out


# ------------------------------------------------------------ the built-in algorithms
def _sharing(spec: FleetSpec, sharing: str) -> dict:
    """The agents' sharing arguments: a shared network reads every UAV's airframe numbers."""
    out = {"sharing": sharing, "airframes": spec.airframes if is_shared(sharing) else None}
    if sharing == SPEED_SHARING:
        if spec.speed_scale is None or "velocity" not in spec.layout:
            raise ValueError("--sharing shared-speed needs an env whose observation has a velocity part and that "
                             "gives each UAV's least-energy speed (agent_spec's least_energy_speed)")
        out["speed"] = (spec.layout["velocity"], spec.speed_scale)
    if sharing == OUTCOME_SHARING:
        if spec.action_table is None or spec.velocity_step is None or "velocity" not in spec.layout:
            raise ValueError("--sharing shared-outcome needs an env whose observation has a velocity part and that "
                             "says what each action does to it (agent_spec's action_table and velocity_step)")
        out["outcome"] = (spec.layout["velocity"], spec.action_table, spec.velocity_step)
    return out


#: The agents that can fly a shard of a fleet (FleetSpec.rows).
SHARDABLE = ("SacAgent",)


def _rows(spec: FleetSpec, class_name: str) -> dict:
    """The ``rows`` keyword of a shard's agent; ValueError for an agent that cannot fly one."""
    if spec.rows is None:
        return {}
    if class_name not in SHARDABLE:
        raise ValueError(f"{class_name} cannot fly a shard of a fleet (its draws are not made per UAV row)")
    return {"rows": spec.rows}


def _build_flat(class_name: str):
    """The builder of a flat agent class of learning.agents (SacAgent, D3qnAgent): the same arguments for both."""
    def build(spec: FleetSpec, config, seed: int, skills_dir: Path | None, sharing: str = DEFAULT_SHARING,
              schedule=None, n_step: int = 1):
        import learning.agents

        return getattr(learning.agents, class_name)(spec.n_agents, spec.obs_dim, spec.n_actions, config, seed,
                                                    schedule=schedule, n_step=n_step, **_sharing(spec, sharing),
                                                    **_rows(spec, class_name), device=spec.device)
    return build


def _build_shdrln(spec: FleetSpec, config, seed: int, skills_dir: Path | None, sharing: str = DEFAULT_SHARING,
                  schedule=None, skills=None):
    from learning.outcome import DEFAULT_OUTCOME_HEAD
    from learning.shdrln import ShdrlnAgent
    from learning.skills import skill_set

    if config.outcome_head != DEFAULT_OUTCOME_HEAD:
        raise ValueError(f"outcome head {config.outcome_head!r}: SHDRLN's SPN scores skill indices and has no "
                         "outcome head")
    skills = skill_set(skills)
    agent = ShdrlnAgent(spec.n_agents, spec.layout, config, skills, context=spec.skill_context, seed=seed,
                        schedule=schedule, rows=spec.rows, device=spec.device, dsn_fleet=dsn_fleet(spec),
                        **_sharing(spec, sharing))
    # A checkpoint carries its DSNs: only a new run reads them from skills_dir.
    if skills_dir is not None:
        from learning.checkpoint import CheckpointError

        try:
            agent.load_skills(load_skill_dsns(skills_dir, skills, spec.layout))
        except ValueError as e:  # a DSN that does not fit this fleet: the same one line as a wrong file
            raise CheckpointError(f"{skills_dir}: {e}") from None
    return agent


def _build_ppo(spec: FleetSpec, config, seed: int, skills_dir: Path | None):
    from learning.sb3_fleet import PpoFleetAgent

    return PpoFleetAgent(spec.env, config, seed, device=spec.device)


def _build_dqn(spec: FleetSpec, config, seed: int, skills_dir: Path | None):
    from learning.sb3_fleet import DqnFleetAgent

    return DqnFleetAgent(spec.env, config, seed, device=spec.device)


def _register_builtin() -> None:
    from learning.d3qn import D3qnConfig
    from learning.sac import SacConfig
    from learning.sb3_fleet import DqnConfig, PpoConfig
    from learning.shdrln import DEFAULT_SPN_CONFIG

    # SHDRLN's SPN is a SacConfig's SAC: its outcome_head is there to be refused (it scores skill indices).
    register("shdrln", Algorithm(_build_shdrln, SacConfig, lambda: dataclasses.replace(DEFAULT_SPN_CONFIG),
                                 federates="the SPN",
                                 sharing=tuple(m for m in SHARING if m not in (SPEED_SHARING, OUTCOME_SHARING)),
                                 bf16=True, outcome_head=True, replay_size=True, skill_set=True))
    register("sac", Algorithm(_build_flat("SacAgent"), SacConfig, federates="the SAC actor", sharing=SHARING,
                              n_step=True, new_airframes=True, bf16=True, outcome_head=True, replay_size=True))
    # D3QN's dueling streams score action indices: it has no outcome-scored networks.
    register("d3qn", Algorithm(_build_flat("D3qnAgent"), D3qnConfig,
                               sharing=tuple(m for m in SHARING if m != OUTCOME_SHARING), n_step=True,
                               new_airframes=True, replay_size=True))
    # Stable-Baselines3's PPO and DQN (learning/sb3_fleet.py): one policy for the fleet, nothing to federate.
    register("ppo", Algorithm(_build_ppo, PpoConfig, rollout=True))
    register("dqn", Algorithm(_build_dqn, DqnConfig, replay_size=True))


_register_builtin()
