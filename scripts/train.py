"""Train a fleet of UAVs (SHDRLN, flat discrete SAC, D3QN, or SB3's PPO and DQN) on the MEC task; resumable.

    python scripts/train.py --algo sac --backend kinematic --n-uavs 20 --episodes 50 --seed 0 \\
        --run-dir out/train/sac-s0 --checkpoint-every 10
    python scripts/train.py ... --episodes 100 --resume      # continue the same run to episode 100

What it does, writes and refuses: :mod:`wiring.training` (``python scripts/train.py --help`` lists the flags).
"""

import cli
from wiring.training import Args, main

if __name__ == "__main__":
    cli.run(main, Args)
