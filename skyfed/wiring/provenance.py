"""What an output folder records about how it was made: the command, commit, library versions and machine.

Every command's config.json or provenance.json starts from :func:`provenance`,
so that a result in the docs can be traced to the code and the machine that
made it.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import subprocess
import sys
from pathlib import Path

from learning.checkpoint import versions as learning_versions
from mjsim.constants import REPO_ROOT as ROOT


def git_commit() -> str | None:
    """HEAD's commit (with ``-dirty`` when tracked files differ), or None outside a git checkout."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("-dirty" if dirty else "")


def command_line(script: str, args, changed_only: bool = False, positional: tuple[str, ...] = ()) -> str:
    """The command that repeats a run: every field of ``args`` as its flag (nested dataclasses dotted),
    of the hyperparameter groups only its ``--algo``'s (train.py refuses another algorithm's); with
    ``changed_only``, only the fields that differ from their defaults. ``positional`` fields come first,
    as bare values."""
    from learning.registry import ALGORITHMS

    others = set(ALGORITHMS) - {getattr(args, "algo", None)} if hasattr(args, "algo") else set()

    def default(f: dataclasses.Field):
        if f.default is not dataclasses.MISSING:
            return f.default
        return f.default_factory() if f.default_factory is not dataclasses.MISSING else dataclasses.MISSING

    def flags(obj, prefix: str, defaults=None) -> list[str]:
        # defaults: the instance a nested dataclass's fields default to (its outer field's default), else
        # the fields' own defaults.
        out = []
        for f in dataclasses.fields(obj):
            value, flag = getattr(obj, f.name), f"--{prefix}{f.name.replace('_', '-')}"
            if not prefix and (f.name in others or f.name in positional):
                continue
            base = default(f) if defaults is None else getattr(defaults, f.name)
            if changed_only and value == base:
                continue
            if dataclasses.is_dataclass(value):
                nested = base if changed_only and dataclasses.is_dataclass(base) else None
                out += flags(value, f"{prefix}{f.name}.", nested)
            elif isinstance(value, bool):
                out.append(flag if value else f"--{prefix}no-{f.name.replace('_', '-')}")
            elif isinstance(value, (list, tuple)):
                out.append(" ".join([flag, *map(str, value)]))
            elif value is not None:
                out.append(f"{flag} {value}")
        return out

    return " ".join(["python", f"scripts/{script}", *(str(getattr(args, n)) for n in positional), *flags(args, "")])


def recorded_path(path) -> str:
    """``path`` as an output records it: relative to the current folder when it lies under it, else only
    its folder and file name, so that a shared or committed file carries no machine's folder layout."""
    given = Path(os.path.abspath(path))  # the path as named: a link's name, not its target's
    for here, there in ((Path(os.path.abspath(os.getcwd())), given), (Path.cwd().resolve(), given.resolve())):
        if there.is_relative_to(here):
            return str(there.relative_to(here))
    return str(Path(*given.parts[-2:]))


def versions() -> dict[str, str]:
    """The versions of Python and of the libraries a result depends on."""
    import gymnasium
    import mujoco

    return {**learning_versions(), "mujoco": mujoco.__version__, "gymnasium": gymnasium.__version__}


def machine() -> dict:
    """The CPU (model name from /proc/cpuinfo, torch's SIMD level, native bf16), cores, torch threads,
    platform and GPU this runs on: one machine's timings and bf16 results do not carry to another."""
    import torch

    from learning.batched import cpu_numerics

    model = platform.processor() or None
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    return {"cpu": model, **cpu_numerics(), "cores": os.cpu_count(), "torch_threads": torch.get_num_threads(),
            "platform": platform.platform(), "gpu": gpu}


def provenance(script: str, args, command: str | None = None, commit: str | None = None) -> dict:
    """The record every output folder starts from: ``command`` (default: every flag of ``args``),
    the process's argv, the commit (default: now; a long run passes the one it started at), versions
    and machine."""
    return {"command": command if command is not None else command_line(script, args), "argv": sys.argv,
            "commit": commit if commit is not None else git_commit(), "versions": versions(), "machine": machine()}
