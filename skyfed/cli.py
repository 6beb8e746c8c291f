"""What the CLIs share: usage errors (one line naming the flag, exit status 2) and --out.

The command line is parsed by :func:`parse` (tyro, with its parse errors, a
wrong type, an unknown flag, a missing value, a hyperparameter its dataclass
refuses, as one line naming the flag as typed). Arguments are then checked
with :mod:`mjsim.checks` under flag names, inside :func:`arguments`, before
any work::

    with cli.arguments():
        checks.integer("--n-uavs", args.n_uavs, minimum=1)
    run = cli.prepare_out(args, ["summary.json"], "fly.py")
"""

from __future__ import annotations

import re
import signal
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from typing import NoReturn, TypeVar

from mjsim.outputs import OutputDir
from mjsim.outputs import prepare_out as _prepare_out

#: argparse's (and tyro's) exit status for a usage error.
USAGE_ERROR = 2
#: Exit status of a run stopped by a failed write (a full, failing or read-only disk).
WRITE_ERROR = 1

T = TypeVar("T")


#: Inside :func:`raising` (the Python API), a usage error is a ValueError instead of an exit.
_RAISING: ContextVar[bool] = ContextVar("skyfed_cli_raising", default=False)


class UsageError(ValueError):
    """What :func:`fail` raises inside :func:`raising`: a bad argument or input, told apart from any other
    ValueError, so that a caller of the API inside a command can end as that command would."""


def fail(message: str) -> NoReturn:
    """Print ``error: message`` (one line) to stderr and exit with status 2 (inside :func:`raising`:
    raise :class:`UsageError` (a ValueError) with the message)."""
    line = " ".join(str(message).split())
    if _RAISING.get():
        raise UsageError(line) from None
    print(f"error: {line}", file=sys.stderr)
    raise SystemExit(USAGE_ERROR)


@contextmanager
def raising() -> Iterator[None]:
    """Run a command's ``main`` from Python: a bad argument raises ValueError (the message a command
    prints after ``error:``) instead of ending the process."""
    token = _RAISING.set(True)
    try:
        yield
    finally:
        _RAISING.reset(token)


@contextmanager
def arguments() -> Iterator[None]:
    """Turn a ValueError raised by the checks in the block into :func:`fail`."""
    try:
        yield
    except ValueError as e:
        fail(str(e))


class _UsageError(Exception):
    """Carries a tyro parse failure, as one line, out of tyro's error path."""


def _typed_flags(argv: Sequence[str]) -> list[str]:
    """The nested flags (``--sac.actor-lr``) in ``argv``, as typed, ``=value`` cut off."""
    return [t.split("=", 1)[0] for t in argv if t.startswith("--") and "." in t.split("=", 1)[0]]


def _name_fields(message: str, argv: Sequence[str]) -> str | None:
    """A nested dataclass's refusal (``actor_lr must be positive, got -1.0``) with each field it names
    replaced by the flag typed for it (``--sac.actor-lr ...``); None when no typed flag matches."""
    words = set(re.findall(r"[A-Za-z_]\w*", message))
    typed = {}
    for flag in _typed_flags(argv):
        field = flag.rsplit(".", 1)[-1].replace("-", "_")
        # RewardWeights names its terms "<term>_weight" (the env API's wording).
        for word in (field, f"{field}_weight"):
            if word in words and word not in typed:
                typed[word] = flag
    if not typed:
        return None
    return re.sub(r"[A-Za-z_]\w*", lambda m: typed.get(m.group(0), m.group(0)), message)


def _value_problem(flag: str, message: str) -> str:
    for pattern, kind in ((r"invalid literal for int\(\) with base 10: (.*)", "an integer"),
                          (r"could not convert string to float: (.*)", "a number"),
                          (r"Could not find valid parse for arguments: (.*)", "of the type --help shows")):
        m = re.fullmatch(pattern, message.strip())
        if m:
            return f"{flag} must be {kind}, got {m.group(1)}"
    return f"{flag}: {message}"


