"""SkyFed simulation package: cities, quadrotor fleets, physics and power.

This package never imports torch; learning code sees it only through
Gymnasium spaces and named observation layouts.
"""

import os as _os

# Headless by default: without a display, render off-screen through EGL
# (Mesa's llvmpipe on a CPU machine, the GPU's driver where there is one).
# Set before dm_control or mujoco's renderer pick a backend.
if not _os.environ.get("DISPLAY") and not _os.environ.get("WAYLAND_DISPLAY"):
    _os.environ.setdefault("MUJOCO_GL", "egl")
    _os.environ.setdefault("PYOPENGL_PLATFORM", _os.environ["MUJOCO_GL"])

import gymnasium as _gym  # noqa: E402

_gym.register(id="skyfed/UavMec-v0", entry_point="mjsim.env:UavMecEnv")
