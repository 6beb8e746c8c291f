"""Names shared by the MJCF assets, the model builder and the simulator."""

import os
from pathlib import Path

import numpy as np

#: The checkout this package is installed from (``make`` installs it editable), found from this
#: file's place in it; what the commands read from the checkout besides the assets is located from here.
REPO_ROOT = Path(__file__).resolve().parent.parent
#: The one setting that says where the data lives (the MJCF templates, the shipped models and
#: skills): the folder named by the environment variable ``SKYFED_ASSETS``, else the ``assets/``
#: folder of :data:`REPO_ROOT`. Every module that reads an asset takes its path from here.
ASSETS_DIR = Path(os.environ.get("SKYFED_ASSETS") or REPO_ROOT / "assets")
QUADROTOR_XML = ASSETS_DIR / "quadrotor.xml"
#: The shipped fleets (``MODELS_DIR / NAME`` is an export_policy.py model) and skills.
MODELS_DIR = ASSETS_DIR / "models"
SKILLS_DIR = MODELS_DIR / "skills"

#: m/s^2, as in MuJoCo's default gravity.
GRAVITY = 9.81
#: Number of rotors of the quadrotor template.
N_ROTORS = 4
#: Number of horizontal rangefinders, 45 degrees apart, counter-clockwise from +x.
N_RANGEFINDERS = 8
#: (8, 2) unit vectors: rangefinder k looks along k * 45 degrees counter-clockwise from +x.
RAY_DIRECTIONS = np.stack([np.cos(2 * np.pi * np.arange(N_RANGEFINDERS) / N_RANGEFINDERS),
                           np.sin(2 * np.pi * np.arange(N_RANGEFINDERS) / N_RANGEFINDERS)], axis=1)
RAY_DIRECTIONS.setflags(write=False)

#: The level sensor head sits this far (m) above the UAV's centre of mass: outside
#: the collision hull and above the rotor discs at any tilt, so its rays never
#: meet the UAV itself.
HEAD_OFFSET = 1.0
#: Centre-to-rotor distance as a multiple of the rotor radius (discs never overlap).
ARM_RATIO = 1.6

# Element names inside one quadrotor (PyMJCF prefixes them with the UAV's name).
CORE_BODY = "core"
DRAG_GEOM = "drag"
HULL_GEOM = "hull"
ROTOR_GEOM = "rotor{k}"
ARM_GEOM = "arm{k}"
ROTOR_SITE = "rotor{k}"
ROTOR_ACTUATOR = "thrust{k}"
#: Site of the collective thrust (actuation="wrench").
THRUST_SITE = "thrust"
#: Wrench actuators (actuation="wrench"), in the mixer's order.
WRENCH_ACTUATORS = ("thrust", "roll", "pitch", "yaw")
#: How rotor thrusts enter MuJoCo: their exact resultant, or one site actuator per rotor.
ACTUATIONS = ("wrench", "rotors")


def uav_name(j: int) -> str:
    """Model name of UAV ``j`` (0-based in the fleet)."""
    return f"uav{j}"


def head_name(j: int) -> str:
    """Mocap sensor head carrying UAV ``j``'s rangefinders."""
    return f"head{j}"


def ray_name(j: int, k: int) -> str:
    return f"range{j}_{k}"


def wrench_actuator_name(j: int, axis: str) -> str:
    return f"{uav_name(j)}_{axis}"


def area_name(j: int) -> str:
    """Static body holding area ``j``'s buildings."""
    return f"area{j}"


def building_name(j: int, b: int) -> str:
    return f"area{j}_building{b}"
