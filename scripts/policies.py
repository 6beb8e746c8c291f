"""The policy registry shared by the CLIs: name -> factory(env, seed).

Wiring lives here, in scripts/: learning's policies see only what the
environment's spaces, layout and fleet parameters tell them.
"""

from __future__ import annotations

from learning.baselines import ManualPolicy, RandomPolicy
from mjsim.checks import choice
from mjsim.constants import RAY_DIRECTIONS
from mjsim.env import FleetEnv


def make_random(env: FleetEnv, seed: int):
    return RandomPolicy(env.num_envs, seed=seed)


def make_manual(env: FleetEnv, seed: int):
    return ManualPolicy(env.layout.slices, env.action_table, RAY_DIRECTIONS, env.size,
                        env.sim.max_speed, env.sim.max_accel, env.sim.observe)


POLICIES = {"random": make_random, "manual": make_manual}


def check_policy(name: str) -> str:
    """``name`` if it is registered; ValueError naming ``--policy`` and the valid names otherwise."""
    return choice("--policy", name, POLICIES)


def make_policy(name: str, env: FleetEnv, seed: int):
    """Build policy ``name`` for ``env``; an unknown name lists the valid ones."""
    return POLICIES[check_policy(name)](env, seed)
