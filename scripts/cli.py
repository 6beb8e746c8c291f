"""What the CLIs share: usage errors (one line naming the flag, exit status 2) and --out.

Arguments are checked with :mod:`mjsim.checks` under flag names, inside
:func:`arguments`, before any work::

    with cli.arguments():
        checks.integer("--n-uavs", args.n_uavs, minimum=1)
    run = cli.prepare_out(args, ["summary.json"], "fly.py")
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import NoReturn

from mjsim.outputs import OutputDir
from mjsim.outputs import prepare_out as _prepare_out

#: argparse's (and tyro's) exit status for a usage error.
USAGE_ERROR = 2


def fail(message: str) -> NoReturn:
    """Print ``error: message`` (one line) to stderr and exit with status 2."""
    print(f"error: {' '.join(str(message).split())}", file=sys.stderr)
    raise SystemExit(USAGE_ERROR)


@contextmanager
def arguments() -> Iterator[None]:
    """Turn a ValueError raised by the checks in the block into :func:`fail`."""
    try:
        yield
    except ValueError as e:
        fail(str(e))


def checked(flag: str, build: Callable, value):
    """``build(value)``; its ValueError becomes a usage error naming ``flag`` (e.g. ``paper_fleet``)."""
    try:
        return build(value)
    except ValueError as e:
        fail(f"{flag} {value!r}: {e}")


def distinct(flag: str, values: Sequence, valid: Sequence) -> list:
    """A non-empty list of distinct members of ``valid``."""
    values = list(values)
    if not values:
        raise ValueError(f"{flag} needs at least one name; valid: {', '.join(map(str, valid))}")
    for v in values:
        if v not in valid:
            raise ValueError(f"unknown {flag} {v!r}; valid: {', '.join(map(str, valid))}")
    dup = sorted({v for v in values if values.count(v) > 1})
    if dup:
        raise ValueError(f"{flag} names each entry once; repeated: {', '.join(map(str, dup))}")
    return values


def check_power_model(backend: str, power_model: str | None) -> None:
    """``--power-model``: one of the power models, and only "physical" (or none) on the MuJoCo
    backend, which measures its power from the simulated airframes."""
    from mjsim.checks import choice
    from mjsim.sim import POWER_MODELS

    if power_model is not None:
        choice("--power-model", power_model, POWER_MODELS)
    if backend == "mujoco" and power_model not in (None, "physical"):
        raise ValueError(f"--power-model {power_model} applies to the kinematic backend; "
                         "with --backend mujoco (which measures its power) only physical is valid")


def prepare_out(args, names: Sequence[str], script: str) -> OutputDir:
    """Check ``args.out`` (honouring ``args.overwrite``) before any work; exit 2 when it cannot be used."""
    with arguments():
        return _prepare_out(args.out, args.overwrite, names, script=script, flag="--out")
