"""The server's arithmetic of DFRL and FedAvg (eqs. 26-27), as pure functions.

Every function takes numpy arrays (torch tensors are accepted and converted)
and returns numpy arrays; nothing here holds state.

- :func:`kl_matrix`: eq. (26), the mean KL divergence between every pair of
  policies on the same M virtual states, all U x U pairs at once.
- :func:`top_g`: for each UAV j, the G UAVs whose policies are closest to
  j's (smallest A[p, j]), j itself first.
- :func:`average`: eq. (27), theta_bar_j = the mean of the G chosen vectors.
- :func:`fedavg`: the FedAvg baseline, the mean of all vectors.

The ``valid`` masks drop UAVs whose upload was rejected or never arrived:
they are neither chosen for nor counted in anyone's aggregate.
"""

from __future__ import annotations

import numpy as np

__all__ = ["PROB_FLOOR", "kl_matrix", "top_g", "average", "fedavg", "as_numpy"]

#: Probabilities are clipped to at least this before the logarithm, so a
#: probability that underflowed to 0 contributes log(1e-12) = -27.6 instead of
#: -inf: A stays finite (at most about 27.6 + log D per state) and a UAV whose
#: policy gives an action probability 0 where another gives it weight is
#: still ranked as very dissimilar. The weights p in p log(p / q) are not
#: clipped, so an action of probability 0 under p contributes exactly 0.
PROB_FLOOR = 1e-12


def as_numpy(x, dtype=None) -> np.ndarray:
    """A numpy view/copy of an array or a (detached, CPU) torch tensor."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=dtype)


def _mask(valid, n: int) -> np.ndarray:
    if valid is None:
        return np.ones(n, dtype=bool)
    m = as_numpy(valid).astype(bool)
    if m.shape != (n,):
        raise ValueError(f"valid must be a ({n},) mask, got shape {m.shape}")
    return m


def kl_matrix(probs, floor: float = PROB_FLOOR) -> np.ndarray:
    """Eq. (26) for all pairs: A[p, j] = mean_m sum_d P[p,m,d] log(P[p,m,d] / P[j,m,d]).

    Args:
        probs: (U, M, D) each UAV's action (or skill) probabilities on the
            same M virtual states; rows sum to 1.
        floor: the probability clip inside the logarithms (:data:`PROB_FLOOR`).

    Returns:
        A (U, U) float64, A[p, j] = KL(pi_p || pi_j) averaged over the states;
        the diagonal is exactly 0 and rounding below 0 is clipped to 0.

    The U^2 pairs come from one matrix product: sum_{m,d} P[p] log P[j] is
    the (p, j) entry of P_flat @ logP_flat.T, with P_flat (U, M*D).
    """
    p = as_numpy(probs, np.float64)
    if p.ndim != 3 or min(p.shape) < 1:
        raise ValueError(f"probs must be (U, M, D) with every size >= 1, got shape {p.shape}")
    if not np.isfinite(p).all() or (p < 0).any():
        raise ValueError("probs must be finite and non-negative")
    U, M, _ = p.shape
    flat = p.reshape(U, -1)
    logp = np.log(np.maximum(flat, floor))
    self_term = np.einsum("ux,ux->u", flat, logp)  # sum p log p per UAV
    a = (self_term[:, None] - flat @ logp.T) / M
    np.fill_diagonal(a, 0.0)
    return np.maximum(a, 0.0)


def top_g(A, G: int, valid=None) -> np.ndarray:
    """For each UAV j, the G UAVs p with the smallest A[p, j], ascending.

    Row j starts with j itself (A[j, j] = 0, and j wins any tie at 0). Other
    ties go to the lower index (a stable sort), so the result is
    deterministic. NaN divergences sort last.

    Args:
        A: (U, U) divergences from :func:`kl_matrix` (column j: everyone vs j).
        G: group size, 1 <= G <= the number of valid UAVs.
        valid: optional (U,) mask; invalid UAVs are never chosen (only valid
            rows j get j first; the rows of invalid UAVs are filled from the
            valid ones and are meant to be ignored).

    Returns:
        (U, G) int64 indices.
    """
    a = as_numpy(A, np.float64)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f"A must be square (U, U), got shape {a.shape}")
    U = a.shape[0]
    ok = _mask(valid, U)
    if not 1 <= int(G) <= int(ok.sum()):
        raise ValueError(f"G must be in [1, {int(ok.sum())}] (the valid UAVs), got {G!r}")
    key = np.where(np.isnan(a), np.inf, a).T.copy()  # key[j, p] = A[p, j]
    idx = np.arange(U)
    key[idx, idx] = np.where(ok, -np.inf, key[idx, idx])
    key[:, ~ok] = np.nan  # after +inf: argsort puts NaN last
    order = np.argsort(key, axis=1, kind="stable")
    return order[:, : int(G)].astype(np.int64)


def average(params, groups) -> np.ndarray:
    """Eq. (27): theta_bar[j] = (1/G) sum over g of params[groups[j, g]].

    Args:
        params: (U, P) flat parameter vectors.
        groups: (U', G) indices into the U vectors (from :func:`top_g`).

    Returns:
        (U', P) in the dtype of ``params`` (float32 stays float32); computed
        as one (U', U) weight matrix times ``params``, so no (U', G, P)
        intermediate is built.
    """
    x = as_numpy(params)
    g = as_numpy(groups).astype(np.int64)
    if x.ndim != 2 or g.ndim != 2 or g.shape[1] < 1:
        raise ValueError(f"params must be (U, P) and groups (U', G >= 1), got {x.shape} and {g.shape}")
    if (g < 0).any() or (g >= x.shape[0]).any():
        raise ValueError(f"group indices must be in [0, {x.shape[0]})")
    w = np.zeros((g.shape[0], x.shape[0]), dtype=np.float64)
    np.add.at(w, (np.repeat(np.arange(g.shape[0]), g.shape[1]), g.ravel()), 1.0 / g.shape[1])
    dtype = x.dtype if x.dtype.kind == "f" else np.float64
    return (w.astype(dtype) @ x.astype(dtype, copy=False)).astype(dtype, copy=False)


def fedavg(params, valid=None) -> np.ndarray:
    """FedAvg's aggregate: (P,) the mean of the (valid) rows of params (U, P)."""
    x = as_numpy(params)
    if x.ndim != 2:
        raise ValueError(f"params must be (U, P), got shape {x.shape}")
    ok = _mask(valid, x.shape[0])
    if not ok.any():
        raise ValueError("fedavg needs at least one valid upload")
    return x[ok].mean(axis=0, dtype=np.float64).astype(x.dtype if x.dtype.kind == "f" else np.float64)
