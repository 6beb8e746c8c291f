"""Stable-Baselines3 on the fleet: the fleet as an SB3 ``VecEnv``, and PPO or DQN as a fleet agent.

:class:`FleetVecEnv` presents a Gymnasium vector env whose U sub-envs (one
per UAV) end their episodes together as an SB3 ``VecEnv`` of U sub-envs,
with SB3's semantics: when an episode ends, ``dones`` is set for every UAV,
``infos[i]["terminal_observation"]`` holds UAV i's last observation,
``infos[i]["TimeLimit.truncated"]`` says the end was a truncation (so SB3
bootstraps its value), ``infos[i]["episode"]`` holds the return and length
(as SB3's Monitor writes them), and the observation returned is the next
episode's first. The next episode is reset with the seed the caller gives
(a ``next_seed(episode)`` hook, or :meth:`FleetVecEnv.queue_episode`), in
the wrapped env of its choice (a ``make_env(episode)`` factory for new
cities every episode): the wrapped env's own next-step autoreset step is
never taken. ``on_slot`` sees every slot (the observation acted on, the
actions, the wrapped env's float64 rewards and its info dict) and
``on_episode_end`` every episode's end, with the wrapped env's
``metrics()`` read before the reset.

:class:`Sb3FleetAgent` (:class:`PpoFleetAgent`, ``ppo``;
:class:`DqnFleetAgent`, ``dqn``) trains one SB3 model, one policy shared by
the whole fleet, on that VecEnv, an episode at a time through SB3's own
``learn(..., reset_num_timesteps=False)`` (:meth:`Sb3FleetAgent.run_episode`):
PPO with ``n_steps`` = the horizon collects exactly one fleet episode and
trains once on it; DQN collects ``train_freq`` slots between its gradient
steps. Its ``state_dict`` holds everything an exact resume needs (policy and
optimiser state_dicts, DQN's replay contents, SB3's counters and
exploration rate, the agent's random streams) as tensors, arrays and plain
data that :mod:`learning.checkpoint` saves without pickle.

This module sees the environment only duck-typed (``num_envs``,
``single_observation_space``, ``single_action_space``, ``horizon``,
``reset``, ``step``, and ``metrics`` where it is a
:class:`learning.protocols.MeasuredEnv`); it never imports ``mjsim``.
"""

from __future__ import annotations

import contextlib
import copy
import random
import time
import warnings
from collections.abc import Callable, Iterator, Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
from stable_baselines3 import DQN, PPO
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.type_aliases import TrainFreq, TrainFrequencyUnit
from stable_baselines3.common.vec_env import VecEnv

from learning.batched import resolve_device
from learning.protocols import MeasuredEnv, SelfCollectingAgent

__all__ = ["FleetEpisode", "FleetVecEnv", "PpoConfig", "DqnConfig", "Sb3FleetAgent", "PpoFleetAgent",
           "DqnFleetAgent"]

SlotHook = Callable[[np.ndarray, np.ndarray, np.ndarray, dict], None]
"""``on_slot(obs, actions, rewards, info)``: the observations (U, D) acted on, the actions (U,), the wrapped
env's rewards (U,) and its info dict of the slot."""


# ------------------------------------------------------------------ the VecEnv
@dataclass
class FleetEpisode:
    """One finished fleet episode, as :class:`FleetVecEnv` saw it."""

    index: int
    """Episodes the adapter started before this one (0 for its first)."""
    seed: int | None
    """The reset seed it started with (None: the wrapped env's own stream)."""
    slots: int
    """Slots it lasted."""
    returns: np.ndarray
    """(U,) each UAV's sum of the wrapped env's rewards (float64)."""
    metrics: dict | None
    """The wrapped env's ``metrics()`` at its end, read before any reset (None if the env has none)."""
    info: dict
    """The wrapped env's info dict of its last slot."""


