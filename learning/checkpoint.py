"""Checkpoints that load safely: one atomic file, plain data only, checked before use.

A checkpoint is one ``torch.save`` file holding::

    {"format": "skyfed-checkpoint", "version": 1,
     "meta": "<JSON text>", "digest": "<blake2b of meta and state>", "state": {...}}

``state`` is the nested dict a trainer hands in (an agent's ``state_dict``,
episode counters, metrics so far): tensors, numpy arrays (stored as tensors
with a marker so they come back as numpy arrays of the same dtype), numpy
scalars, Python scalars, strings, None, and lists, tuples, sets and dicts of
them. Nothing else is written, so :func:`load_checkpoint` reads the file with
``torch.load(weights_only=True)``: a checkpoint cannot run code when loaded.

The digest covers every byte of every tensor and every other leaf, because
``torch.load`` alone accepts a file whose tensor data has been altered (a
flipped byte loads as a different number). ``meta`` is JSON (algorithm, fleet
size, observation layout, versions, episode) so a mismatch is reported
before the state is touched. A digest proves only that nothing changed since
the file was written, not that its writer was this code: the meta's schema
(:data:`META_SCHEMA`: a JSON object whose known keys hold values of their
kind) is checked too, so a well-formed file with, say, ``"n_agents": "20"``
is refused in one line instead of failing later inside the run.

The file is written to a temporary file in the target's folder, fsynced and
``os.replace``\\ d onto the target (``mjsim.outputs`` does the same for the
CLIs' files, but ``learning`` never imports ``mjsim``): a reader, or a run
resumed after a kill, sees the old complete checkpoint or the new one.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import secrets
from collections.abc import Iterator, Mapping
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import BinaryIO

import numpy as np
import torch

FORMAT = "skyfed-checkpoint"
#: The file's container format (what :func:`load_checkpoint` can decode).
VERSION = 1
#: What its state and meta hold, recorded as meta's ``content_version``: readers expect this version's
#: fields, and skyfed.migrations brings an earlier checkpoint to it.
CONTENT_VERSION = 2
#: Marks a numpy array stored as a tensor (so it loads back as numpy).
_NDARRAY = "__ndarray__"
#: Marks a numpy scalar (a 0-d array with this flag).
_SCALAR = "__npscalar__"


def _count(minimum: int):
    def check(v):
        if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
            return f"an integer >= {minimum}"
    return check


def _of(*kinds, what: str):
    def check(v):
        if isinstance(v, bool) != (bool in kinds) or not isinstance(v, kinds):
            return what
    return check


def _layout(v):
    ok = isinstance(v, list) and all(
        isinstance(p, list) and len(p) == 3 and isinstance(p[0], str)
        and all(isinstance(x, int) and not isinstance(x, bool) for x in p[1:]) and 0 <= p[1] <= p[2] for p in v)
    return None if ok else "a list of [name, start, stop] with 0 <= start <= stop"


def _strings(v):
    return None if isinstance(v, list) and all(isinstance(x, str) for x in v) else "a list of strings"


def _indices(v):
    ok = isinstance(v, list) and all(isinstance(x, int) and not isinstance(x, bool) and x >= 0 for x in v)
    return None if ok else "a list of integers >= 0"


_TEXT, _OBJECT = _of(str, what="a string"), _of(dict, what="a JSON object")
#: What each meta key the writers of this code record must hold (JSON's types); other keys may hold any JSON.
META_SCHEMA = {
    "algo": _TEXT, "kind": _TEXT, "skill": _TEXT, "dtype": _TEXT, "source": _TEXT, "backend": _TEXT,
    "commit": _of(str, type(None), what="a string or null"),
    "n_agents": _count(1), "obs_dim": _count(1), "n_actions": _count(1), "local_dim": _count(1),
    "n_uavs": _count(1), "horizon": _count(1), "max_slots": _count(1),
    "episode": _count(0), "episodes": _count(0), "seed": _count(0), "node": _count(0),
    "new_cities_every_episode": _of(bool, what="true or false"),
    "layout": _layout, "parts": _strings, "uavs": _indices,
    "config": _OBJECT, "run": _OBJECT, "agent": _OBJECT, "sac": _OBJECT, "versions": _OBJECT,
}


def meta_problem(meta) -> str | None:
    """What is wrong with a checkpoint's meta by :data:`META_SCHEMA` (the first problem), or None."""
    if not isinstance(meta, dict):
        return f"meta is {type(meta).__name__}, not a JSON object"
    for key, check in META_SCHEMA.items():
        if key in meta:
            want = check(meta[key])
            if want is not None:
                return f"meta {key!r} is {_one_line(json.dumps(meta[key]))[:60]}, expected {want}"
    return None


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message is one line naming the file and what is wrong."""


def _one_line(text) -> str:
    line = " ".join(str(text).split())
    return line if len(line) <= 200 else line[:197] + "..."


# ------------------------------------------------------------------ encoding
def _encode(obj, where: str):
    """``obj`` with numpy arrays and scalars replaced by marked tensors; TypeError on anything else."""
    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu().clone()
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in "biuf":
            raise TypeError(f"{where}: numpy arrays of dtype {obj.dtype} cannot be checkpointed")
        return {_NDARRAY: torch.from_numpy(np.ascontiguousarray(obj).copy())}
    if isinstance(obj, np.generic):
        if obj.dtype.kind not in "biuf":
            raise TypeError(f"{where}: numpy scalars of dtype {obj.dtype} cannot be checkpointed")
        return {_NDARRAY: torch.from_numpy(np.array(obj)), _SCALAR: True}
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    if isinstance(obj, Mapping):
        out = {}
        for k, v in obj.items():
            if not isinstance(k, (str, int)) or isinstance(k, bool):
                raise TypeError(f"{where}: dict keys must be str or int, got {k!r}")
            if k in (_NDARRAY, _SCALAR):
                raise TypeError(f"{where}: the key {k!r} is reserved")
            out[k] = _encode(v, f"{where}.{k}")
        return out
    if isinstance(obj, list):
        return [_encode(v, f"{where}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, tuple):
        return tuple(_encode(v, f"{where}[{i}]") for i, v in enumerate(obj))
    if isinstance(obj, (set, frozenset)):
        return {_encode(v, f"{where}{{}}") for v in obj}
    raise TypeError(f"{where}: {type(obj).__name__} cannot be checkpointed (tensors, arrays and plain data only)")


def _decode(obj):
    if isinstance(obj, dict):
        if _NDARRAY in obj:
            arr = obj[_NDARRAY].numpy().copy()
            return arr[()] if obj.get(_SCALAR) else arr
        return {k: _decode(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_decode(v) for v in obj]
    if isinstance(obj, tuple):
        return tuple(_decode(v) for v in obj)
    return obj


def _digest(meta_text: str, encoded) -> str:
    """blake2b over the meta text and every leaf of the encoded state, in order."""
    h = hashlib.blake2b(digest_size=32)
    h.update(meta_text.encode())

    def walk(obj):
        if isinstance(obj, torch.Tensor):
            t = obj.detach().contiguous().reshape(-1)
            h.update(f"T{t.dtype}{tuple(obj.shape)}".encode())
            h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
        elif isinstance(obj, dict):
            h.update(f"D{len(obj)}".encode())
            for k, v in obj.items():
                h.update(f"K{k!r}".encode())
                walk(v)
        elif isinstance(obj, (list, tuple)):
            h.update(f"{type(obj).__name__[0]}{len(obj)}".encode())
            for v in obj:
                walk(v)
        elif isinstance(obj, (set, frozenset)):
            h.update(f"S{len(obj)}".encode())
            for r in sorted(repr(v) for v in obj):
                h.update(r.encode())
        else:
            h.update(f"V{obj!r}".encode())

    walk(encoded)
    return h.hexdigest()


def _json_value(x):
    """``x`` as JSON would give it back (tuples as lists), for comparing meta values."""
    return json.loads(json.dumps(x))


def cast_floats(tree, dtype: torch.dtype):
    """A copy of a nested state with every floating-point tensor cast to ``dtype``
    (e.g. float16 to ship a trained policy at half the size, float32 to load it)."""
    if isinstance(tree, torch.Tensor):
        return tree.to(dtype) if tree.is_floating_point() else tree.clone()
    if isinstance(tree, Mapping):
        return {k: cast_floats(v, dtype) for k, v in tree.items()}
    if isinstance(tree, (list, tuple)):
        return type(tree)(cast_floats(v, dtype) for v in tree)
    return tree


def layout_meta(slices: Mapping[str, slice]) -> list[list]:
    """An observation layout (name -> slice) as JSON-able ``[[name, start, stop], ...]``."""
    return [[name, int(s.start), int(s.stop)] for name, s in slices.items()]


def versions() -> dict[str, str]:
    """The library versions a checkpoint records."""
    return {"python": platform.python_version(), "numpy": np.__version__, "torch": torch.__version__,
            "checkpoint_format": str(VERSION)}


# -------------------------------------------------------------- save and load
def save_checkpoint(path: str | os.PathLike, state: dict, meta: dict) -> Path:
    """Write ``state`` and JSON ``meta`` to ``path`` atomically; returns ``path``.

    ``meta`` should name what a loader checks (``algo``, ``n_agents``,
    ``obs_dim``, ``n_actions``, ``layout`` from :func:`layout_meta`,
    ``episode``); :func:`versions` is added under ``versions`` unless given.
    Raises TypeError (naming the key path) for a value that is not a tensor,
    array or plain data, and ValueError for meta that is not strict JSON.
    """
    path = Path(path)
    meta = dict(meta)
    meta.setdefault("versions", versions())
    meta.setdefault("content_version", CONTENT_VERSION)
    try:
        meta_text = json.dumps(meta, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise ValueError(f"checkpoint meta must be strict JSON: {e}") from None
    encoded = _encode(state, "state")
    payload = {"format": FORMAT, "version": VERSION, "meta": meta_text,
               "digest": _digest(meta_text, encoded), "state": encoded}
    sink = None
    try:
        with atomic_file(path) as f:
            sink = _Sink(f)
            torch.save(payload, sink)
    except RuntimeError as e:
        # torch's zip writer reports a failed write as a RuntimeError ("enforce fail"); the
        # OSError underneath says why, and the target is the file the caller asked for.
        cause = sink.error if sink is not None else None
        if cause is not None and cause.errno is not None:
            raise OSError(cause.errno, cause.strerror or os.strerror(cause.errno), str(path)) from e
        raise
    return path


@contextmanager
def atomic_file(path: str | os.PathLike, private: bool = False) -> Iterator[BinaryIO]:
    """A binary file to write ``path`` through: a temporary file beside it, fsynced and renamed onto
    ``path`` when the block ends (a reader sees the old file or the new one, never a prefix), removed
    when the block raises. ``private``: readable by its owner only from the start (keys). An OSError
    names ``path``, not the temporary file.

    The writer of learning and federation (checkpoints, the Flower apps' keys and results), which
    never import ``mjsim``; ``mjsim.outputs.atomic_path`` is the same for the simulator's side.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    try:
        # Created with its final permissions: a key is never readable by others, not even for a moment.
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600 if private else 0o666)
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        fd = os.open(path.parent, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except BaseException as e:
        with suppress(OSError):  # a read-only or failing disk may refuse the unlink too
            os.unlink(tmp)
        if isinstance(e, OSError) and e.errno is not None:
            raise OSError(e.errno, e.strerror or os.strerror(e.errno), str(path)) from e
        raise


class _Sink:
    """A binary file for ``torch.save`` that keeps the OSError a write raised (torch turns it into a RuntimeError)."""

    def __init__(self, f):
        self.f, self.error = f, None

    def write(self, data) -> int:
        try:
            return self.f.write(data)
        except OSError as e:
            self.error = e
            raise

    def flush(self) -> None:
        self.f.flush()


def read_checkpoint(path: str | os.PathLike) -> tuple[dict, dict]:
    """``(state, meta)`` of a checkpoint, with its format and digest checked (no expectations)."""
    return load_checkpoint(path, {})


def load_checkpoint(path: str | os.PathLike, expect: Mapping | None = None) -> tuple[dict, dict]:
    """Load ``(state, meta)`` from ``path``; refuse anything unsafe, damaged or mismatched.

    ``expect`` maps meta keys to the values this run needs (e.g.
    ``{"algo": "sac", "n_agents": 20, "layout": layout_meta(env.layout.slices)}``);
    each must equal the checkpoint's. Raises :class:`CheckpointError` with one
    line naming the file and the problem: missing, not a checkpoint, truncated
    or corrupted (unreadable or a digest mismatch), holding objects beyond
    plain data, or made for another algorithm, fleet size or layout.
    """
    path = Path(path)

    def fail(what: str):
        raise CheckpointError(_one_line(f"checkpoint {path}: {what}"))

    if not path.exists():
        fail("no such file")
    if not path.is_file():
        fail("is not a file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except RuntimeError as e:
        fail(f"truncated or corrupted, not a readable torch file ({_one_line(e)[:80]})")
    except Exception as e:  # pickle errors of every kind, and weights_only refusals
        if "Unsupported global" in str(e) or "GLOBAL" in str(e):
            fail("holds objects other than tensors and plain data; refused (weights_only)")
        fail(f"truncated or corrupted, not a readable torch file ({type(e).__name__})")
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        fail(f"not a {FORMAT} file")
    if payload.get("version") != VERSION:
        fail(f"format version {payload.get('version')!r}, this code reads version {VERSION}")
    meta_text, state = payload.get("meta"), payload.get("state")
    if not isinstance(meta_text, str) or "digest" not in payload:
        fail("corrupted (meta or digest missing)")
    if _digest(meta_text, state) != payload["digest"]:
        fail("corrupted (digest mismatch: its contents changed after it was written)")
    try:
        meta = json.loads(meta_text)
    except ValueError:
        fail("corrupted (meta is not JSON)")
    problem = meta_problem(meta)
    if problem is not None:
        fail(f"malformed ({problem})")
    check_expected(path, meta, expect)
    return _decode(state), meta


def check_expected(path: str | os.PathLike, meta: Mapping, expect: Mapping | None) -> None:
    """CheckpointError (one line naming ``path``) unless every key of ``expect`` equals the checkpoint
    meta's: :func:`load_checkpoint`'s check, for a caller that learns what to expect from the meta."""
    for key, want in (expect or {}).items():
        if key not in meta:
            raise CheckpointError(_one_line(f"checkpoint {path}: records no {key!r}; expected "
                                            f"{key}={_json_value(want)!r}"))
        have, want = meta[key], _json_value(want)
        if have != want:
            what = (f"was made for another observation layout ({_layout_difference(have, want)})" if key == "layout"
                    else f"was made for {key}={have!r}, this run needs {key}={want!r}")
            raise CheckpointError(_one_line(f"checkpoint {path}: {what}"))


def _layout_difference(have, want) -> str:
    try:
        h, w = {n: (a, b) for n, a, b in have}, {n: (a, b) for n, a, b in want}
    except (TypeError, ValueError):
        return "unreadable layout"
    for name in list(w) + list(h):
        if h.get(name) != w.get(name):
            return f"part {name!r}: checkpoint {h.get(name)}, this run {w.get(name)}"
    return "parts in another order"
