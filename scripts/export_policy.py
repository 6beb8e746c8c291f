"""Ship a trained fleet: the policy-only part of a train.py checkpoint.

    python scripts/export_policy.py out/train/shdrln-s0 --out assets/models/shdrln-fleet20

What it does, writes and refuses: :mod:`wiring.export` (``python scripts/export_policy.py --help`` lists the flags).
"""

import cli
from wiring.export import Args, main

if __name__ == "__main__":
    cli.run(main, Args)