class FleetVecEnv(VecEnv):
    """A Gymnasium vector env whose sub-envs end together, as a Stable-Baselines3 VecEnv (sub-env i = UAV i).

    Args:
        env: the wrapped vector env (``num_envs``, ``single_observation_space``,
            ``single_action_space``, ``reset(seed=)``, ``step``; ``metrics()`` if it is a
            :class:`~learning.protocols.MeasuredEnv`).
        next_seed: ``next_seed(episode) -> seed``, the reset seed of the adapter's episode
            ``episode`` (0-based), for every episode nothing was queued for. None: episodes
            start only as the caller queues them (:meth:`queue_episode`, :meth:`seed`), and
            :meth:`reset` with nothing queued resets with ``seed=None`` (the wrapped env's stream).
        make_env: ``make_env(episode) -> env``, a new wrapped env for each episode after the first
            (new cities every episode); None keeps ``env``.
        on_slot: called after every slot (see :data:`SlotHook`).
        on_episode_end: called with the :class:`FleetEpisode` at every episode's end, before the reset.

    When an episode ends with no next episode to start (no ``next_seed``, nothing queued),
    the step still reports the end as SB3 expects (``dones``, ``terminal_observation``,
    ``TimeLimit.truncated``) but its observation is the terminal one, there being no next
    episode yet; the adapter refuses to step until :meth:`reset`. SB3 never acts on that
    observation when its ``learn`` call ends with the episode (as :class:`Sb3FleetAgent`'s do).
    """

    def __init__(self, env, next_seed: Callable[[int], int | None] | None = None,
                 make_env: Callable[[int], Any] | None = None, on_slot: SlotHook | None = None,
                 on_episode_end: Callable[[FleetEpisode], None] | None = None):
        self.env = env
        self.next_seed, self.make_env = next_seed, make_env
        self.on_slot, self.on_episode_end = on_slot, on_episode_end
        self.episodes = 0
        """Episodes started so far."""
        self.last_episode: FleetEpisode | None = None
        """The latest finished episode."""
        self._queued: tuple[int | None, Any] | None = None
        self._obs: np.ndarray | None = None
        self._needs_reset = True
        self._seed: int | None = None
        self._returns = np.zeros(env.num_envs)
        self._slots = 0
        self._started = 0.0
        self._actions: np.ndarray | None = None
        # Copies: the model's spaces (and the action space's generator) outlive any one wrapped env.
        super().__init__(int(env.num_envs), copy.deepcopy(env.single_observation_space),
                         copy.deepcopy(env.single_action_space))

    # ------------------------------------------------------------ episodes
    def queue_episode(self, seed: int | None, env=None) -> None:
        """Make the next episode (started by the next reset or autoreset) one of ``env`` (default:
        the current wrapped env) reset with ``seed``."""
        if env is not None:
            self._check_compatible(env)
        self._queued = (seed, env)

    def seed(self, seed: int | None = None) -> list[int | None]:
        """Queue the next episode's reset seed (one seed for the fleet: its sub-envs reset together)."""
        self.queue_episode(seed)
        return [seed] * self.num_envs

    def _check_compatible(self, env) -> None:
        if int(env.num_envs) != self.num_envs:
            raise ValueError(f"the new env has {env.num_envs} sub-envs, this VecEnv {self.num_envs}")
        if env.single_observation_space != self.observation_space or env.single_action_space != self.action_space:
            raise ValueError("the new env's observation or action space differs from this VecEnv's")

    def _begin(self) -> np.ndarray:
        """Start the next episode: the queued one, else the hooks', else the wrapped env's own stream."""
        episode = self.episodes
        if self._queued is not None:
            seed, env = self._queued
            self._queued = None
        else:
            seed = None if self.next_seed is None else self.next_seed(episode)
            env = None if self.make_env is None or episode == 0 else self.make_env(episode)
        if env is not None and env is not self.env:
            self._check_compatible(env)
            self.env = env
        obs, self.reset_infos[0] = self.env.reset(seed=seed)
        for i in range(1, self.num_envs):
            self.reset_infos[i] = {}
        self.episodes += 1
        self._seed = None if seed is None else int(seed)
        self._returns = np.zeros(self.num_envs)
        self._slots = 0
        self._started = time.perf_counter()
        self._needs_reset = False
        self._obs = np.asarray(obs)
        return self._obs.copy()

    # ------------------------------------------------------------ SB3 API
    def reset(self) -> np.ndarray:
        return self._begin()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        if self._needs_reset:
            raise RuntimeError("FleetVecEnv: the episode ended and no next one was queued; call reset() first")
        actions, self._actions = self._actions, None
        obs, reward, terminated, truncated, info = self.env.step(actions)
        reward = np.asarray(reward, np.float64)
        acted_on = self._obs
        self._obs = np.asarray(obs)
        self._returns += reward
        self._slots += 1
        if self.on_slot is not None:
            self.on_slot(acted_on, actions, reward, info)
        terminated, truncated = np.asarray(terminated, bool), np.asarray(truncated, bool)
        dones = terminated | truncated
        if dones.any() and not dones.all():
            raise ValueError("FleetVecEnv needs sub-envs that end their episodes together; "
                             f"sub-envs {np.flatnonzero(dones).tolist()} of {self.num_envs} ended alone")
        infos = self._per_env(info)
        next_obs = self._obs.copy()
        if dones[0]:
            metrics = self.env.metrics() if isinstance(self.env, MeasuredEnv) else None
            seconds = time.perf_counter() - self._started
            for i, d in enumerate(infos):
                d["terminal_observation"] = self._obs[i].copy()
                d["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                d["episode"] = {"r": float(self._returns[i]), "l": self._slots, "t": round(seconds, 6)}
            self.last_episode = FleetEpisode(self.episodes - 1, self._seed, self._slots, self._returns.copy(),
                                             metrics, info)
            if self.on_episode_end is not None:
                self.on_episode_end(self.last_episode)
            if self._queued is not None or self.next_seed is not None:
                next_obs = self._begin()
            else:
                self._needs_reset = True
        return next_obs, reward.astype(np.float32), dones, infos

    def _per_env(self, info: dict) -> list[dict]:
        """SB3's infos: one dict per sub-env, holding its entry of every per-sub-env array of ``info``."""
        n = self.num_envs
        per = {k: v for k, v in info.items() if isinstance(v, np.ndarray) and v.ndim and len(v) == n}
        shared = {k: v for k, v in info.items() if k not in per}
        return [{**shared, **{k: v[i] for k, v in per.items()}} for i in range(n)]

    def close(self) -> None:
        self.env.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        """The wrapped env's attribute, once per sub-env asked for (they share one env)."""
        return [getattr(self.env, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self.env, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        """Calls the wrapped env's method once; its result stands for every sub-env asked for."""
        result = getattr(self.env, method_name)(*method_args, **method_kwargs)
        return [result] * len(self._indices(indices))

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [isinstance(self.env, wrapper_class)] * len(self._indices(indices))

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, (int, np.integer)):
            return [int(indices)]
        return list(indices)


# ------------------------------------------------------------ hyperparameters
def _positive(cfg, *names: str) -> None:
    for name in names:
        v = getattr(cfg, name)
        if isinstance(v, bool) or not float(v) > 0:
            raise ValueError(f"{name} must be positive, got {v!r}")


def _in_unit(cfg, *names: str) -> None:
    for name in names:
        v = getattr(cfg, name)
        if not 0.0 <= float(v) <= 1.0:
            raise ValueError(f"{name} must be in [0, 1], got {v!r}")


def _widths(cfg) -> None:
    cfg.net_arch = tuple(int(h) for h in cfg.net_arch)
    if not cfg.net_arch or min(cfg.net_arch) < 1:
        raise ValueError(f"net_arch must hold positive widths, one layer at least; got {cfg.net_arch!r}")


@dataclass
class PpoConfig:
    """Hyperparameters of Stable-Baselines3's PPO on the fleet: SB3's defaults, but ``n_steps``."""

    learning_rate: float = 3e-4
    """Adam learning rate (constant)."""
    n_steps: int | None = None
    """Slots per rollout (each of U sub-envs): PPO trains on every n_steps x U transitions. None: the
    horizon, so that one rollout is one fleet episode; train.py needs a divisor of the horizon."""
    batch_size: int = 64
    """Minibatch size (transitions) of each gradient step."""
    n_epochs: int = 10
    """Passes over the rollout per training round."""
    gamma: float = 0.99
    """Discount per slot."""
    gae_lambda: float = 0.95
    """GAE's lambda (bias-variance trade-off of the advantages)."""
    clip_range: float = 0.2
    """PPO's clipping of the probability ratio (constant)."""
    clip_range_vf: float | None = None
    """Clipping of the value function's change (None: no clipping)."""
    normalize_advantage: bool = True
    """Normalise the advantages of each minibatch."""
    ent_coef: float = 0.0
    """Weight of the entropy bonus in the loss."""
    vf_coef: float = 0.5
    """Weight of the value loss in the loss."""
    max_grad_norm: float = 0.5
    """Gradient clipping norm."""
    target_kl: float | None = None
    """Stop a round's epochs early once the approximate KL to the old policy exceeds this (None: never)."""
    net_arch: tuple[int, ...] = (64, 64)
    """Hidden widths of the policy network and of the separate value network (tanh, SB3's MlpPolicy)."""

    def __post_init__(self):
        _positive(self, "learning_rate", "clip_range", "max_grad_norm")
        _in_unit(self, "gamma", "gae_lambda")
        for name in ("batch_size", "n_epochs"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)!r}")
        if self.normalize_advantage and self.batch_size < 2:
            raise ValueError("batch_size must be at least 2 to normalise advantages")
        if self.n_steps is not None and int(self.n_steps) < 1:
            raise ValueError(f"n_steps must be a positive integer or None, got {self.n_steps!r}")
        for name in ("clip_range_vf", "target_kl"):
            if getattr(self, name) is not None:
                _positive(self, name)
        for name in ("ent_coef", "vf_coef"):
            if not float(getattr(self, name)) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        _widths(self)


@dataclass
class DqnConfig:
    """Hyperparameters of Stable-Baselines3's DQN on the fleet: SB3's defaults. Counts of steps are of
    transitions, as SB3 counts them: U per slot."""

    learning_rate: float = 1e-4
    """Adam learning rate (constant)."""
    buffer_size: int = 1_000_000
    """Replay capacity (transitions of the whole fleet)."""
    learning_starts: int = 100
    """Transitions collected (uniformly random actions) before learning starts."""
    batch_size: int = 32
    """Transitions per gradient step."""
    tau: float = 1.0
    """Target network update coefficient (1: a hard copy)."""
    gamma: float = 0.99
    """Discount per slot."""
    train_freq: int = 4
    """Slots between two rounds of gradient steps. Counted within an episode: a horizon it does not divide
    ends with a shorter collection, trained like the others (train.py calls learn once per episode)."""
    gradient_steps: int = 1
    """Gradient steps per round (-1: as many as slots collected)."""
    target_update_interval: int = 10_000
    """Transitions between two target network updates."""
    exploration_fraction: float = 0.1
    """Fraction of the training (see schedule_episodes) over which epsilon decays."""
    exploration_initial_eps: float = 1.0
    """Initial epsilon of the epsilon-greedy exploration."""
    exploration_final_eps: float = 0.05
    """Final epsilon."""
    max_grad_norm: float = 10.0
    """Gradient clipping norm."""
    net_arch: tuple[int, ...] = (64, 64)
    """Hidden widths of the Q network (ReLU, SB3's MlpPolicy)."""
    schedule_episodes: int = 50
    """Episodes over which SB3's training progress runs from 1 to 0 (exploration_fraction is a fraction of
    it), as if one learn call of schedule_episodes x horizon x U transitions trained the whole run: train.py
    calls learn once per episode, so SB3 would otherwise take each episode for the whole training."""

    def __post_init__(self):
        _positive(self, "learning_rate", "max_grad_norm")
        _in_unit(self, "tau", "gamma", "exploration_fraction", "exploration_initial_eps", "exploration_final_eps")
        for name in ("buffer_size", "batch_size", "train_freq", "target_update_interval", "schedule_episodes"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)!r}")
        if int(self.learning_starts) < 0:
            raise ValueError(f"learning_starts must be >= 0, got {self.learning_starts!r}")
        if int(self.gradient_steps) < -1:
            raise ValueError(f"gradient_steps must be >= -1, got {self.gradient_steps!r}")
        _widths(self)


