"""Policy-similarity outputs: the KL heatmap (Fig. 6), the mean-KL curve (Fig. 8b, 8d), the per-episode NPZ.

The figures and the NPZ come back as objects and bytes; the caller writes
them (``mjsim.outputs.write_figure`` / ``write_bytes``, atomically), since
``federation`` never imports ``mjsim``.
"""

from __future__ import annotations

import io
import textwrap
from collections.abc import Mapping, Sequence

import numpy as np

from federation.aggregate import as_numpy

__all__ = ["mean_kl", "kl_heatmap", "mean_kl_curve", "kl_npz", "read_kl_npz"]

#: Fig. 6 maps KL 0 to "high similarity" and 10 to "low similarity".
KL_VMAX = 10.0


def mean_kl(A) -> float:
    """Mean of the finite off-diagonal entries of a KL matrix (NaN when there are none)."""
    a = as_numpy(A, np.float64)
    off = a[~np.eye(a.shape[0], dtype=bool)]
    off = off[np.isfinite(off)]
    return float(off.mean()) if off.size else float("nan")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def kl_heatmap(A, title: str = "", vmax: float = KL_VMAX):
    """Heatmap figure of A[p, j] = KL(pi_p || pi_j) for all UAV pairs, 1-based indices like Fig. 6.

    Colours are clipped to [0, vmax] (the paper's 0-10); missing pairs (NaN) are grey.
    """
    plt = _pyplot()
    a = as_numpy(A, np.float64)
    U = a.shape[0]
    fig, ax = plt.subplots(figsize=(5.6, 4.8))
    cmap = plt.get_cmap("viridis_r").with_extremes(bad="0.8")
    im = ax.imshow(np.ma.masked_invalid(a), cmap=cmap, vmin=0.0, vmax=vmax, origin="upper")
    ticks = np.arange(0, U, max(1, U // 10))
    ax.set_xticks(ticks, [str(t + 1) for t in ticks])
    ax.set_yticks(ticks, [str(t + 1) for t in ticks])
    ax.set(xlabel="UAV j (reference policy)", ylabel="UAV p")
    # Wrapped: a long caller's title would otherwise run off the figure's left edge.
    ax.set_title(textwrap.fill(title or f"KL(pi_p || pi_j), mean {mean_kl(a):.3g}", 48), fontsize="medium")
    fig.colorbar(im, ax=ax, label="KL divergence (nats), clipped")
    fig.tight_layout()
    return fig


def mean_kl_curve(curves: Mapping[str, tuple[Sequence, Sequence]], title: str = ""):
    """Figure of mean KL against episode, one line per label: ``{label: (episodes, matrices or means)}``.

    Each value sequence holds either (U, U) KL matrices (reduced by
    :func:`mean_kl`) or the means already.
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    for label, (episodes, values) in curves.items():
        y = [mean_kl(v) if np.ndim(v) == 2 else float(v) for v in values]
        ax.plot(np.asarray(episodes), y, lw=1.4, label=label)
    ax.set(xlabel="episode", ylabel="mean KL divergence (nats)", title=title or "policy similarity over training")
    if len(curves) > 1:
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def kl_npz(episodes: Sequence[int], matrices: Sequence) -> bytes:
    """Every episode's KL matrix as NPZ bytes: ``episode`` (N,) int64 and ``kl`` (N, U, U) float64 (NaN: no copy)."""
    ep = np.asarray(episodes, dtype=np.int64)
    kl = np.stack([as_numpy(m, np.float64) for m in matrices]) if len(matrices) else np.zeros((0, 0, 0))
    if kl.shape[0] != ep.shape[0]:
        raise ValueError(f"{ep.shape[0]} episodes but {kl.shape[0]} matrices")
    buf = io.BytesIO()
    np.savez_compressed(buf, episode=ep, kl=kl)
    return buf.getvalue()


def read_kl_npz(path) -> tuple[np.ndarray, np.ndarray]:
    """(episodes, matrices) from a file of :func:`kl_npz`'s bytes."""
    with np.load(path) as z:
        return z["episode"].copy(), z["kl"].copy()
