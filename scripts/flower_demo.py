"""SkyFed's Flower app (scripts/flower_app) on a real Flower deployment on this machine (loopback only).

What it does, writes and refuses: :mod:`skyfed.commands.flower_demo`
(``python scripts/flower_demo.py --help`` lists the flags; ``skyfed flower_demo`` is the same command).
"""

from skyfed.commands import run_command

if __name__ == "__main__":
    run_command("flower_demo")