# --------------------------------------------------------------- the models
class _Rounds:
    """Keeps each training round's ``train/*`` records (SB3's logger keeps only the last)."""

    rounds: list[dict[str, float]]

    def _keep_round(self) -> None:
        values = self.logger.name_to_value
        self.rounds.append({k[len("train/"):]: float(v) for k, v in values.items() if k.startswith("train/")})


class _FleetPPO(_Rounds, PPO):
    def train(self) -> None:
        super().train()
        self._keep_round()


class _FleetDQN(_Rounds, DQN):
    #: Transitions SB3's progress runs over (instead of one learn call's).
    schedule_timesteps: int | None = None

    def _setup_learn(self, *args, **kwargs):
        total, callback = super()._setup_learn(*args, **kwargs)
        if self.schedule_timesteps is not None:
            self._total_timesteps = self.schedule_timesteps
        return total, callback

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        super().train(gradient_steps, batch_size)
        self._keep_round()


def _mean_rounds(rounds: list[dict[str, float]]) -> dict[str, float]:
    """Each record's mean over the rounds; ``n_updates`` (a running count) as it ended."""
    keys = [k for k in rounds[0]] if rounds else []
    out = {k: float(np.mean([r[k] for r in rounds if k in r])) for k in keys}
    if "n_updates" in out:
        out["n_updates"] = rounds[-1]["n_updates"]
    return out


