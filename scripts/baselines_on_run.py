"""Random and manual flight on a training run's own cities and episodes (the levels of its learning curve).

    python scripts/baselines_on_run.py --run out/train/sac4 --policy random manual --out out/levels/sac4

What it does, writes and refuses: :mod:`wiring.run_levels` (``python scripts/baselines_on_run.py --help`` lists the
flags).
"""

import cli
from wiring.run_levels import Args, main

if __name__ == "__main__":
    cli.run(main, Args)