def _one_line(event, argv: Sequence[str]) -> str | None:
    """The one-line usage error of a tyro parse-error event (None: an event this code does not know)."""
    from tyro import _errors as te

    def flag(arg) -> str:
        return arg.display_name()

    if isinstance(event, te.UnrecognizedArgs):
        flags = [t for t in event.tokens if t.startswith("-")]
        if not flags:  # a value after a flag that takes none (a switch), or a stray word
            return f"unexpected argument {' '.join(event.tokens)}; see --help"
        rest = [t for t in event.tokens if t != flags[0]]
        also = f" (with {' '.join(rest)})" if rest else ""
        return f"unknown flag {flags[0]}{also}; see --help for the valid ones"
    if isinstance(event, te.BadValue):
        if event.reason == "fixed":
            return f"{flag(event.argument)} takes no value, got {event.offending_value!r}"
        return f"{flag(event.argument)} needs a value"
    if isinstance(event, te.InvalidChoice):
        return f"unknown {flag(event.argument)} {event.value!r}; valid: {', '.join(map(str, event.choices))}"
    if isinstance(event, te.MissingArgs):
        return f"missing {', '.join(flag(a.arg) for a in event.missing_arguments)}; see --help"
    if isinstance(event, te.MutexConflict):
        return f"{event.first_token} and {event.second_token} exclude each other"
    if isinstance(event, te.InstantiationFailure):
        if event.argument is not None:
            return _value_problem(flag(event.argument), event.message)
        named = _name_fields(event.message, argv)
        return named if named is not None else f"invalid arguments: {event.message}"
    return None


def parse(kind: type[T], argv: Sequence[str] | None = None, **kwargs) -> T:
    """``tyro.cli(kind, ...)``, with every usage error one line naming the flag and exit status 2 (:func:`fail`).

    tyro draws its errors as multi-line boxes; its parse-error hook (``tyro._errors``, tyro
    1.0's; tests/test_cli.py fails if it moves) hands each over here first. Without
    the hook tyro's own errors are printed.
    """
    import tyro

    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        from tyro._errors import on_parse_error
    except ImportError:  # a tyro without the hook: its own (boxed) errors
        return tyro.cli(kind, args=argv, **kwargs)

    def hook(event) -> None:
        line = _one_line(event, argv)
        if line is not None:
            raise _UsageError(line)

    try:
        with on_parse_error(hook):
            return tyro.cli(kind, args=argv, **kwargs)
    except _UsageError as e:
        fail(str(e))