# ---------------------------------------------------------------- the agent
class _Streams:
    """The agent's own torch, numpy and Python global-generator states: SB3 draws from the global
    generators (torch for sampling and initialisation, numpy for minibatches, replay samples and
    epsilon), so the agent swaps its streams in around every SB3 call and out again after."""

    def __init__(self, seed: int):
        torch_seed, numpy_seed, python_seed = (int(x) for x in np.random.SeedSequence(seed).generate_state(3))
        with self._saved():
            torch.manual_seed(torch_seed)
            np.random.seed(numpy_seed)
            random.seed(python_seed)
            self._capture()

    def _capture(self) -> None:
        self.torch, self.numpy, self.python = torch.get_rng_state(), np.random.get_state(), random.getstate()

    @staticmethod
    @contextlib.contextmanager
    def _saved() -> Iterator[None]:
        saved = torch.get_rng_state(), np.random.get_state(), random.getstate()
        try:
            yield
        finally:
            torch.set_rng_state(saved[0])
            np.random.set_state(saved[1])
            random.setstate(saved[2])

    @contextlib.contextmanager
    def active(self) -> Iterator[None]:
        with self._saved():
            torch.set_rng_state(self.torch)
            np.random.set_state(self.numpy)
            random.setstate(self.python)
            try:
                yield
            finally:
                self._capture()

    def state_dict(self) -> dict:
        return {"torch": self.torch.clone(), "numpy": self.numpy, "python": self.python}

    def load_state_dict(self, d: Mapping) -> None:
        numpy_state = tuple(d["numpy"])
        python_state = d["python"]
        python_state = (python_state[0], tuple(python_state[1]), python_state[2])
        self.torch = torch.as_tensor(d["torch"], dtype=torch.uint8).clone()
        self.numpy, self.python = numpy_state, python_state


