"""SkyFed's commands: ``skyfed NAME [FLAGS]`` (the console entry point) or ``python scripts/NAME.py [FLAGS]``.

Every command is a name in :data:`COMMANDS`: the module that holds its
``Args`` and ``main`` (its flags and what it does), and a one-line summary.
``skyfed`` with no name, or ``skyfed --help``, lists them; an unknown name is
a usage error that lists the valid ones. A command's module is imported only
when it runs, so that ``skyfed fly`` does not load torch.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from dataclasses import dataclass

from skyfed import cli


@dataclass(frozen=True)
class Command:
    module: str
    """Where its ``Args`` and ``main`` are."""
    summary: str
    """One line for ``skyfed --help``."""
    on_interrupt: str = ""
    """What a run stopped by SIGTERM or SIGINT tells its user to do next."""
    described: bool = False
    """Its module's ``description()`` is the ``--help`` text (else ``Args``' docstring is)."""
    flags_by_algo: bool = False
    """Its flags depend on ``--algo`` (its module's ``args_for(algo)``, default ``DEFAULT_ALGO``) instead of
    being one ``Args``."""
    own_parser: bool = False
    """Its module's ``main(argv, prog)`` parses the command line itself (argparse, whose wording its usage
    errors keep) instead of taking ``Args``."""


COMMANDS: dict[str, Command] = {
    "train": Command("skyfed.wiring.training", "train a fleet (SHDRLN, SAC, D3QN, PPO, DQN); resumable",
                     "resume it with the same command and --resume", flags_by_algo=True),
    "evaluate": Command("skyfed.wiring.evaluation", "fly policies on unseen episodes: tables, per-UAV rows, figure"),
    "export_policy": Command("skyfed.wiring.export", "the policy-only model of a training run"),
    "plot_curves": Command("skyfed.wiring.curves", "learning curves of several runs, grouped by label"),
    "baselines_on_run": Command("skyfed.wiring.run_levels", "random and manual on a training run's cities"),
    "pretrain_skills": Command("skyfed.wiring.skills", "pretrain SHDRLN's six skills"),
    "render_rollout": Command("skyfed.wiring.rendering", "one UAV's rollout as an MP4 (and a rerun recording)"),
    "experiments": Command("skyfed.commands.experiments", "the paper's tables and figures, as resumable cells",
                           described=True),
    "fly": Command("skyfed.commands.fly", "fly the paper fleet one episode on both backends"),
    "manual_route": Command("skyfed.commands.manual_route", "how the manual route flies at several cruise speeds"),
    "validate_power": Command("skyfed.commands.validate_power", "the rotor power model against simulated flight"),
    "flower_demo": Command("skyfed.commands.flower_demo", "the Flower app on a loopback deployment (TLS, node "
                           "authentication), against the in-process runtime", own_parser=True),
}


def _args_kind(command: Command, module, argv: Sequence[str]):
    if command.flags_by_algo:
        # --algo first: the flags offered are that algorithm's.
        pre = argparse.ArgumentParser(add_help=False)
        pre.add_argument("--algo", default=module.DEFAULT_ALGO)
        return module.args_for(pre.parse_known_args(list(argv))[0].algo)
    return module.Args


def run_command(name: str, argv: Sequence[str] | None = None, prog: str | None = None):
    """Run command ``name`` on ``argv`` (default: this process's arguments) as its script does; ``prog``
    names it in usage lines (default: the script's path)."""
    if name not in COMMANDS:
        cli.fail(f"unknown command {name!r}; valid: {', '.join(COMMANDS)}")
    command = COMMANDS[name]
    argv = list(sys.argv[1:] if argv is None else argv)
    module = importlib.import_module(command.module)
    if command.own_parser:
        return cli.guard(lambda: module.main(argv, prog=prog), command.on_interrupt)
    extra = {"description": module.description()} if command.described else {}
    if prog is not None:
        extra["prog"] = prog
    return cli.run(module.main, _args_kind(command, module, argv), argv, on_interrupt=command.on_interrupt, **extra)


def usage() -> str:
    width = max(map(len, COMMANDS))
    lines = [f"  {n:<{width}}  {c.summary}" for n, c in COMMANDS.items()]
    return ("usage: skyfed NAME [FLAGS]   (skyfed NAME --help lists NAME's flags)\n\ncommands:\n"
            + "\n".join(lines))


def main(argv: Sequence[str] | None = None) -> None:
    """The ``skyfed`` console entry point."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return
    name = argv[0].replace("-", "_")
    run_command(name, argv[1:], prog=f"skyfed {name}")
