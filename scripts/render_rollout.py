"""Render one UAV's rollout of a policy: an MP4, and optionally a rerun recording.

    python scripts/render_rollout.py --policy manual --uav 0 --backend mujoco --seed 0 \\
        --width 640 --height 480 --fps 10 --rerun --out out/render

What it does, writes and refuses: :mod:`wiring.rendering` (``python scripts/render_rollout.py --help`` lists the flags).
"""

import cli
from wiring.rendering import Args, main

if __name__ == "__main__":
    cli.run(main, Args)