class Sb3FleetAgent(SelfCollectingAgent):
    """A Stable-Baselines3 model as a fleet agent: one policy for every UAV, trained on a :class:`FleetVecEnv`.

    Build :class:`PpoFleetAgent` or :class:`DqnFleetAgent`. ``run_episode`` trains one episode
    (scripts/train.py calls it instead of act/observe); ``act`` flies the policy (evaluation).

    Args:
        env: the vector env it will be trained or flown on (see :class:`FleetVecEnv`; ``horizon``
            gives PPO's default ``n_steps``).
        config: the algorithm's hyperparameters.
        seed: seeds the networks' initialisation and every draw the agent makes.
        device: where SB3 puts the policy (:func:`~learning.batched.resolve_device`).
    """

    name = ""
    _config_type: type = object

    def __init__(self, env, config=None, seed: int = 0, device: str = "cpu"):
        self._cfg = config if config is not None else self._config_type()
        self.device = resolve_device(device)
        if not isinstance(self._cfg, self._config_type):
            raise TypeError(f"{self.name} takes a {self._config_type.__name__}, got {type(self._cfg).__name__}")
        self.seed = int(seed)
        self.n_agents = int(env.num_envs)
        self.obs_dim = int(np.prod(env.single_observation_space.shape))
        self.n_actions = int(env.single_action_space.n)
        self.horizon = int(env.horizon)
        self.vec = FleetVecEnv(env)
        self.vec.action_space.seed(int(np.random.SeedSequence([self.seed, 1]).generate_state(1)[0]))
        self._streams = _Streams(self.seed)
        with self._streams.active(), warnings.catch_warnings():
            # A rollout of n_steps x U transitions rarely divides into whole minibatches; SB3 says so.
            warnings.filterwarnings("ignore", message=".*mini-batch size.*")
            self.model = self._make_model()
        self.model.set_logger(Logger(folder=None, output_formats=[]))
        self.model.rounds = []

    # ------------------------------------------------------------ training
    def run_episode(self, env, seed: int, on_slot: SlotHook | None = None) -> tuple[dict | None, dict[str, float]]:
        """Train one fleet episode of ``env`` reset with ``seed``, through SB3's ``learn``.

        ``on_slot`` sees every slot (see :data:`SlotHook`). Returns the env's ``metrics()`` at the
        episode's end and the episode's training statistics (SB3's ``train/*`` records, averaged
        over its training rounds; empty before learning starts).
        """
        horizon = int(env.horizon)
        self._check_horizon(horizon)
        before = self.vec.episodes
        self.vec.queue_episode(int(seed), env)
        self.vec.on_slot = on_slot
        self.model.rounds = []
        # SB3 resets its VecEnv at a learn call's start when it holds no last observation: the queued episode.
        self.model._last_obs = None
        try:
            with self._streams.active():
                self._learn_episode(horizon)
        finally:
            self.vec.on_slot = None
        record = self.vec.last_episode
        if self.vec.episodes != before + 1 or record is None or record.index != before:
            raise RuntimeError(f"{self.name}: the learn call did not fly exactly one episode of {horizon} slots")
        return record.metrics, self._episode_stats()

    def _check_horizon(self, horizon: int) -> None:
        pass

    def _learn_episode(self, horizon: int) -> None:
        raise NotImplementedError

    def _episode_stats(self) -> dict[str, float]:
        return _mean_rounds(self.model.rounds)

    # -------------------------------------------------------------- acting
    def reset(self, obs: np.ndarray) -> None:
        """Episode start: the policy is memoryless, nothing to do."""

    def act(self, obs: np.ndarray, greedy: bool = False) -> np.ndarray:
        """(U,) actions for observations (U, D): the most likely (``greedy``) or drawn from the policy
        (DQN: epsilon-greedy at its current epsilon)."""
        with self._streams.active():
            action, _ = self.model.predict(np.asarray(obs, np.float32), deterministic=bool(greedy))
        return np.asarray(action, np.int64).reshape(-1)

    def observe(self, obs, action, reward, next_obs, terminated, truncated, info) -> dict[str, float]:
        raise NotImplementedError(f"{self.name} learns through SB3's learn loop: drive it with run_episode")

    # ----------------------------------------------------------------- state
    def _counters(self) -> dict:
        m = self.model
        return {"num_timesteps": int(m.num_timesteps), "n_updates": int(m._n_updates),
                "episode_num": int(m._episode_num), "progress_remaining": float(m._current_progress_remaining)}

    def _load_counters(self, d: Mapping) -> None:
        m = self.model
        m.num_timesteps, m._n_updates = int(d["num_timesteps"]), int(d["n_updates"])
        m._episode_num, m._current_progress_remaining = int(d["episode_num"]), float(d["progress_remaining"])

    def state_dict(self) -> dict:
        """Everything an exact resume needs: policy and optimiser state, counters, random streams."""
        return {"name": self.name, "policy": self.model.policy.state_dict(),
                "optimizer": self.model.policy.optimizer.state_dict(), "counters": self._counters(),
                "streams": self._streams.state_dict(),
                "action_space_rng": self.vec.action_space.np_random.bit_generator.state,
                "vec_episodes": int(self.vec.episodes)}

    def load_state_dict(self, d: Mapping) -> None:
        self._check_name(d, "state")
        self.model.policy.load_state_dict(d["policy"])
        self.model.policy.optimizer.load_state_dict(d["optimizer"])
        self._load_counters(d["counters"])
        self._streams.load_state_dict(d["streams"])
        self.vec.action_space.np_random.bit_generator.state = d["action_space_rng"]
        self.vec.episodes = int(d["vec_episodes"])

    def policy_state(self) -> dict:
        """What acting needs: the policy network's weights."""
        return {"name": self.name, "policy": self.model.policy.state_dict()}

    def load_policy_state(self, d: Mapping) -> None:
        self._check_name(d, "policy")
        self.model.policy.load_state_dict(d["policy"])

    def _check_name(self, d: Mapping, what: str) -> None:
        if d.get("name") != self.name:
            raise ValueError(f"{what} is for agent {d.get('name')!r}, not {self.name!r}")

    def config(self) -> dict:
        """JSON-able resolved hyperparameters."""
        cfg = asdict(self._cfg)
        cfg["net_arch"] = list(cfg["net_arch"])
        import stable_baselines3

        return {"algo": self.name, "n_agents": self.n_agents, "obs_dim": self.obs_dim, "n_actions": self.n_actions,
                "seed": self.seed, "sharing": "shared", "library": f"stable-baselines3 {stable_baselines3.__version__}",
                **cfg, **self._resolved()}

    def _resolved(self) -> dict:
        return {}

    def _make_model(self):
        raise NotImplementedError


