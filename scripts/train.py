"""Train a fleet of UAVs (SHDRLN, flat discrete SAC, D3QN, or SB3's PPO and DQN) on the MEC task; resumable.

    python scripts/train.py --algo sac --backend kinematic --n-uavs 20 --episodes 50 --seed 0 \\
        --run-dir out/train/sac-s0 --checkpoint-every 10
    python scripts/train.py ... --episodes 100 --resume      # continue the same run to episode 100

What it does, writes and refuses: :mod:`wiring.training` (``python scripts/train.py --algo NAME --help``
lists the flags, NAME's hyperparameters among them).
"""

import argparse
import sys

import cli
from wiring.training import DEFAULT_ALGO, args_for, main

if __name__ == "__main__":
    # --algo first: the flags offered are that algorithm's.
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--algo", default=DEFAULT_ALGO)
    cli.run(main, args_for(pre.parse_known_args(sys.argv[1:])[0].algo),
            on_interrupt="resume it with the same command and --resume")
