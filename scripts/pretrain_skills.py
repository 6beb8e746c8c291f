"""Pretrain the six SHDRLN skill networks (DSNs) by discrete SAC, each on its own reward.

    python scripts/pretrain_skills.py --episodes 100 --seed 0 --new-cities-every-episode \
        --sac.target-entropy 1.417 --sac.alpha-lr 0.003 --out assets/models/skills

What it does, writes and refuses: :mod:`wiring.skills` (``python scripts/pretrain_skills.py --help`` lists the flags).
"""

import cli
from wiring.skills import Args, main

if __name__ == "__main__":
    cli.run(main, Args)