class PpoFleetAgent(Sb3FleetAgent):
    """SB3's PPO on the fleet (``ppo``): with ``n_steps`` = the horizon each ``run_episode`` collects one
    fleet episode (U x horizon transitions) and trains on it once."""

    name = "ppo"
    _config_type = PpoConfig

    @property
    def n_steps(self) -> int:
        return int(self._cfg.n_steps) if self._cfg.n_steps is not None else self.horizon

    def _make_model(self):
        c = self._cfg
        return _FleetPPO("MlpPolicy", self.vec, learning_rate=c.learning_rate, n_steps=self.n_steps,
                         batch_size=c.batch_size, n_epochs=c.n_epochs, gamma=c.gamma, gae_lambda=c.gae_lambda,
                         clip_range=c.clip_range, clip_range_vf=c.clip_range_vf,
                         normalize_advantage=c.normalize_advantage, ent_coef=c.ent_coef, vf_coef=c.vf_coef,
                         max_grad_norm=c.max_grad_norm, target_kl=c.target_kl,
                         policy_kwargs={"net_arch": {"pi": list(c.net_arch), "vf": list(c.net_arch)}},
                         verbose=0, device=self.device)

    def _check_horizon(self, horizon: int) -> None:
        if horizon % self.n_steps:
            raise ValueError(f"ppo: n_steps {self.n_steps} does not divide the horizon {horizon} (an episode "
                             "must end with a rollout)")

    def _learn_episode(self, horizon: int) -> None:
        self.model.learn(horizon * self.n_agents, reset_num_timesteps=False, log_interval=None)

    def _resolved(self) -> dict:
        return {"n_steps": self.n_steps}


