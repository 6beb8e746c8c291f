"""Carry a trained agent's state over to an observation with parts appended.

A fleet trained on one observation layout can start a run whose layout appends parts to it (the wind
estimate, ``--observe-wind``; the teammates of shared areas, ``--uavs-per-area``): every observation
column it knew keeps its index, and the new columns sit at the old observation's end, before any column
a shared network appends (the airframe numbers).
:func:`widen_inputs` gives each new column zero weight in every network's input layer, zero optimiser
moments and zeros in the stored transitions. Where the new parts read zero (the wind estimate in still
air), the widened agent therefore acts and learns exactly as the old one did; where they do not (the
teammates of a shared area) it starts acting as the old one did and learns from there. Its stored
transitions say what was true when they were collected: no wind, no teammate (all zeros is the
teammates part's "none").
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch

__all__ = ["appended_parts", "widen_inputs"]

#: The integers in a learner's state that name the observation's width (the replay's).
WIDTH_KEYS = ("obs_dim",)


def appended_parts(have, want) -> tuple[int, int, tuple[str, ...]] | None:
    """Where and how wide the parts are that layout ``want`` appends to layout ``have`` (both as
    ``[[name, start, stop], ...]``, :func:`~learning.checkpoint.layout_meta`): ``(at, width, names)``, or
    None unless every part of ``have`` is in ``want`` at the same columns, first, and ``want`` is wider."""
    try:
        have = [(str(n), int(a), int(b)) for n, a, b in have]
        want = [(str(n), int(a), int(b)) for n, a, b in want]
    except (TypeError, ValueError):
        return None
    if len(want) <= len(have) or want[:len(have)] != have:
        return None
    at = have[-1][2] if have else 0
    if want[len(have)][1] != at:
        return None
    return at, want[-1][2] - at, tuple(n for n, _, _ in want[len(have):])


def widen_inputs(state, template, at: int, width: int):
    """``state`` with ``width`` zero entries inserted at index ``at`` wherever the agent built for the wider
    observation (its :meth:`state_dict`, ``template``) has an axis ``width`` longer.

    Arrays and tensors whose shapes equal the template's are kept as they are; one that differs from it
    in one axis by exactly ``width`` is widened on that axis, an axis the fresh template holds empty (its
    unfilled replay) being free to hold any length; any other difference is a ValueError naming its place,
    as are sequences of other lengths. An entry the template does not hold in that form (an optimiser's
    moments before its first step, skills a load replaces) is widened like the template's entries of its
    shape, kept where none of them changed, and a ValueError where entries of its shape were both widened
    and kept (an optimiser's moment could belong to either). ``obs_dim`` integers grow by ``width``.
    Returns a new tree; ``state`` is not changed.
    """
    if isinstance(at, bool) or int(at) != at or at < 0 or isinstance(width, bool) or int(width) != width \
            or width < 1:
        raise ValueError(f"at must be an index >= 0 and width a count >= 1, got at={at!r}, width={width!r}")
    shapes = _Shapes()
    _widen(state, template, int(at), int(width), "state", shapes, build=False)  # learns each shape's fate
    return _widen(state, template, int(at), int(width), "state", shapes, build=True)


_MISSING = object()


class _Shapes:
    """What the template-matched entries of each shape became: the axes they widened on (None: kept)."""

    def __init__(self):
        self.fates: dict[tuple[int, ...], set] = {}

    def saw(self, shape: tuple[int, ...], axis: int | None) -> None:
        self.fates.setdefault(shape, set()).add(axis)

    def axis_of(self, shape: tuple[int, ...], where: str) -> int | None:
        fates = self.fates.get(shape, {None})
        if len(fates) > 1:
            raise ValueError(f"{where}: entries of shape {shape} were widened on axes {sorted(map(str, fates))}; "
                             "one the fresh agent does not hold cannot be told apart")
        return next(iter(fates))


def _widen(value, template, at: int, width: int, where: str, shapes: _Shapes, build: bool):
    if isinstance(value, Mapping):
        if not isinstance(template, Mapping) or set(value) != set(template):
            template = _MISSING  # another form than the fresh agent's: by shape alone
        out = {}
        for k, v in value.items():
            if k in WIDTH_KEYS and isinstance(v, int) and not isinstance(v, bool):
                out[k] = v + width
            else:
                t = _MISSING if template is _MISSING else template[k]
                out[k] = _widen(v, t, at, width, f"{where}[{k!r}]", shapes, build)
        return out
    if isinstance(value, (torch.Tensor, np.ndarray)):
        return _widen_array(value, template, at, width, where, shapes, build)
    if isinstance(value, Sequence) and not isinstance(value, (str, bytes)):
        if template is not _MISSING and not (isinstance(template, Sequence) and len(value) == len(template)):
            raise ValueError(f"{where}: {len(value)} entries where the wider agent has "
                             f"{len(template) if isinstance(template, Sequence) else type(template).__name__}")
        templates = [_MISSING] * len(value) if template is _MISSING else template
        return type(value)(_widen(v, t, at, width, f"{where}[{i}]", shapes, build)
                           for i, (v, t) in enumerate(zip(value, templates)))
    return value


def _widen_array(value, template, at: int, width: int, where: str, shapes: _Shapes, build: bool):
    have = tuple(value.shape)
    if template is _MISSING:
        if not build:
            return None
        axis = shapes.axis_of(have, where)
    else:
        want = tuple(getattr(template, "shape", ()))
        grew = [i for i, (h, w) in enumerate(zip(have, want)) if h != w and w != 0]
        if len(have) == len(want) and not grew:
            axis = None
        else:
            if len(have) != len(want) or len(grew) != 1 or want[grew[0]] - have[grew[0]] != width \
                    or at > have[grew[0]]:
                raise ValueError(f"{where}: shape {have} cannot become {want} by {width} columns inserted at {at}")
            axis = grew[0]
        if not build:
            shapes.saw(have, axis)
            return None
    if axis is None:
        return value.clone() if isinstance(value, torch.Tensor) else value.copy()
    shape = list(have)
    shape[axis] = width
    if isinstance(value, torch.Tensor):
        zeros = torch.zeros(shape, dtype=value.dtype, device=value.device)
        return torch.cat([value.narrow(axis, 0, at), zeros, value.narrow(axis, at, have[axis] - at)], dim=axis)
    zeros = np.zeros(shape, value.dtype)
    return np.concatenate([np.take(value, range(at), axis), zeros, np.take(value, range(at, have[axis]), axis)],
                          axis=axis)
