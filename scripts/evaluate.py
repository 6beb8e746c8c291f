"""Evaluate navigation policies on the MEC task: the paper's Table III and Fig. 5.

    python scripts/evaluate.py --policy random manual --backend kinematic --episodes 5 --seed 0 --out out/eval

What it does, writes and refuses: :mod:`wiring.evaluation` (``python scripts/evaluate.py --help`` lists the flags).
"""

import cli
from wiring.evaluation import Args, main

if __name__ == "__main__":
    cli.run(main, Args)
