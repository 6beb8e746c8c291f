"""SHDRLN (Algorithm 1): a skill policy network over pretrained skill networks, for a whole fleet.

Per UAV j the SPN (discrete SAC over the D skills on the global state s_t^j)
samples a skill d; the skill's DSN (a pretrained, frozen network over the
skill's local state s_{t,d}^j) picks the atomic actions slot by slot until
the skill's termination rule holds for that UAV; the UAV then stores one
skill transition in its S-ER and the SPN picks again. UAVs choose and
finish skills at their own slots, while the fleet is stepped in one env
call: each slot the agent asks the SPN only for the UAVs that need a skill,
and runs each DSN once on the local states of all UAVs currently in it.

S-ER semantics. A skill chosen in state s at slot t and ended after k slots
(its rule, or the episode's end) is stored as (s, d, R, s', k) with

    R = r_t + gamma r_{t+1} + ... + gamma^(k-1) r_{t+k-1}

the eq. (20) env rewards of the slots the skill flew, and s' the state after
its last slot; done is the env's termination (a truncation at the horizon
is a time limit, so the target still bootstraps from s'). The SPN's soft
target then discounts by gamma^k (the SMDP target). One SPN update per slot
once every UAV's S-ER holds ``warmup`` skill transitions.

The DSNs: one network per skill, shared by the fleet (the intra-skill
policy is common; each UAV's termination uses its own numbers): the paper's
``local`` DSN, a :class:`FleetMLP` with one agent applied to all UAVs' local
states at once, or a ``fleet`` DSN that also reads each UAV's velocity step
and airframe and scores actions by their outcome (:mod:`learning.dsn`).
:class:`SkillLearner` pretrains one by discrete SAC on atomic actions with
the skill's reward (:mod:`learning.skills`), fed every UAV's experience.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence

import numpy as np
import torch

from learning.batched import FleetMLP, keep_freed_memory
from learning.dsn import (
    FLEET_STEP_COLUMN,
    FLEET_VELOCITY,
    DsnFleet,
    DsnInput,
    dsn_dims,
    dsn_from_state,
    dsn_kind,
    dsn_state,
    fleet_dsn_spec,
)
from learning.outcome import DEFAULT_OUTCOME_HEAD, outcome_network
from learning.protocols import SacDecisionAgent, SkillAgent
from learning.replay import FleetReplay, SkillReplay
from learning.sac import FleetDiscreteSAC, SacConfig
from learning.schedule import UpdateSchedule
from learning.sharing import DEFAULT_SHARING, AirframeInput
from learning.skills import Skill, SkillContext, SkillSet

__all__ = ["ShdrlnAgent", "SkillLearner", "SkillTraining", "N_ATOMIC", "dsn_from_state", "obs_dim_of"]

N_ATOMIC = 17
"""Atomic actions: zero, and 8 directions x {0.5, 1} alpha_c."""


def obs_dim_of(layout: Mapping[str, slice]) -> int:
    """Length of the observation vector a name -> slice layout describes."""
    return max(s.stop for s in layout.values())


def _sample(logits: torch.Tensor, greedy: bool, generator: torch.Generator) -> torch.Tensor:
    """(N, A) logits -> (N,) actions: argmax, or a draw from the softmax."""
    if greedy:
        return logits.argmax(-1)
    return torch.multinomial(torch.softmax(logits, -1), 1, generator=generator).squeeze(-1)


class SkillLearner:
    """Pretrains one skill's DSN by discrete SAC on atomic actions with the skill's reward.

    One network (a FleetDiscreteSAC with one agent) learns from every UAV's
    experience: each slot all U transitions (local state, atomic action,
    skill reward, next local state) are stored, per UAV in its own ring of
    ``ceil(buffer_size / U)``, and an update samples ``ceil(batch_size / U)``
    from each ring (every UAV equally represented) as one batch. Updates
    start once ``warmup`` transitions are stored in all, one per slot.

    The skill's termination rule is tracked per UAV (``steps`` restart when a
    run ends; the statistics count runs), but the target bootstraps through
    it: termination returns control to the SPN, it does not end the value of
    what the skill does (reading it as terminal would teach skills 1-2 to
    stay just short of their 75 % goal, since every slot's reward is >= 0).

    Args:
        skill: the skill to learn.
        layout: the observation layout (name -> slice).
        n_uavs: U, UAVs feeding experience.
        config: the SAC hyperparameters (its ``outcome_head`` only for a ``fleet`` DSN).
        seed: seeds the networks, the replay's sampling and action sampling.
        fleet: the fleet's airframes, velocity steps and action table: the DSN is then a ``fleet``
            one (:mod:`learning.dsn`), scoring actions by their outcome; None: the paper's ``local`` DSN.
        schedule: when updates happen once warm (default one per slot).
    """

    def __init__(self, skill: Skill, layout: Mapping[str, slice], n_uavs: int, config: SacConfig | None = None,
                 seed: int = 0, fleet: DsnFleet | None = None, schedule: UpdateSchedule | None = None):
        if int(n_uavs) < 1:
            raise ValueError(f"n_uavs must be >= 1, got {n_uavs!r}")
        self.skill, self.layout, self.n_uavs = skill, layout, int(n_uavs)
        self.sac_config = config or SacConfig()
        self.seed = int(seed)
        self.schedule = schedule if schedule is not None else UpdateSchedule()
        self.warm_slots = 0
        kind = "local" if fleet is None else "fleet"
        self.inputs = DsnInput(skill.indices(self.layout), self.layout, kind, fleet)
        if fleet is not None and len(fleet.airframes) != self.n_uavs:
            raise ValueError(f"the fleet's airframes have {len(fleet.airframes)} rows for {self.n_uavs} UAVs")
        network = FleetMLP
        if fleet is None and self.sac_config.outcome_head != DEFAULT_OUTCOME_HEAD:
            raise ValueError(f"outcome head {self.sac_config.outcome_head!r} goes with a fleet DSN (one that reads "
                             "each UAV's velocity step); the paper's local DSN scores action indices")
        if fleet is not None:
            network = outcome_network(fleet.action_table, FLEET_VELOCITY, FLEET_STEP_COLUMN,
                                      head=self.sac_config.outcome_head)
        dim = self.inputs.dim
        self.sac = FleetDiscreteSAC(1, dim, N_ATOMIC, self.sac_config, seed, network=network)
        if fleet is not None:  # what rebuilds it, as learning.dsn.build_fleet_dsn tags the DSNs it builds
            self.sac.actor.dsn_spec = fleet_dsn_spec(dim, self.sac_config.hidden, self.sac_config.outcome_head,
                                                     fleet.action_table)
        cap = math.ceil(self.sac_config.buffer_size / self.n_uavs)
        self.replay = FleetReplay(self.n_uavs, cap, dim, seed=seed + 1)
        self.per_uav_batch = math.ceil(self.sac_config.batch_size / self.n_uavs)
        self._gen = torch.Generator().manual_seed(seed + 2)
        self.steps = np.zeros(self.n_uavs, np.int64)
        self.runs = 0
        self.run_slots = 0

    def reset(self, obs: np.ndarray) -> None:
        """Episode start: every UAV starts a new run of the skill."""
        self.steps[:] = 0

    def network(self) -> FleetMLP:
        """The DSN being trained (the SAC actor, one agent): logits over atomic actions."""
        return self.sac.actor

    def dsn_state(self) -> dict:
        """The DSN's weights (what ShdrlnAgent.load_skill takes): a plain ``nn.Sequential`` map for a
        ``local`` DSN, the weights with their spec for a ``fleet`` one."""
        if self.inputs.fleet is None:
            return self.sac.actor.agent_state(0)
        return dsn_state(self.sac.actor)

    @torch.no_grad()
    def act(self, obs: np.ndarray, greedy: bool = False) -> np.ndarray:
        """(U,) atomic actions of every UAV from its DSN input."""
        local = torch.as_tensor(self.inputs(obs), dtype=torch.float32)
        probs = self.sac.probs(local.unsqueeze(0))[0]
        if greedy:
            return probs.argmax(-1).numpy()
        return torch.multinomial(probs, 1, generator=self._gen).squeeze(-1).numpy()

    def observe(self, obs, action, next_obs, info, context: SkillContext, terminated=None) -> dict[str, float]:
        """Store every UAV's transition under the skill's reward; one update once warm.

        Returns the update's losses (once warm), the mean skill reward and the
        number of skill runs that ended this slot.
        """
        reward = self.skill.reward(obs, next_obs, info, self.layout, context)
        done = np.zeros(self.n_uavs) if terminated is None else np.asarray(terminated, np.float64)
        self.replay.add(self.inputs(obs), np.asarray(action, np.int64), reward, self.inputs(next_obs), done)
        self.steps += 1
        ended = self.skill.done(self.steps, next_obs, info, self.layout, context)
        self.runs += int(ended.sum())
        self.run_slots += int(self.steps[ended].sum())
        self.steps[ended] = 0
        out = {"skill_reward": float(reward.mean()), "runs_ended": float(ended.sum())}
        if self.replay.sizes().sum() >= self.sac_config.warmup:
            out.update(self.schedule.round(self.warm_slots, self._update))
            self.warm_slots += 1
        return out

    def _update(self) -> dict[str, float]:
        batch = self.replay.sample(self.per_uav_batch)
        # U rings of b samples -> one agent's batch of U * b.
        batch = {k: v.reshape(1, -1, *v.shape[2:]) for k, v in batch.items()}
        return self.sac.update(batch)

    def mean_run_slots(self) -> float:
        """Mean length of the skill's completed runs so far (slots); 0 before any."""
        return self.run_slots / self.runs if self.runs else 0.0

    def state_dict(self) -> dict:
        return {"sac": self.sac.state_dict(), "replay": self.replay.state_dict(), "rng": self._gen.get_state(),
                "steps": self.steps.copy(), "runs": self.runs, "run_slots": self.run_slots,
                "warm_slots": self.warm_slots}

    def load_state_dict(self, d: Mapping) -> None:
        self.sac.load_state_dict(d["sac"])
        self.replay.load_state_dict(d["replay"])
        self._gen.set_state(d["rng"])
        self.steps[:] = np.asarray(d["steps"])
        self.runs, self.run_slots = int(d["runs"]), int(d["run_slots"])
        self.warm_slots = int(d.get("warm_slots", 0))

    def config(self) -> dict:
        out = {"skill": self.skill.name, "parts": list(self.skill.parts), "max_slots": self.skill.max_slots,
               "n_uavs": self.n_uavs, "seed": self.seed, "sac": _jsonable(dataclasses.asdict(self.sac_config))}
        if self.inputs.fleet is not None or not self.schedule.is_default:
            out.update(dsn_input=self.inputs.kind, **self.schedule.as_dict())
        return out


class SkillTraining:
    """A :class:`SkillLearner` as a fleet agent (``learning.loop``'s actor): its skill reward reads the
    fleet's :class:`SkillContext`, fixed for the run, and ignores the env's reward."""

    def __init__(self, learner: SkillLearner, context: SkillContext):
        self.learner, self.context = learner, context

    def reset(self, obs: np.ndarray) -> None:
        self.learner.reset(obs)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.learner.act(obs)

    def observe(self, obs, action, reward, next_obs, terminated, truncated, info) -> dict[str, float]:
        return self.learner.observe(obs, action, next_obs, info, self.context, terminated)


def _jsonable(d: dict) -> dict:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


class SkillAlonePolicy:
    """One skill's DSN flying the whole fleet on its own, greedily (the paper's
    Table III rows of each skill alone); the skill restarts as soon as it ends.

    Args:
        skill: the :class:`~learning.skills.Skill`.
        layout: the observation layout (name -> slice).
        dsn_state: the DSN's weights (as :func:`dsn_from_state` takes them).
        fleet: what a ``fleet`` DSN reads of the fleet (:class:`~learning.dsn.DsnFleet`).
    """

    def __init__(self, skill: Skill, layout, dsn_state: Mapping, fleet: DsnFleet | None = None):
        self.skill, self.layout = skill, layout
        self.net = dsn_from_state(dsn_state).requires_grad_(False)
        self.inputs = _dsn_input(skill, layout, self.net, fleet)

    def reset(self) -> None:
        pass

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        local = torch.as_tensor(self.inputs(obs))
        return self.net(local.unsqueeze(0))[0].argmax(-1).numpy()


def _dsn_input(skill: Skill, layout, net, fleet: DsnFleet | None) -> DsnInput:
    """The input of DSN ``net`` for ``skill``, checked against the network: ValueError naming the skill."""
    kind = dsn_kind(net)
    if kind == "fleet":
        if fleet is None:
            raise ValueError(f"the DSN for skill {skill.name!r} reads the fleet's airframes and velocity steps; "
                             "this agent was given none")
        table = np.asarray(net.dsn_spec["action_table"], np.float32)
        if table.shape != fleet.action_table.shape or not np.allclose(table, fleet.action_table, atol=1e-6):
            raise ValueError(f"the DSN for skill {skill.name!r} was trained on another action table")
    inputs = DsnInput(skill.indices(layout), layout, kind, fleet if kind == "fleet" else None)
    dims = dsn_dims(net)
    if dims[0] != inputs.dim or dims[-1] != N_ATOMIC:
        what = "local state" if kind == "local" else "fleet input"
        raise ValueError(f"DSN for skill {skill.name!r} maps {dims[0]} -> {dims[-1]}; it must map its "
                         f"{what} ({inputs.dim}) -> {N_ATOMIC} atomic actions")
    return inputs


DEFAULT_SPN_CONFIG = SacConfig(warmup=128)
"""The SPN's SAC settings: the paper's, with a warm-up of 128 skill transitions
per UAV (a skill spans several slots, so the flat agents' 1,000 would wait for
many episodes; docs/learning.md)."""


class ShdrlnAgent(SacDecisionAgent, SkillAgent):
    """SHDRLN for a fleet of U UAVs: one batched SPN, shared frozen DSNs, per-UAV S-ER.

    Implements the FleetAgent protocol (reset, act, observe, state_dict,
    load_state_dict, config). ``act`` must be followed by ``observe`` every
    slot, also in evaluation: ``observe`` advances the skills. Set
    ``training = False`` to keep the bookkeeping but store and learn nothing.

    Args:
        n_uavs: U.
        layout: the observation layout (name -> slice).
        config: the SPN's SAC settings (default :data:`DEFAULT_SPN_CONFIG`).
        skills: the skills (default: the six of section V-C).
        dsn_hidden: hidden widths of the DSNs until pretrained weights are loaded
            (loading takes the widths from the weights).
        context: what the termination rules need besides obs and info
            (default: no hover energies, phi_4 = 1.2).
        seed: seeds the SPN, the S-ER's sampling, the initial DSNs and DSN sampling.
        dsn_greedy: DSNs take their most likely action instead of sampling.
        sharing: ``independent`` (an SPN and an S-ER ring per UAV, Algorithm 1) or
            ``shared`` (one SPN reading each UAV's state and airframe, one ring).
        airframes: (U, F) airframe numbers the shared SPN reads.
        schedule: when SPN updates happen (default one per slot).
        rows: the UAVs are these rows of a larger fleet (``learning.batched.FleetRows``): a shard, which
            needs ``config.shardable`` and independent networks; its draws are the whole fleet's, its
            rows kept, so it learns exactly what those UAVs learn in the whole fleet.
        device: where the SPN learns (:class:`~learning.sac.FleetDiscreteSAC`'s).
        dsn_fleet: what ``fleet`` DSNs read of the fleet (:mod:`learning.dsn`); None: only ``local`` DSNs load.
    """

    name = "shdrln"
    #: Statistics of observe() that are sums over the UAVs (the others are means).
    SUMMED_STATS = ("skills_ended",)

    def __init__(self, n_uavs: int, layout: Mapping[str, slice], config: SacConfig | None = None,
                 skills: SkillSet | None = None, dsn_hidden: Sequence[int] = (256, 256, 256),
                 context: SkillContext | None = None, seed: int = 0, dsn_greedy: bool = False,
                 sharing: str = DEFAULT_SHARING, airframes=None,
                 schedule: UpdateSchedule | None = None, rows=None, device: str = "cpu",
                 dsn_fleet: DsnFleet | None = None):
        if int(n_uavs) < 1:
            raise ValueError(f"n_uavs must be >= 1, got {n_uavs!r}")
        if rows is not None and not ((config or DEFAULT_SPN_CONFIG).shardable and sharing == DEFAULT_SHARING):
            raise ValueError("a shard of a fleet (rows) needs the shardable draws (config.shardable) and "
                             f"independent networks; got shardable={(config or DEFAULT_SPN_CONFIG).shardable}, "
                             f"sharing {sharing!r}")
        self.fleet_rows = rows
        self.n_uavs, self.layout = int(n_uavs), layout
        # A copy: SacConfig is mutable, and the default is shared.
        keep_freed_memory()  # the SPN's fleet update re-faults its freed blocks otherwise
        self.sac_config = dataclasses.replace(config or DEFAULT_SPN_CONFIG)
        self.skills = skills if skills is not None else SkillSet()
        self.context = context or SkillContext()
        self.seed, self.dsn_greedy, self.training = int(seed), bool(dsn_greedy), True
        self.obs_dim = obs_dim_of(self.layout)
        self.gamma = float(self.sac_config.gamma)
        self.inputs = AirframeInput(sharing, airframes, self.n_uavs)
        self.schedule = schedule if schedule is not None else UpdateSchedule()
        nets, spn_dim = self.inputs.n_networks(self.n_uavs), self.obs_dim + self.inputs.extra_dim
        # The SPN learns on ``device``; the frozen DSNs act on the CPU (a few small forwards a slot).
        self.spn = FleetDiscreteSAC(nets, spn_dim, len(self.skills), self.sac_config, seed, rows=rows, device=device)
        self.replay = SkillReplay(nets, self.sac_config.buffer_size, spn_dim, seed=seed + 1,
                                  shared_by=self.n_uavs if self.inputs.shared else None, rows=rows)
        self.warm_slots = 0  # slots observed with a warm S-ER: the update schedule's clock
        self.slots_seen = 0  # training slots observed: the shardable warm-up's clock
        # By then every UAV has finished ``warmup`` skills, each of at most max_slots slots.
        self.warm_at = self.sac_config.warmup * max(s.max_slots for s in self.skills)
        g = torch.Generator().manual_seed(seed + 3)
        self.dsns = [FleetMLP(1, dim, N_ATOMIC, tuple(dsn_hidden), generator=g).requires_grad_(False)
                     for dim in self.skills.local_dims(self.layout)]
        if dsn_fleet is not None and len(dsn_fleet.airframes) != self.n_uavs:
            raise ValueError(f"dsn_fleet has {len(dsn_fleet.airframes)} airframes for {n_uavs} UAVs")
        self.dsn_fleet = dsn_fleet
        self.dsn_inputs = [DsnInput(s.indices(self.layout), self.layout) for s in self.skills]
        self._gen = torch.Generator().manual_seed(seed + 2)
        self._fused: tuple[FleetMLP, torch.Tensor] | None = None
        u = self.n_uavs
        self.skill = np.zeros(u, np.int64)        # current skill of each UAV
        self.active = np.zeros(u, bool)           # a skill is running
        self.steps = np.zeros(u, np.int64)        # slots flown in it so far
        self.ret = np.zeros(u, np.float64)        # sum of gamma^k r_k so far
        self.start_obs = np.zeros((u, spn_dim), np.float32)  # the SPN's input s where it was chosen
        self.usage = np.zeros((u, len(self.skills)), np.int64)    # skills chosen this episode

    # ------------------------------------------------------------- DSNs
    def load_skill(self, skill: int | str, state: Mapping[str, torch.Tensor]) -> None:
        """Install a pretrained DSN (weights as :func:`dsn_from_state` takes) for one skill."""
        d = self.skills.index(skill) if isinstance(skill, str) else int(skill)
        net = dsn_from_state(state)
        if self.fleet_rows is not None and dsn_kind(net) != "local":
            raise ValueError(f"the DSN for skill {self.skills[d].name!r} is a fleet DSN; a shard of a fleet flies "
                             "local DSNs only (its draws are made for all UAVs at once)")
        self.dsn_inputs[d] = _dsn_input(self.skills[d], self.layout, net, self.dsn_fleet)
        self.dsns[d] = net
        self._fused = None

    def load_skills(self, states: Mapping[str, Mapping] | Sequence[Mapping]) -> None:
        """Install several DSNs: a map skill name -> weights, or one weights map per skill in order."""
        items = states.items() if isinstance(states, Mapping) else enumerate(states)
        for key, state in items:
            self.load_skill(key, state)

    def _fused_dsns(self) -> tuple[FleetMLP, torch.Tensor] | None:
        """All DSNs as one FleetMLP of D agents over zero-padded local states, and the
        (D, width) gather index of each skill's local state into [obs, 0]; None when
        the DSNs' hidden widths differ. One call then runs every skill on every UAV
        (D x U rows), cheaper here than D calls on the UAVs of each skill."""
        if self._fused is None:
            if any(dsn_kind(net) != "local" for net in self.dsns):
                return None
            hidden = {net.dims[1:] for net in self.dsns}
            if len(hidden) != 1:
                return None
            width = max(net.dims[0] for net in self.dsns)
            fused = FleetMLP(len(self.dsns), width, N_ATOMIC, next(iter(hidden))[:-1]).requires_grad_(False)
            index = torch.full((len(self.dsns), width), self.obs_dim, dtype=torch.int64)
            with torch.no_grad():
                fused.weights[0].zero_()
                for d, net in enumerate(self.dsns):
                    n = net.dims[0]
                    fused.weights[0][d, :n] = net.weights[0][0]
                    for layer in range(net.n_layers):
                        if layer:
                            fused.weights[layer][d] = net.weights[layer][0]
                        fused.biases[layer][d] = net.biases[layer][0]
                    index[d, :n] = torch.as_tensor(self.skills[d].indices(self.layout))
            self._fused = (fused, index)
        return self._fused

    # ------------------------------------------------------------- SacDecisionAgent
    def decision_sac(self) -> FleetDiscreteSAC:
        return self.spn

    def decision_replay(self) -> FleetReplay:
        return self.replay

    def replace_decision_sac(self, sac) -> None:
        self.spn = sac

    # ------------------------------------------------------------- FleetAgent
    def reset(self, obs: np.ndarray) -> None:
        """Episode start: every UAV picks a new skill at the next act."""
        self.active[:] = False
        self.usage[:] = 0

    @torch.no_grad()
    def act(self, obs: np.ndarray, greedy: bool = False) -> np.ndarray:
        """(U,) atomic actions: new skills from the SPN where needed, then each skill's DSN."""
        obs = np.asarray(obs, np.float32)
        need = ~self.active
        # Shardable: a draw every slot, so that no UAV's stream depends on when the others pick skills.
        if need.any() or (self.sac_config.shardable and not greedy):
            spn_in = self.inputs(obs)
            chosen = self.spn.act(spn_in, greedy=greedy)
            self.skill[need] = chosen[need]
            self.start_obs[need] = spn_in[need]
            self.steps[need] = 0
            self.ret[need] = 0.0
            self.active[need] = True
            np.add.at(self.usage, (np.flatnonzero(need), self.skill[need]), 1)
        return self._dsn_actions(obs, greedy or self.dsn_greedy)

    def _dsn_actions(self, obs: np.ndarray, greedy: bool) -> np.ndarray:
        fused = self._fused_dsns()
        if fused is not None:
            net, index = fused
            padded = torch.cat([torch.as_tensor(obs), torch.zeros(self.n_uavs, 1)], dim=1)
            logits = net(padded[:, index].transpose(0, 1))  # (D, U, A)
            mine = logits[torch.as_tensor(self.skill), torch.arange(self.n_uavs)]
            if self.fleet_rows is not None and not greedy:
                return self.fleet_rows.multinomial(torch.softmax(mine, -1), self._gen).numpy()
            return _sample(mine, greedy, self._gen).numpy()
        if self.fleet_rows is not None:
            raise ValueError("a shard of a fleet needs local DSNs of one hidden shape (its draws are made for all "
                             "UAVs at once)")
        actions = np.empty(self.n_uavs, np.int64)
        for d in np.unique(self.skill):
            rows = np.flatnonzero(self.skill == d)
            local = torch.as_tensor(self.dsn_inputs[d](obs[rows], rows))
            actions[rows] = _sample(self.dsns[d](local.unsqueeze(0))[0], greedy, self._gen).numpy()
        return actions

    def observe(self, obs, action, reward, next_obs, terminated, truncated, info) -> dict[str, float]:
        """Accumulate the slot's reward into each UAV's skill, store the skills that ended, one SPN update."""
        if not self.active.all():
            raise RuntimeError("observe() needs act() first in every slot")
        terminated, truncated = np.asarray(terminated, bool), np.asarray(truncated, bool)
        weight = 1.0 if self.sac_config.skill_return == "sum" else self.gamma ** self.steps
        self.ret += weight * np.asarray(reward, np.float64)
        self.steps += 1
        ended = self.skills.done(self.skill, self.steps, next_obs, info, self.layout, self.context)
        ended = ended | terminated | truncated
        out = {"skills_ended": float(ended.sum())}
        if self.training and ended.any():
            self.replay.add(self.start_obs, self.skill, self.ret, self.inputs(next_obs), terminated.astype(np.float32),
                            mask=ended, duration=self.steps)
        self.active[ended] = False
        if self.training:
            self.slots_seen += 1
        if self.training and self._warm():
            out.update(self.schedule.round(self.warm_slots,
                                           lambda: self.spn.update(self.replay.sample(self.sac_config.batch_size))))
            self.warm_slots += 1
        return out

    def _warm(self) -> bool:
        """Whether SPN updates have started: at a fixed slot when shardable, else once every S-ER holds warmup."""
        if self.sac_config.shardable:
            return self.slots_seen >= self.warm_at
        return bool(self.replay.sizes().min() >= self.sac_config.warmup)

    # ------------------------------------------------------------- resume
    def state_dict(self) -> dict:
        """Everything for an exact resume: SPN (nets, optimisers, alpha, RNG), S-ER, DSNs, skills in flight."""
        return {"spn": self.spn.state_dict(), "replay": self.replay.state_dict(),
                "dsns": [dsn_state(net) for net in self.dsns], "rng": self._gen.get_state(),
                "skill": self.skill.copy(), "active": self.active.copy(),
                "steps": self.steps.copy(), "ret": self.ret.copy(), "start_obs": self.start_obs.copy(),
                "usage": self.usage.copy(), "training": self.training, "warm_slots": self.warm_slots,
                "slots_seen": self.slots_seen}

    def load_state_dict(self, d: Mapping) -> None:
        self.spn.load_state_dict(d["spn"])
        self.replay.load_state_dict(d["replay"])
        self.load_skills(d["dsns"])
        self._gen.set_state(d["rng"])
        for name in ("skill", "active", "steps", "ret", "start_obs", "usage"):
            getattr(self, name)[...] = np.asarray(d[name])
        self.training = bool(d["training"])
        self.warm_slots = int(d["warm_slots"])
        self.slots_seen = int(d["slots_seen"])

    def policy_state(self) -> dict:
        """What acting needs: the SPNs' actors and the DSNs (no S-ER, critics or optimiser)."""
        return {"spn": self.spn.policy_state(),
                "dsns": [dsn_state(net) for net in self.dsns]}

    def load_policy_state(self, d: Mapping) -> None:
        self.spn.load_policy_state(d["spn"])
        self.load_skills(d["dsns"])

    def config(self) -> dict:
        """JSON-able resolved settings."""
        inputs = [dsn_kind(net) for net in self.dsns]
        # Only fleet DSNs add the key, so the configs of the paper's local DSNs stay as they were.
        kinds = {"dsn_inputs": inputs} if "fleet" in inputs else {}
        return {"algo": self.name, "n_uavs": self.n_uavs, "obs_dim": self.obs_dim, "seed": self.seed,
                "skills": [{"name": s.name, "parts": list(s.parts), "max_slots": s.max_slots} for s in self.skills],
                "dsn_dims": [dsn_dims(net) for net in self.dsns], **kinds, "dsn_greedy": self.dsn_greedy,
                "penalty_weight": self.context.penalty_weight, "sharing": self.inputs.sharing,
                "airframe_features": self.inputs.extra_dim, **self.schedule.as_dict(),
                "spn": _jsonable(dataclasses.asdict(self.sac_config))}
