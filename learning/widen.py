"""Carry a trained agent's state over to an observation with parts appended.

A fleet trained on one observation layout can start a run whose layout appends parts to it (the wind
estimate, ``--observe-wind``): every observation column it knew keeps its index, and the new columns
sit at the old observation's end, before any column a shared network appends (the airframe numbers).
:func:`widen_inputs` gives each new column zero weight in every network's input layer, zero optimiser
moments and zeros in the stored transitions. Where the new parts read zero (the wind estimate in still
air), the widened agent therefore acts and learns exactly as the old one did, and its stored
transitions say what was true when they were collected: no wind.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch

__all__ = ["appended_parts", "widen_inputs"]

#: The one integer in a learner's state that names the observation's width (the replay's).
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
    as are sequences of other lengths. An entry the fresh template does not hold yet (an optimiser's
    moments before its first step) is widened like the entries of its shape that it does hold, or kept
    where none of them changed. ``obs_dim`` integers grow by ``width``. Returns a new tree; ``state`` is not
    changed.
    """
    if isinstance(at, bool) or int(at) != at or at < 0 or isinstance(width, bool) or int(width) != width \
            or width < 1:
        raise ValueError(f"at must be an index >= 0 and width a count >= 1, got at={at!r}, width={width!r}")
    axes: dict[tuple[int, ...], int] = {}
    _widen(state, template, int(at), int(width), "state", axes)      # learns each widened shape's axis
    return _widen(state, template, int(at), int(width), "state", axes)


_MISSING = object()


def _widen(value, template, at: int, width: int, where: str, axes: dict):
    if isinstance(value, Mapping):
        if template is not _MISSING and not isinstance(template, Mapping):
            raise ValueError(f"{where}: a mapping where the wider agent has {type(template).__name__}")
        if template is not _MISSING and template and set(value) != set(template):
            raise ValueError(f"{where}: keys {sorted(map(str, value))} where the wider agent has "
                             f"{sorted(map(str, template))}")
        out = {}
        for k, v in value.items():
            if k in WIDTH_KEYS and isinstance(v, int) and not isinstance(v, bool):
                out[k] = v + width
            else:
                t = _MISSING if template is _MISSING else template.get(k, _MISSING)
                out[k] = _widen(v, t, at, width, f"{where}[{k!r}]", axes)
        return out
    if isinstance(value, (torch.Tensor, np.ndarray)):
        return _widen_array(value, template, at, width, where, axes)
    if isinstance(value, Sequence) and not isinstance(value, (str, bytes)):
        if template is _MISSING:
            return type(value)(_widen(v, _MISSING, at, width, f"{where}[{i}]", axes) for i, v in enumerate(value))
        if not isinstance(template, Sequence) or len(value) != len(template):
            raise ValueError(f"{where}: {len(value)} entries where the wider agent has "
                             f"{len(template) if isinstance(template, Sequence) else type(template)}")
        return type(value)(_widen(v, t, at, width, f"{where}[{i}]", axes)
                           for i, (v, t) in enumerate(zip(value, template)))
    return value


def _widen_array(value, template, at: int, width: int, where: str, axes: dict):
    have = tuple(value.shape)
    if template is _MISSING:
        axis = axes.get(have)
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
            if axes.setdefault(have, axis) != axis:
                raise ValueError(f"{where}: entries of shape {have} widen on axes {axes[have]} and {axis}")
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