class DqnFleetAgent(Sb3FleetAgent):
    """SB3's DQN on the fleet (``dqn``): one replay of every UAV's transitions, a gradient round every
    ``train_freq`` slots; the exploration schedule runs over ``schedule_episodes`` episodes."""

    name = "dqn"
    _config_type = DqnConfig

    def _make_model(self):
        c = self._cfg
        model = _FleetDQN("MlpPolicy", self.vec, learning_rate=c.learning_rate, buffer_size=c.buffer_size,
                          learning_starts=c.learning_starts, batch_size=c.batch_size, tau=c.tau, gamma=c.gamma,
                          train_freq=(int(c.train_freq), "step"), gradient_steps=c.gradient_steps,
                          target_update_interval=c.target_update_interval,
                          exploration_fraction=c.exploration_fraction,
                          exploration_initial_eps=c.exploration_initial_eps,
                          exploration_final_eps=c.exploration_final_eps, max_grad_norm=c.max_grad_norm,
                          policy_kwargs={"net_arch": list(c.net_arch)}, verbose=0, device=self.device)
        model.schedule_timesteps = int(c.schedule_episodes) * self.horizon * self.n_agents
        return model

    def _learn_episode(self, horizon: int) -> None:
        m, every = self.model, int(self._cfg.train_freq)
        whole, rest = divmod(horizon, every)
        if whole:
            m.learn(whole * every * self.n_agents, reset_num_timesteps=False, log_interval=None)
        if rest:  # the episode's last, shorter collection
            m.train_freq = TrainFreq(rest, TrainFrequencyUnit.STEP)
            try:
                m.learn(rest * self.n_agents, reset_num_timesteps=False, log_interval=None)
            finally:
                m.train_freq = TrainFreq(every, TrainFrequencyUnit.STEP)

    def _episode_stats(self) -> dict[str, float]:
        return {**_mean_rounds(self.model.rounds), "exploration_rate": float(self.model.exploration_rate)}

    def _counters(self) -> dict:
        return {**super()._counters(), "n_calls": int(self.model._n_calls),
                "exploration_rate": float(self.model.exploration_rate)}

    def _load_counters(self, d: Mapping) -> None:
        super()._load_counters(d)
        self.model._n_calls, self.model.exploration_rate = int(d["n_calls"]), float(d["exploration_rate"])

    _REPLAY = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")

    def state_dict(self) -> dict:
        rb = self.model.replay_buffer
        n = rb.buffer_size if rb.full else rb.pos
        replay = {"pos": int(rb.pos), "full": bool(rb.full), **{k: getattr(rb, k)[:n].copy() for k in self._REPLAY}}
        return {**super().state_dict(), "replay": replay}

    def load_state_dict(self, d: Mapping) -> None:
        super().load_state_dict(d)
        rb, replay = self.model.replay_buffer, d["replay"]
        n = rb.buffer_size if replay["full"] else int(replay["pos"])
        filled = rb.buffer_size if rb.full else rb.pos
        for k in self._REPLAY:
            have = getattr(rb, k)
            rows = np.asarray(replay[k])
            if rows.shape != (n, *have.shape[1:]):
                raise ValueError(f"dqn replay {k!r} has shape {rows.shape}, this agent's needs {(n, *have.shape[1:])}")
            have[:n] = rows
            have[n:filled] = 0  # only rows written before (the rest are untouched zeros)
        rb.pos, rb.full = int(replay["pos"]), bool(replay["full"])

    def policy_state(self) -> dict:
        """The Q network (greedy acting) and the exploration rate (epsilon-greedy acting)."""
        return {"name": self.name, "q_net": self.model.q_net.state_dict(),
                "exploration_rate": float(self.model.exploration_rate)}

    def load_policy_state(self, d: Mapping) -> None:
        self._check_name(d, "policy")
        self.model.q_net.load_state_dict(d["q_net"])
        self.model.q_net_target.load_state_dict(d["q_net"])
        self.model.exploration_rate = float(d["exploration_rate"])
