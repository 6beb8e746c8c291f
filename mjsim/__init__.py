"""SkyFed simulation package: cities, quadrotor fleets, physics and power.

This package never imports torch; learning code sees it only through
Gymnasium spaces and named observation layouts.

Importing it registers ``skyfed/UavMec-v0`` with Gymnasium, as Gymnasium's own
environments do: ``import mjsim`` then ``gymnasium.make("skyfed/UavMec-v0")``, or
``gymnasium.make("mjsim:skyfed/UavMec-v0")``, which imports mjsim first (the
form that vector-env workers and Stable-Baselines3's ``make_vec_env`` take).
:func:`register_envs` is also the distribution's ``gymnasium.envs`` entry point,
for clients that load registration plugins.
"""

import os as _os

# Headless by default: without a display, render off-screen through EGL
# (Mesa's llvmpipe on a CPU machine, the GPU's driver where there is one).
# Set before dm_control or mujoco's renderer pick a backend.
if not _os.environ.get("DISPLAY") and not _os.environ.get("WAYLAND_DISPLAY"):
    _os.environ.setdefault("MUJOCO_GL", "egl")
    _os.environ.setdefault("PYOPENGL_PLATFORM", _os.environ["MUJOCO_GL"])

ENV_IDS = {"skyfed/UavMec-v0": "mjsim.env:UavMecEnv"}
"""Gymnasium id -> entry point of every environment this package registers."""


def register_envs() -> tuple[str, ...]:
    """Register :data:`ENV_IDS` with Gymnasium (idempotent); returns the ids."""
    import gymnasium

    for env_id, entry_point in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry_point)
    return tuple(ENV_IDS)


register_envs()


def parallel_env(**kwargs):
    """The fleet as a PettingZoo ``ParallelEnv`` (:class:`mjsim.parallel.FleetParallelEnv`): agents ``uav_0``,
    ``uav_1``, ...; ``kwargs`` are :class:`mjsim.env.FleetEnv`'s arguments. Imported on first use, so that
    ``import mjsim`` does not load PettingZoo."""
    from mjsim.parallel import parallel_env as make

    return make(**kwargs)