class Interrupted(BaseException):
    """SIGTERM or SIGINT arrived: raised where the program is, so that every open atomic write removes its
    temporary file on the way out (the default SIGTERM action kills the process with them on disk)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


#: The signal that :func:`guard`'s handler received, if one did. The handler raises where the program is,
#: and that can be inside a library's C code calling back into Python (numba boxing a value through
#: ``_numba_unpickle``), which turns the exception into its own error; whatever ends ``work()`` after a
#: signal arrived is the interrupt's consequence, so this, not the exception's type, decides.
_received: int | None = None


def _interrupt(signum, frame):
    global _received
    # Once is enough: the clean-up on the way out must not be interrupted in turn.
    for s in (signal.SIGTERM, signal.SIGINT):
        signal.signal(s, signal.SIG_IGN)
    _received = signum
    raise Interrupted(signum)


def _interrupted_by(e: BaseException) -> int | None:
    """The signal behind ``e``: its own, one recorded by the handler, or SIGINT for a bare Ctrl-C."""
    if isinstance(e, Interrupted):
        return e.signum
    if _received is not None:
        return _received
    return signal.SIGINT if isinstance(e, KeyboardInterrupt) else None


def guard(work: Callable[[], T], on_interrupt: str = "") -> T:
    """``work()``; a write that fails for want of room or a working disk (:data:`mjsim.outputs.WRITE_FAILURES`)
    ends it with one ``error:`` line naming the file and exit status :data:`WRITE_ERROR`, after
    removing the staging folders of its unfinished runs (the earlier complete run stays). SIGTERM and
    SIGINT end it the way a clean stop does: temporaries and staging folders removed, the last complete
    files (a checkpoint) kept, one ``interrupted:`` line (``on_interrupt`` appended), exit 128 + the
    signal's number (143, 130)."""
    from mjsim import outputs

    global _received
    _received = None
    previous = {s: signal.signal(s, _interrupt) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        return work()
    except BaseException as e:
        signum = _interrupted_by(e)
        if signum is None:
            _write_failure_or_raise(e)
            raise
        outputs.discard_unfinished()
        hint = f"; {on_interrupt}" if on_interrupt else ""
        print(f"interrupted: stopped by {signal.Signals(signum).name}; its temporary files are removed and its "
              f"last complete files kept{hint}", file=sys.stderr)
        raise SystemExit(128 + int(signum)) from None
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def _write_failure_or_raise(e: BaseException) -> None:
    """End the run with one ``error:`` line if ``e`` is a failed write (disk full, I/O error); else return."""
    from mjsim import outputs

    failed = outputs.write_failure(e) if isinstance(e, Exception) else None
    if failed is None:
        return
    outputs.discard_unfinished()
    where = outputs.final_name(failed.filename) if failed.filename is not None else "an output file"
    print(f"error: cannot write {where}: {failed.strerror}; the run stopped and its temporary files are "
          "removed", file=sys.stderr)
    raise SystemExit(WRITE_ERROR) from None


def run(main: Callable[[T], object], kind: type[T], argv: Sequence[str] | None = None, on_interrupt: str = "",
        **kwargs) -> None:
    """A CLI's entry point: ``main(parse(kind, argv))`` under :func:`guard`."""
    args = parse(kind, argv, **kwargs)
    guard(lambda: main(args), on_interrupt)


def checked(flag: str, build: Callable, value):
    """``build(value)``; its ValueError becomes a usage error naming ``flag`` (e.g. ``paper_fleet``)."""
    try:
        return build(value)
    except ValueError as e:
        fail(f"{flag} {value!r}: {e}")


@dataclass
class FleetFlags:
    """The flags of a command that flies the paper fleet's first UAVs over seeded cities into --out (fly,
    validate_power); its own flags follow them."""

    n_uavs: int = 20
    """UAVs j = 1..n of the paper fleet."""
    seed: int = 0
    """Seeds the cities and the random actions (>= 0)."""
    overwrite: bool = False
    """Replace the files of an earlier run in --out (refused otherwise)."""

    def checked_fleet(self) -> list:
        """The fleet, once --seed and --n-uavs are checked (a bad one exits 2 naming its flag)."""
        from mjsim.checks import integer
        from mjsim.fleet import paper_fleet

        with arguments():
            integer("--seed", self.seed, minimum=0)
            integer("--n-uavs", self.n_uavs, minimum=1)
        return checked("--n-uavs", paper_fleet, self.n_uavs)


def check_areas(args, n_uavs: int) -> None:
    """--uavs-per-area, --ues-per-area and --area-size (ValueError naming the flag; inside :func:`arguments`)."""
    from mjsim.checks import integer

    check_uavs_per_area(args.uavs_per_area, n_uavs)
    integer("--ues-per-area", args.ues_per_area, minimum=1)
    check_area_size(args.area_size)


def check_uavs_per_area(k, n_uavs: int) -> int:
    """--uavs-per-area: 1..25, dividing --n-uavs (ValueError naming the flag)."""
    from mjsim.checks import integer

    # The split manual route gives each UAV of an area one of the lawnmower's 25 waypoints at least.
    k = integer("--uavs-per-area", k, minimum=1, maximum=25)
    if n_uavs % k:
        raise ValueError(f"--uavs-per-area {k} must divide --n-uavs {n_uavs} (every area gets {k} UAVs)")
    return k


def check_area_size(size: float) -> None:
    """--area-size: room for the drawn cities' buildings beside the start (ValueError naming the flag)."""
    from mjsim.checks import positive
    from mjsim.city import min_random_size

    positive("--area-size", size)
    if size < min_random_size():
        raise ValueError(f"--area-size {size:g}: the drawn cities' 30-50 m buildings need at least "
                         f"{min_random_size():g} m beside the start's clearance")


def check_area_starts(fleet, uavs_per_area: int) -> None:
    """--uavs-per-area against the fleet's hulls: its UAVs must start apart (ValueError naming the flag)."""
    from mjsim import areas

    areas.check_start_spacing(fleet, uavs_per_area, name="--uavs-per-area")


def area_kwargs(args) -> dict:
    """The :class:`mjsim.env.FleetEnv` arguments of --uavs-per-area, --ues-per-area and --area-size (drawn
    cities only; with given cities their size is theirs)."""
    return {"uavs_per_area": int(args.uavs_per_area), "n_ues": int(args.ues_per_area),
            "area_size": float(args.area_size)}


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


#: The file every command's output folder records its provenance in (train.py: its config.json).
PROVENANCE = "provenance.json"


class Provenance:
    """A run's provenance record, begun when the run starts: :func:`skyfed.wiring.provenance.provenance`
    (command, argv, commit, versions, machine), the seed, when it started and its wall time, and the
    fields the command adds (``extra``, :func:`add_provenance`). As a hook of
    ``OutputDir.before_finish`` it writes :data:`PROVENANCE` into the run."""

    def __init__(self, script: str, args, **extra):
        self.script, self.args, self.extra = script, args, dict(extra)
        self.started, self.t0 = time.strftime("%Y-%m-%dT%H:%M:%S%z"), time.perf_counter()

    def record(self) -> dict:
        """The record as of now (its wall time up to this call)."""
        from skyfed.wiring.provenance import provenance

        seed = {"seed": self.args.seed} if hasattr(self.args, "seed") else {}
        # A command or commit given is used as it is (an argparse command has no dataclass flags to list).
        base = provenance(self.script, self.args, command=self.extra.get("command"), commit=self.extra.get("commit"))
        return {**base, **seed, "started": self.started,
                "wall_seconds": round(time.perf_counter() - self.t0, 3), **self.extra}

    def __call__(self, run: OutputDir) -> None:
        run.write_json(PROVENANCE, self.record())


def prepare_out(args, names: Sequence[str], script: str) -> OutputDir:
    """Check ``args.out`` (honouring ``args.overwrite``) before any work; exit 2 when it cannot be used.
    The run writes :data:`PROVENANCE` beside ``names`` when it finishes."""
    names = [*names, *([] if PROVENANCE in names else [PROVENANCE])]
    with arguments():
        run = _prepare_out(args.out, args.overwrite, names, script=script, flag="--out")
    run.before_finish.append(Provenance(script, args))
    return run


def provenance_of(run: OutputDir) -> Provenance:
    """The provenance record :func:`prepare_out` began for ``run``."""
    [record] = [h for h in run.before_finish if isinstance(h, Provenance)]
    return record


def add_provenance(run: OutputDir, **fields) -> None:
    """Fields the run's provenance.json records besides the common ones (a command line of its own,
    the checkpoint it read)."""
    provenance_of(run).extra.update(fields)


#: Seconds between two progress lines when stderr is not a terminal (a log file, CI).
LOG_PROGRESS_INTERVAL = 5.0


#: Terminal control sequences (tqdm moves the cursor up to redraw a nested bar in place).
_CONTROL = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")


class _LineStream:
    """A text stream that takes tqdm's carriage-return redraws and writes each as one line, with no
    cursor movements (a nested bar's would leave escape codes in a log)."""

    def __init__(self, stream):
        self.stream = stream

    def write(self, text: str) -> None:
        line = _CONTROL.sub("", text.replace("\r", "")).strip()
        if line:
            self.stream.write(line + "\n")

    def flush(self) -> None:
        self.stream.flush()


def progress(iterable=None, **kwargs):
    """A tqdm bar: redrawn in place in a terminal; elsewhere (a log, a pipe) one line at most every
    :data:`LOG_PROGRESS_INTERVAL` seconds, so a log holds lines, not thousands of redraws."""
    from tqdm import tqdm

    stream = sys.stderr
    if not (hasattr(stream, "isatty") and stream.isatty()):
        kwargs.setdefault("mininterval", LOG_PROGRESS_INTERVAL)
        kwargs.setdefault("maxinterval", max(LOG_PROGRESS_INTERVAL, kwargs["mininterval"]))
        kwargs["file"] = _LineStream(stream)
        kwargs.setdefault("ncols", 100)
    return tqdm(iterable, **kwargs)


def note(message: str) -> None:
    """One line on stderr beside a progress bar (tqdm.write keeps a terminal's bar intact)."""
    from tqdm import tqdm

    tqdm.write(message, file=sys.stderr)


def paper_fleet(n_uavs: int, first_uav: int | None):
    """mjsim.fleet.paper_fleet(n, first): a fleet past the airframes that fly fails (exit 2) naming the
    flags the user gave (--first-uav only when not 1) and the valid range of j."""
    from mjsim.fleet import largest_paper_uav, paper_fleet

    first = first_uav or 1
    last = largest_paper_uav()
    if first + n_uavs - 1 > last:
        flags = f"--n-uavs {n_uavs}"
        if first_uav not in (None, 1):
            flags = f"--first-uav {first} with {flags}"
        fail(f"{flags}: the fleet would end at j = {first + n_uavs - 1}, past Table II's airframes that fly "
                 f"(j = 1..{last}); with --n-uavs {n_uavs} --first-uav must be in [1, {max(1, last - n_uavs + 1)}]"
                 if n_uavs <= last else f"{flags}: at most {last} UAVs (Table II's j = 1..{last})")
    return checked("--n-uavs", lambda n: paper_fleet(n, first), n_uavs)
