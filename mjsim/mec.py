"""Mobile-edge-computing accounting: UE motion, tasks, uplink, UAV compute, metrics.

Implements the paper's section III-B/III-C (eqs. 9-16) for all areas at once;
per-UE state is shaped ``(U, K)``, one row per UAV. With one UAV per area (the
paper's setting) a row is an area. With ``uavs_per_area`` = n > 1 the n
consecutive UAVs of an area share its K UEs: every row of the area holds the
same UE state, each UE uploads to at most one of them (the covering UAV with the
best eq. (11) rate, the lowest index on a tie), and after each slot the rows
take the backlog the serving UAV left. The per-slot work runs
in two compiled kernels (numba): the UE walk, and everything from task
generation to the metrics; rates and the random draws stay numpy calls.

Units: bytes (1 KB = 1000 bytes), CPU cycles, seconds, metres, watts, joules.

Decisions (see also ``MecModel``):

* UE motion (eq. 9): a stride that would leave the area or touch a building
  (boundary included, as ``City.blocked``) is not taken; the UE stays put for
  that slot. Each step, UEs move first, so positions, distances, coverage and
  rates reported after ``step`` all refer to the same (slot-end) positions,
  which are held for the whole slot.
* Tasks: each slot starts with generation of ``task_bytes`` (10 KB, 1e7
  cycles), clipped so the backlog never exceeds the cap ``backlog_cap``
  (1 MB); ``t_full`` is the slot-start time at which the cap was reached.
  Cycles are proportional to bytes (``cycles_per_byte`` = 1e7 / 1e4), the
  initial 300-500 KB backlog included.
* Offloading: a UE strictly inside its UAV's ``coverage_radius`` uploads from
  the slot start at its eq. (11) rate on its own channel. One *task* of eq.
  (12) is the chunk a UE uploads within one slot (``T_task(t)`` is summed
  over slots in eq. 14); a backlog needing more than a slot is uploaded as
  one chunk per slot. Per chunk: ``T_w`` = slot start - ``t_full`` (0 unless
  the UE was full), ``T_r`` = upload time in the slot, ``T_q`` = admission -
  arrival, ``T_c`` = completion - admission.
* Compute: up to ``W_j`` tasks run in parallel, each at ``f_max / n_running``
  (processor sharing); the rest wait FIFO by arrival time. Exact event-driven
  schedule per UAV (``_ps_fifo``): each pass is an arrival, a completion or
  the slot end, so a slot costs O(M) passes for a pool of M tasks (carried +
  this slot's chunks). Events falling exactly on the slot end (a chunk that
  took the whole slot to upload) are handled in that slot, so one UAV's
  schedule never depends on the rest of the fleet.
* Metrics: processed bytes (``Lambda*_j``, eq. 13) count completed tasks; a
  task's ``T_task`` enters eq. (14) when it completes (tasks still in flight
  at the end are not counted); eta is 0 while no energy has been spent.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numba
import numpy as np

from . import areas
from .city import City, outside_area, pad_boxes
from .fleet import ALTITUDE, FleetParams, UavSpec, check_fleet

KB = 1000.0
"""Bytes per KB (decimal)."""
BACKLOG_CAP = 1000 * KB
"""Lambda_max, bytes: a UE pauses task generation at this backlog."""

BANDWIDTH = 1e6
TX_POWER = 0.1
CHANNEL_GAIN = 1.42e-4
ANTENNA_GAIN = 2.2846
NOISE_POWER = 1e-12
"""sigma^2, W: the paper's -90 dBm taken as the channel's total noise power."""

def uplink_rate(
    d: np.ndarray | float,
    bandwidth: float = BANDWIDTH,
    tx_power: float = TX_POWER,
    channel_gain: float = CHANNEL_GAIN,
    antenna_gain: float = ANTENNA_GAIN,
    noise_power: float = NOISE_POWER,
    altitude: float = ALTITUDE,
) -> np.ndarray:
    """Eq. (11) uplink rate in bits/s at 2-D UE-UAV distance ``d`` (m)."""
    d = np.asarray(d, dtype=float)
    if not np.all(np.isfinite(d)) or np.any(d < 0):
        raise ValueError("distances must be finite and non-negative")
    for name, v in (("bandwidth", bandwidth), ("tx_power", tx_power),
                    ("channel_gain", channel_gain), ("antenna_gain", antenna_gain),
                    ("noise_power", noise_power)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be positive and finite, got {v!r}")
    if not (math.isfinite(altitude) and altitude >= 0):
        raise ValueError(f"altitude must be non-negative, got {altitude!r}")
    alpha = channel_gain * antenna_gain / noise_power
    snr = alpha * tx_power / (altitude**2 + d**2)
    return bandwidth * np.log1p(snr) / math.log(2.0)


def _readonly(a: np.ndarray) -> np.ndarray:
    v = a.view()
    v.flags.writeable = False
    return v


def _positive(name: str, v: float, allow_zero: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f"{name} must be {'non-negative' if allow_zero else 'positive'}, got {v!r}")
    return v


# Task states in the UAV pool. Admitted tasks are a row prefix (FIFO), so
# only "running" and "done" need telling apart from "queued".
_EMPTY, _QUEUED, _RUNNING, _DONE = 0, 1, 2, 3
# Running tasks whose finish times agree to this relative tolerance finish
# together; it stops float noise from splitting a tie into two events.
_TIE_REL = 1e-9
# Cell side, m, of the grid that pre-filters the UE-in-building test.
_CELL = 5.0
# Float fields of the pool, rows of ``_Pool.f``.
_BYTES, _REM, _START, _ARR, _ADM, _TW, _TDONE = range(7)
_N_FLOAT = 7
# Rows of the per-UAV accumulators ``MecModel._acc``.
_PROCESSED, _ENERGY, _TASK_TIME, _PART_TW, _PART_TR, _PART_TQ, _PART_TC = range(7)
_N_ACC = 7
# Rows of the per-slot float results of ``_slot_kernel``.
_SLOT_FIELDS = ("processed_bytes", "task_time", "observed_coverage", "delta_observed_coverage",
                "delta_coverage", "delta_eta", "waiting_time", "delta_waiting", "full_waiting")
# Rows of the per-task float results, the ``completed`` keys after "uav", "ue".
_TASK_FIELDS = ("bytes", "t_w", "t_r", "t_q", "t_c", "t_task", "t_arrive", "t_admit", "t_done")


@numba.njit(cache=True)
def _blocked_kernel(p, grid, box_c, box_half):
    """``City.blocked`` (margin 0) of points ``p`` ``(U, N, 2)``, area u's boxes for row u."""
    u_n, n = p.shape[0], p.shape[1]
    top = grid.shape[1] - 1.0
    out = np.zeros((u_n, n), dtype=np.bool_)
    for u in range(u_n):
        for i in range(n):
            x, y = p[u, i, 0], p[u, i, 1]
            cx, cy = math.floor(x / _CELL), math.floor(y / _CELL)
            ci, cj = min(max(cx, 0.0), top), min(max(cy, 0.0), top)
            # Only points in a cell a box touches, or off the grid, get the exact test.
            if ci == cx and cj == cy and not grid[u, int(ci), int(cj)]:
                continue
            for b in range(box_c.shape[1]):
                # City.blocked's own arithmetic, so edge points agree bit for bit.
                if abs(x - box_c[u, b, 0]) <= box_half[u, b, 0] and abs(y - box_c[u, b, 1]) <= box_half[u, b, 1]:
                    out[u, i] = True
                    break
    return out


@numba.njit(cache=True)
def _walk_kernel(xy, theta, stride, size, grid, box_c, box_half, uav_xy, radii, link):
    """Eq. (9) strides of all UEs in directions ``theta`` (refused off the area
    or into a building), then the links to the UAVs at ``uav_xy``: distance,
    eq. (11)'s SNR, strictly inside coverage / observe radius (``radii``
    ``(2, U)``). ``link`` is (SNR numerator, altitude squared). New arrays."""
    u_n, k_n = theta.shape
    snr0, h2 = link
    cand = np.empty_like(xy)
    for u in range(u_n):
        for i in range(k_n):
            cand[u, i, 0] = xy[u, i, 0] + stride * math.cos(theta[u, i])
            cand[u, i, 1] = xy[u, i, 1] + stride * math.sin(theta[u, i])
    blocked = _blocked_kernel(cand, grid, box_c, box_half)
    dist = np.empty((u_n, k_n))
    snr = np.empty((u_n, k_n))
    in_cov = np.empty((u_n, k_n), dtype=np.bool_)
    observed = np.empty((u_n, k_n), dtype=np.bool_)
    for u in range(u_n):
        s = size[u]
        for i in range(k_n):
            x, y = cand[u, i, 0], cand[u, i, 1]
            if x < 0 or y < 0 or x > s or y > s or blocked[u, i]:
                x, y = xy[u, i, 0], xy[u, i, 1]
                cand[u, i, 0], cand[u, i, 1] = x, y
            d = math.hypot(x - uav_xy[u, 0], y - uav_xy[u, 1])
            dist[u, i] = d
            snr[u, i] = snr0 / (h2 + d * d)
            in_cov[u, i] = d < radii[0, u]
            observed[u, i] = d < radii[1, u]
    return cand, dist, snr, in_cov, observed


@numba.njit(cache=True)
def _ps_fifo(pf, st, m, tag, t0, t1, f, w):
    """Processor sharing with FIFO admission of one UAV's pool over [t0, t1].

    ``pf`` ``(7, C)`` and ``st`` ``(C,)`` are the UAV's pool row (first ``m``
    entries live, sorted by arrival, running tasks first); ``tag`` is scratch.
    Up to ``w`` admitted tasks run, each at ``f / n_running``. Exact events:
    each pass is an arrival, a completion or the slot end; at the slot end it
    goes on while arrivals, admissions or completions fall exactly on t1, so
    the result depends on this UAV's pool alone. Updates the row in place and
    returns the number of passes.

    All running tasks gain service at the same rate, so one counter ``serv``
    (cycles given to each running task since t0) replaces per-task updates: a
    running task finishes when ``serv`` reaches its tag = cycles left +
    ``serv`` at admission.
    """
    n_run = 0
    n_arr = 0
    for j in range(m):
        if st[j] == _RUNNING:
            tag[j] = pf[_REM, j]
            n_run += 1
        else:
            tag[j] = np.inf
        if pf[_ARR, j] <= t0:
            n_arr += 1
    n_adm = n_run  # running tasks are the admitted prefix
    lo = 0  # tags before lo are all inf (done)
    serv = 0.0
    clock = t0
    passes = 0
    while True:
        at_end = clock >= t1
        changed = False
        q_new = min(n_adm + (w - n_run), n_arr)
        if q_new > n_adm:  # FIFO admission of the arrived prefix
            for j in range(n_adm, q_new):
                pf[_ADM, j] = clock
                tag[j] = pf[_REM, j] + serv
            n_run += q_new - n_adm
            n_adm = q_new
            changed = True
        share = f / max(n_run, 1)
        while lo < n_adm and tag[lo] == np.inf:
            lo += 1
        tmin = np.inf
        for j in range(lo, n_adm):
            tmin = min(tmin, tag[j])
        rmin = max(tmin - serv, 0.0)  # float overshoot must not turn time back
        t_cmp = clock + rmin / share
        t_arr = pf[_ARR, n_arr] if n_arr < m else np.inf
        nxt = min(min(t_cmp, t_arr), t1)
        serv += (nxt - clock) * share
        if t_arr <= nxt:
            n_arr += 1
            changed = True
        if t_cmp <= nxt:
            # Tags within a relative hair of the minimum finish together,
            # so float noise cannot split one tie into two events.
            thr = tmin + rmin * _TIE_REL
            for j in range(lo, n_adm):
                if tag[j] <= thr:
                    pf[_TDONE, j] = nxt
                    tag[j] = np.inf
                    n_run -= 1
            changed = True
        clock = nxt
        passes += 1
        if at_end and not changed:
            break
        # Every pass but the last two admits, counts an arrival or completes.
        if passes > 3 * m + 2:
            raise RuntimeError("compute event loop exceeded its bound")
    for j in range(m):
        if j < n_adm:
            if tag[j] < np.inf:
                pf[_REM, j] = tag[j] - serv
                st[j] = _RUNNING
            else:
                pf[_REM, j] = 0.0
                st[j] = _DONE
    return passes


@numba.njit(cache=True)
def _merge_row(pf, pi, st, m, new_f, new_ue, n_new, keys, order, tmp_f, tmp_i, tmp_s):
    """Drop the row's done (emptied) tasks, append ``n_new`` new ones, stable-sort
    by arrival (carried tasks ahead of new ties). Returns the new live count."""
    n_car = 0
    for j in range(m):
        if st[j] != _EMPTY:
            for r in range(_N_FLOAT):
                tmp_f[r, n_car] = pf[r, j]
            tmp_i[n_car] = pi[j]
            tmp_s[n_car] = st[j]
            keys[n_car] = pf[_ARR, j]
            n_car += 1
    for i in range(n_new):
        for r in range(_N_FLOAT):
            tmp_f[r, n_car + i] = new_f[r, i]
        tmp_i[n_car + i] = new_ue[i]
        tmp_s[n_car + i] = _QUEUED
        keys[n_car + i] = new_f[_ARR, i]
    n = n_car + n_new
    # Stable insertion sort of the order (numba's argsort takes seconds to
    # compile); the carried prefix is sorted already, so only new tasks move.
    for j in range(n):
        o, key, i = j, keys[j], j - 1
        while i >= 0 and keys[order[i]] > key:
            order[i + 1] = order[i]
            i -= 1
        order[i + 1] = o
    for j in range(n):
        o = order[j]
        for r in range(_N_FLOAT):
            pf[r, j] = tmp_f[r, o]
        pi[j] = tmp_i[o]
        st[j] = tmp_s[o]
    for j in range(n, m):  # padding: no bytes, never an arrival
        for r in range(_N_FLOAT):
            pf[r, j] = 0.0
        pf[_ARR, j] = np.inf
        pi[j] = 0
        st[j] = _EMPTY
    return n


@numba.njit(cache=True)
def _slot_kernel(rate, in_cov, observed, backlog, t_full, generated, covered_ever,
                 pf, pue, state, n, acc, prev_obs_cov, energy, scalars, cpu_hz, parallel):
    """One slot of every area after the UE walk: generation, upload, pool merge,
    compute schedule, harvest and the per-UAV metrics (see ``MecModel.step``).

    ``pf``, ``pue``, ``state``, ``n`` are the ``_Pool`` arrays; ``scalars`` are
    t0, t1, dt, task bytes, cap, cycles per byte and the horizon in s. The
    pool, ``generated``, ``covered_ever`` and ``acc`` are updated in place. Returns
    the new backlog and t_full, the slot's uploads and generation ``(U, K)``,
    the per-UAV results (rows ``_SLOT_FIELDS``; ints: covered, observed, newly
    covered, tasks completed), the completed tasks (rows ``_TASK_FIELDS``;
    ints: UAV, UE) and the most event passes of a UAV.
    """
    t0, t1, dt, task_bytes, cap, cpb, horizon_s = scalars
    u_n, k_n = rate.shape
    cap_n = state.shape[1]
    new_backlog = np.empty((u_n, k_n))
    new_t_full = np.empty((u_n, k_n))
    up = np.zeros((u_n, k_n))
    gen = np.empty((u_n, k_n))
    new_f = np.zeros((_N_FLOAT, k_n))
    new_ue = np.empty(k_n, dtype=np.int64)
    keys = np.empty(cap_n)
    order = np.empty(cap_n, dtype=np.int64)
    tmp_f = np.empty((_N_FLOAT, cap_n))
    tmp_i = np.empty(cap_n, dtype=np.int64)
    tmp_s = np.empty(cap_n, dtype=np.int8)
    tag = np.empty(cap_n)
    events = 0
    n_done = 0
    for u in range(u_n):
        n_new = 0
        for i in range(k_n):
            # Generation at the slot start, clipped at the cap.
            b0 = backlog[u, i]
            b = min(b0 + task_bytes, cap)
            gen[u, i] = b - b0
            generated[u, i] += b - b0
            tf = t_full[u, i]
            if b >= cap and math.isnan(tf):
                tf = t0
            # Upload from the slot start, one chunk per UE and slot.
            if in_cov[u, i]:
                bps = rate[u, i] / 8.0  # bytes/s
                x = min(b, bps * dt)
                if x > 0:
                    up[u, i] = x
                    emptied = x >= b
                    # An emptied UE finishes at backlog / rate; otherwise it sent all slot.
                    tau = min(b / bps if emptied else dt, dt)
                    new_f[_BYTES, n_new] = x
                    new_f[_REM, n_new] = x * cpb
                    new_f[_START, n_new] = t0
                    new_f[_ARR, n_new] = t0 + tau
                    new_f[_TW, n_new] = 0.0 if math.isnan(tf) else t0 - tf
                    new_ue[n_new] = i
                    n_new += 1
                    b = 0.0 if emptied else b - x
            new_backlog[u, i] = b
            new_t_full[u, i] = np.nan if b < cap else tf
        n[u] = _merge_row(pf[u], pue[u], state[u], n[u], new_f, new_ue, n_new, keys, order, tmp_f, tmp_i, tmp_s)
        events = max(events, _ps_fifo(pf[u], state[u], n[u], tag, t0, t1, cpu_hz[u], parallel[u]))
        for j in range(n[u]):
            n_done += state[u, j] == _DONE

    slot_f = np.zeros((len(_SLOT_FIELDS), u_n))
    slot_i = np.zeros((4, u_n), dtype=np.int64)
    done_f = np.empty((len(_TASK_FIELDS), n_done))
    done_i = np.empty((2, n_done), dtype=np.int64)
    d = 0
    for u in range(u_n):
        r = pf[u]
        processed = task_time = s_tw = s_tr = s_tq = s_tc = 0.0
        for j in range(n[u]):
            if state[u, j] != _DONE:
                continue
            t_w, t_r = r[_TW, j], r[_ARR, j] - r[_START, j]
            t_q, t_c = r[_ADM, j] - r[_ARR, j], r[_TDONE, j] - r[_ADM, j]
            t_task = t_w + (r[_TDONE, j] - r[_START, j])
            # Rows in _TASK_FIELDS order.
            done_f[0, d], done_f[1, d], done_f[2, d] = r[_BYTES, j], t_w, t_r
            done_f[3, d], done_f[4, d], done_f[5, d] = t_q, t_c, t_task
            done_f[6, d], done_f[7, d], done_f[8, d] = r[_ARR, j], r[_ADM, j], r[_TDONE, j]
            done_i[0, d], done_i[1, d] = u, pue[u, j]
            d += 1
            processed += r[_BYTES, j]
            task_time += t_task
            s_tw += t_w
            s_tr += t_r
            s_tq += t_q
            s_tc += t_c
            # Harvested: the slot is dropped at the next merge and holds no bytes.
            state[u, j] = _EMPTY
            r[_BYTES, j] = 0.0
            slot_i[3, u] += 1
        n_cov = n_obs = n_new_cov = n_ever0 = n_full = 0
        for i in range(k_n):
            n_ever0 += covered_ever[u, i]
            if in_cov[u, i] and not covered_ever[u, i]:
                n_new_cov += 1
                covered_ever[u, i] = True
            n_cov += in_cov[u, i]
            n_obs += observed[u, i]
            n_full += not math.isnan(new_t_full[u, i])
        w_prev = (acc[_TASK_TIME, u] + horizon_s * (k_n - n_ever0)) / k_n
        acc[_PROCESSED, u] += processed
        acc[_TASK_TIME, u] += task_time
        acc[_ENERGY, u] += energy[u]
        acc[_PART_TW, u] += s_tw
        acc[_PART_TR, u] += s_tr
        acc[_PART_TQ, u] += s_tq
        acc[_PART_TC, u] += s_tc
        obs_cov = n_cov / max(n_obs, 1) if n_obs > 0 else 0.0
        w_now = (acc[_TASK_TIME, u] + horizon_s * (k_n - n_ever0 - n_new_cov)) / k_n
        e = energy[u]
        # Rows in _SLOT_FIELDS order.
        slot_f[0, u], slot_f[1, u] = processed, task_time
        slot_f[2, u], slot_f[3, u] = obs_cov, obs_cov - prev_obs_cov[u]
        slot_f[4, u], slot_f[5, u] = n_new_cov / k_n, processed / KB / e if e > 0 else 0.0
        slot_f[6, u], slot_f[7, u], slot_f[8, u] = w_now, w_now - w_prev, dt * n_full
        slot_i[0, u], slot_i[1, u], slot_i[2, u] = n_cov, n_obs, n_new_cov
    return new_backlog, new_t_full, up, gen, slot_f, slot_i, done_f, done_i, events


@numba.njit(cache=True)
def _associate_kernel(in_cov, dist, n, serving, server):
    """``MecModel._associate`` with ``n`` UAVs per area: ``server`` (A, K) the serving UAV's place in its area
    (-1: none covers the UE), ``serving`` (U, K) True at the server's row."""
    u_n, k_n = in_cov.shape
    for a0 in range(0, u_n, n):
        for i in range(k_n):
            best, d_best = -1, np.inf
            for r in range(n):
                # Strictly nearer: a tie stays with the lower index.
                if in_cov[a0 + r, i] and dist[a0 + r, i] < d_best:
                    best, d_best = r, dist[a0 + r, i]
            server[a0 // n, i] = best
            for r in range(n):
                serving[a0 + r, i] = r == best


@numba.njit(cache=True)
def _share_kernel(x, server, n):
    """Copy every UE's entry of its server's row (the area's first row where none served) to the area's rows."""
    u_n, k_n = x.shape
    for a0 in range(0, u_n, n):
        for i in range(k_n):
            v = x[a0 + max(server[a0 // n, i], 0), i]
            for r in range(n):
                x[a0 + r, i] = v


class _Pool:
    """UAV task pools: row u of each array holds UAV u's tasks, the first
    ``n[u]`` live and sorted by arrival (FIFO), padding after them.

    ``f`` ``(U, 7, C)`` holds the float fields (``_BYTES`` ... ``_TDONE``),
    ``ue`` and ``state`` ``(U, C)``; the capacity C grows on demand.
    """

    def __init__(self, u: int, capacity: int) -> None:
        self.f = np.zeros((u, _N_FLOAT, capacity))
        self.f[:, _ARR] = np.inf  # padding must never look like an arrival
        self.ue = np.zeros((u, capacity), dtype=np.int64)
        self.state = np.zeros((u, capacity), dtype=np.int8)
        self.n = np.zeros(u, dtype=np.int64)

    def reserve(self, extra: int) -> None:
        """Make room for ``extra`` more tasks in every row."""
        need = int(self.n.max()) + extra
        cap = self.state.shape[1]
        if need <= cap:
            return
        new = _Pool(len(self.n), max(need, 2 * cap))
        new.f[:, :, :cap] = self.f
        new.ue[:, :cap] = self.ue
        new.state[:, :cap] = self.state
        new.n = self.n
        self.f, self.ue, self.state = new.f, new.ue, new.state

    def in_flight_bytes(self) -> np.ndarray:
        # Harvest zeroes done tasks and padding holds 0 bytes; summing the same
        # width as the live rows keeps numpy's summation order.
        return self.f[:, _BYTES, : int(self.n.max())].sum(axis=1)


class MecModel:
    """MEC state of U areas with K UEs each, one UAV per area.

    ``uav_xy`` passed to :meth:`step` is taken as the UAV's position for the
    whole slot (callers pass the slot-end position). Call :meth:`reset` before
    stepping; an episode lasts ``horizon`` slots of ``dt`` seconds.
    """

    def __init__(
        self,
        specs: Sequence[UavSpec],
        cities: Sequence[City],
        n_ues: int = 100,
        horizon: int = 150,
        dt: float = 1.0,
        *,
        stride: float = 1.0,
        initial_backlog: tuple[float, float] = (300 * KB, 500 * KB),
        task_bytes: float = 10 * KB,
        cycles_per_byte: float = 1e7 / (10 * KB),
        backlog_cap: float = BACKLOG_CAP,
        bandwidth: float = BANDWIDTH,
        tx_power: float = TX_POWER,
        channel_gain: float = CHANNEL_GAIN,
        antenna_gain: float = ANTENNA_GAIN,
        noise_power: float = NOISE_POWER,
        altitude: float = ALTITUDE,
        uavs_per_area: int = 1,
    ) -> None:
        for name, v in (("n_ues", n_ues), ("horizon", horizon), ("uavs_per_area", uavs_per_area)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        self.uavs_per_area = n_per = int(uavs_per_area)
        specs, cities = list(specs), list(cities)
        if n_per > 1:
            cities = areas.uav_cities(cities, n_per, len(specs))  # one row per UAV
        # Areas may differ in size here; the physics asks for one size.
        specs, cities = check_fleet(specs, cities, same_size=False)
        self.n_uavs = len(specs)
        self.n_areas = self.n_uavs // n_per
        #: The first row (UAV) of each area.
        self._first = np.arange(self.n_areas) * n_per
        self.n_ues = int(n_ues)
        self.horizon = int(horizon)
        self.dt = _positive("dt", dt)
        self.stride = _positive("stride", stride, allow_zero=True)
        self.task_bytes = _positive("task_bytes", task_bytes, allow_zero=True)
        self.cycles_per_byte = _positive("cycles_per_byte", cycles_per_byte)
        self.backlog_cap = _positive("backlog_cap", backlog_cap)
        lo, hi = (float(x) for x in initial_backlog)
        if not (0 <= lo <= hi <= self.backlog_cap):
            raise ValueError(f"initial_backlog must satisfy 0 <= lo <= hi <= backlog_cap, got {initial_backlog!r}")
        self.initial_backlog = (lo, hi)
        uplink_rate(0.0, bandwidth=bandwidth, tx_power=tx_power, channel_gain=channel_gain,
                    antenna_gain=antenna_gain, noise_power=noise_power, altitude=altitude)  # validates them
        self._bw_over_ln2 = bandwidth / math.log(2.0)
        self._snr0 = channel_gain * antenna_gain / noise_power * tx_power
        self._h2 = float(altitude) ** 2
        self.specs, self.cities = specs, cities

        params = FleetParams.from_specs(specs)
        self._cover_r, self._observe_r = params.coverage_radius, params.observe_radius
        self._radii = np.stack([self._cover_r, self._observe_r])
        self._cpu_hz = params.cpu_hz
        self._parallel = params.parallel_tasks
        self._size = np.array([c.size for c in cities])
        self.boxes, self.box_valid = pad_boxes(cities)
        # Padding gets a negative half-size, so it never contains a point.
        self._box_c = np.ascontiguousarray(self.boxes[..., :2])
        self._box_half = np.where(self.box_valid[..., None], self.boxes[..., 2:] / 2, -1.0)
        # Coarse occupancy grid (one byte a cell, so it stays in cache): only
        # points in a cell a box touches get the exact box test, which keeps
        # the per-slot cost near O(U K).
        ncell = int(math.ceil(float(self._size.max()) / _CELL)) + 1
        self._grid = np.zeros((self.n_uavs, ncell, ncell), dtype=bool)
        for u, c in enumerate(cities):
            for cx, cy, bw, bh in c.boxes:
                # Grown by a hair so float rounding at an edge can't escape the grid.
                ex, ey = bw / 2 + 1e-6, bh / 2 + 1e-6
                i0, i1 = (int(np.clip(math.floor(v / _CELL), 0, ncell - 1)) for v in (cx - ex, cx + ex))
                j0, j1 = (int(np.clip(math.floor(v / _CELL), 0, ncell - 1)) for v in (cy - ey, cy + ey))
                self._grid[u, i0 : i1 + 1, j0 : j1 + 1] = True
        self._rng: np.random.Generator | None = None

    # ----------------------------------------------------------------- geometry
    def _blocked(self, p: np.ndarray) -> np.ndarray:
        """Exact ``City.blocked`` (margin 0) for points ``(U, N, 2)``."""
        return _blocked_kernel(np.ascontiguousarray(p, dtype=float), self._grid, self._box_c, self._box_half)

    def _outside(self, p: np.ndarray) -> np.ndarray:
        return outside_area(p, self._size[:, None, None])

    def _rows(self, per_area: np.ndarray) -> np.ndarray:
        """An ``(A, ...)`` array of the areas as ``(U, ...)``, one row per UAV (itself with one UAV per area)."""
        return per_area if self.uavs_per_area == 1 else np.repeat(per_area, self.uavs_per_area, axis=0)

    def _sample_free(self, rng: np.random.Generator) -> np.ndarray:
        """Free UE positions, ``(A, K, 2)``: drawn once per area."""
        a, k, rows = self.n_areas, self.n_ues, self._first
        size = np.broadcast_to(self._size[rows, None, None], (a, k, 1))
        xy = rng.uniform(size=(a, k, 2)) * size
        if self.uavs_per_area == 1:
            grid, box_c, box_half = self._grid, self._box_c, self._box_half
        else:
            grid, box_c, box_half = self._grid[rows], self._box_c[rows], self._box_half[rows]
        for _ in range(10_000):
            bad = outside_area(xy, size) | _blocked_kernel(np.ascontiguousarray(xy), grid, box_c, box_half)
            if not bad.any():
                return xy
            xy[bad] = rng.uniform(size=(int(bad.sum()), 2)) * size[bad]
        raise ValueError("could not place UEs outside buildings: an area is (almost) fully built")

    def _associate(self) -> None:
        """Who serves each UE: the UAV covering it with the best eq. (11) rate, the nearest (every link has the
        same power and altitude), the lowest index on a tie; ``_serving`` ``(U, K)`` is True there only."""
        if self.uavs_per_area == 1:
            self._serving = self._in_cov
            return
        self._serving = np.empty_like(self._in_cov)
        self._server = np.empty((self.n_areas, self.n_ues), np.int64)
        _associate_kernel(self._in_cov, self._dist, self.uavs_per_area, self._serving, self._server)

    def _share(self, per_row: np.ndarray) -> np.ndarray:
        """The UE state a slot left in the serving UAV's row (in the first row of the area where none served:
        every row holds the same there), copied to every row of the area (in place)."""
        _share_kernel(per_row, self._server, self.uavs_per_area)
        return per_row

    def _link(self, uav_xy: np.ndarray) -> None:
        # step() computes the same in _walk_kernel.
        self._uav_xy = uav_xy.copy()
        diff = self._ue_xy - uav_xy[:, None, :]
        self._dist = np.hypot(diff[..., 0], diff[..., 1])
        # Same expression as uplink_rate(), minus its per-call validation.
        self._rate = self._bw_over_ln2 * np.log1p(self._snr0 / (self._h2 + self._dist**2))
        self._in_cov = self._dist < self._cover_r[:, None]
        self._observed = self._dist < self._observe_r[:, None]
        self._associate()

    def _move_ues(self, xy: np.ndarray) -> None:
        """Eq. (9)'s walk of every UE and the new links to the UAVs at ``xy`` (checked)."""
        # A stride is drawn every slot (even with stride 0) so the random
        # stream does not depend on the stride. (The kernel's libm cos, sin
        # and hypot give numpy's numbers; log1p stays numpy's, which differs
        # from libm's in the last bit on some CPUs.)
        # One direction per UE of an area, walked in each of its rows alike.
        theta = self._rows(self._rng.uniform(0.0, 2.0 * np.pi, size=(self.n_areas, self.n_ues)))
        self._ue_xy, self._dist, rate, self._in_cov, self._observed = _walk_kernel(
            self._ue_xy, theta, self.stride, self._size, self._grid, self._box_c, self._box_half, xy,
            self._radii, (self._snr0, self._h2))
        self._uav_xy = xy.copy()
        # The same numbers as _link(): bandwidth / ln 2 * log1p(SNR).
        self._rate = np.multiply(np.log1p(rate, out=rate), self._bw_over_ln2, out=rate)
        self._associate()

    def _check_xy(self, uav_xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(uav_xy, dtype=float)
        if xy.shape != (self.n_uavs, 2):
            raise ValueError(f"uav_xy must have shape ({self.n_uavs}, 2), got {xy.shape}")
        if not np.all(np.isfinite(xy)):
            raise ValueError("uav_xy must be finite")
        return xy

    # -------------------------------------------------------------------- reset
    def reset(self, rng: np.random.Generator, uav_xy: np.ndarray | None = None) -> None:
        """Start an episode; ``rng`` drives placement and (kept) all later UE motion.

        ``uav_xy`` (default: each city's start cell) only sets the initial
        distances and rates; coverage is counted from the first :meth:`step`.
        """
        if not isinstance(rng, np.random.Generator):
            raise ValueError("rng must be a numpy.random.Generator")
        u, k = self.n_uavs, self.n_ues
        self._rng = rng
        self.t = 0
        self._ue_xy = self._rows(self._sample_free(rng))
        self._backlog = self._rows(rng.uniform(*self.initial_backlog, size=(self.n_areas, k)))
        self._t_full = np.where(self._backlog >= self.backlog_cap, 0.0, np.nan)
        self._generated = self._backlog.copy()  # per UE
        self._covered_ever = np.zeros((u, k), dtype=bool)
        self._pool = _Pool(u, k)
        # The step kernel adds to the rows of one array; the names are views of it.
        self._acc = np.zeros((_N_ACC, u))
        self._processed = self._acc[_PROCESSED]
        self._energy = self._acc[_ENERGY]
        self._task_time = self._acc[_TASK_TIME]  # sum of T_task over completed tasks
        self._task_parts = self._acc[_PART_TW:].T  # sums of T_w, T_r, T_q, T_c
        self._uploaded = np.zeros(u)
        self._n_tasks = np.zeros(u, dtype=np.int64)
        self._min_task_hz = np.full(u, np.inf)
        if uav_xy is None:
            uav_xy = areas.start_points(self.cities[:: self.uavs_per_area], self.uavs_per_area)
        self._link(self._check_xy(uav_xy))
        # The first slot's change of observed coverage is against the start.
        self._prev_obs_cov = self._observed_coverage()

    def set_ue_state(
        self,
        xy: np.ndarray | None = None,
        backlog_bytes: np.ndarray | None = None,
        t_full: np.ndarray | None = None,
    ) -> None:
        """Overwrite UE positions / backlogs (hand-built scenarios, tests).

        A backlog change counts as generated data, so conservation still
        holds. ``t_full`` defaults to "now" for UEs set to the cap.
        """
        self._require_reset()
        shape = (self.n_areas, self.n_ues)
        if xy is not None:
            xy = np.asarray(xy, dtype=float)
            if xy.shape != shape + (2,) or not np.all(np.isfinite(xy)):
                raise ValueError(f"xy must be finite with shape {shape + (2,)}, got {xy.shape}")
            xy = self._rows(xy)
            if (self._outside(xy) | self._blocked(xy)).any():
                raise ValueError("UE positions must lie inside the area and outside buildings")
            self._ue_xy = xy.copy()
        if backlog_bytes is not None:
            b = np.asarray(backlog_bytes, dtype=float)
            if b.shape != shape or not np.all(np.isfinite(b)) or np.any(b < 0) or np.any(b > self.backlog_cap):
                raise ValueError(f"backlog_bytes must have shape {shape} and lie in [0, backlog_cap]")
            b = self._rows(b)
            self._generated += b - self._backlog
            self._backlog = b.copy()
            self._t_full = np.where(b >= self.backlog_cap, self.t * self.dt, np.nan)
        if t_full is not None:
            tf = np.asarray(t_full, dtype=float)
            if tf.shape != shape:
                raise ValueError(f"t_full must have shape {shape}, got {tf.shape}")
            self._t_full = np.where(self._backlog >= self.backlog_cap, self._rows(tf), np.nan)
        self._link(self._uav_xy)
        self._prev_obs_cov = self._observed_coverage()

    def _observed_coverage(self) -> np.ndarray:
        """Covered / observed UEs per UAV (0 when none is observed): the paper's c_t^j."""
        n_obs = self._observed.sum(axis=1)
        return np.where(n_obs > 0, self._serving.sum(axis=1) / np.maximum(n_obs, 1), 0.0)

    def _require_reset(self) -> None:
        if self._rng is None:
            raise RuntimeError("call reset() first")

    # --------------------------------------------------------------------- step
    def step(self, uav_xy: np.ndarray, energy: np.ndarray) -> dict:
        """Advance one slot; returns per-slot quantities, arrays shaped ``(U,)``.

        Keys: processed_bytes, uploaded_bytes (and ue_uploaded_bytes, ``(U, K)``
        per UE), generated_bytes, in_flight_bytes,
        n_in_coverage, n_observed, new_covered, delta_coverage (change of the
        UAV's c_T), observed_coverage (covered / observed UEs, the paper's
        reward c_t^j) and its delta_observed_coverage, delta_eta (eq. 19, KB/J,
        0 where no energy was spent), task_time (sum of T_task completed this
        slot), waiting_time and delta_waiting (the UAV's running W_T, eq. 14),
        full_waiting (s of waiting added this slot by UEs sitting at the cap
        unserved: the growth of their T_w),
        completed (per-task arrays), events (the most event passes of one
        UAV's schedule this slot), t.
        """
        self._require_reset()
        if self.t >= self.horizon:
            raise RuntimeError(f"episode over after {self.horizon} slots; call reset()")
        xy = self._check_xy(uav_xy)
        e = np.asarray(energy, dtype=float)
        if e.shape != (self.n_uavs,):
            raise ValueError(f"energy must have shape ({self.n_uavs},), got {e.shape}")
        if not np.all(np.isfinite(e)) or np.any(e < 0):
            raise ValueError("energy must be finite and non-negative (joules spent this slot)")
        k = self.n_ues
        t0 = self.t * self.dt
        t1 = t0 + self.dt

        self._move_ues(xy)

        p = self._pool
        p.reserve(k)
        scalars = (t0, t1, self.dt, self.task_bytes, self.backlog_cap, self.cycles_per_byte, self.horizon * self.dt)
        # The kernel sees each row's own UEs: with several UAVs per area, those it serves are its coverage.
        self._backlog, self._t_full, up, gen, slot_f, slot_i, done_f, done_i, events = _slot_kernel(
            self._rate, self._serving, self._observed, self._backlog, self._t_full, self._generated,
            self._covered_ever, p.f, p.ue, p.state, p.n, self._acc, self._prev_obs_cov, e, scalars,
            self._cpu_hz, self._parallel)
        if self.uavs_per_area > 1:
            self._backlog, self._t_full = self._share(self._backlog), self._share(self._t_full)
        uploaded = up.sum(axis=1)
        self._uploaded += uploaded
        self._n_tasks += slot_i[3]
        # (17g) is on the CPU share a task gets; its mean over execution is F / T_c.
        t_c = done_f[_TASK_FIELDS.index("t_c")]
        ran = t_c > 0
        np.minimum.at(self._min_task_hz, done_i[0][ran],
                      done_f[_TASK_FIELDS.index("bytes")][ran] * self.cycles_per_byte / t_c[ran])
        info = dict(zip(_SLOT_FIELDS, slot_f))
        if self.uavs_per_area > 1:
            # The kernel counted each row's full UEs before the rows took their server's backlog: a UE a teammate
            # emptied this slot is not waiting. Every UAV of an area counts the area's unserved full UEs.
            info["full_waiting"] = self.dt * (~np.isnan(self._t_full)).sum(axis=1)
        done = {"uav": done_i[0], "ue": done_i[1], **dict(zip(_TASK_FIELDS, done_f))}
        info.update(
            t=self.t,
            uploaded_bytes=uploaded,
            ue_uploaded_bytes=up,
            generated_bytes=gen.sum(axis=1),
            in_flight_bytes=p.in_flight_bytes(),
            n_in_coverage=slot_i[0],
            n_observed=slot_i[1],
            new_covered=slot_i[2],
            completed=done,
            events=events,
        )
        self._prev_obs_cov = info["observed_coverage"]
        self.t += 1
        return info

    # ------------------------------------------------------------------ metrics
    def _waiting_per_uav(self) -> np.ndarray:
        horizon_s = self.horizon * self.dt
        uncovered = self.n_ues - self._covered_ever.sum(axis=1)
        return (self._task_time + horizon_s * uncovered) / self.n_ues

    def episode_parts(self) -> dict[str, np.ndarray]:
        """Each UAV's (U,) sums of the episode so far that :meth:`metrics` makes eqs. (13)-(16) of: KB
        processed, J spent, the summed T_task of completed tasks (s) and the UEs ever covered (count)."""
        self._require_reset()
        return {"processed_kb": self._processed / KB, "energy_j": self._energy.copy(),
                "task_time_s": self._task_time.copy(), "covered_ues": self._covered_ever.sum(axis=1)}

    def metrics(self) -> dict:
        """Eqs. (13)-(16) so far: fleet values and ``per_uav`` arrays ``(U,)``.

        eta in KB/J (0 while no energy was spent); waiting_time in s, with
        uncovered UEs counting the episode length; coverage a fraction.
        waiting_time_covered: eq. (14)'s task time over the covered UEs only
        (NaN while none was covered), since eq. (14) alone is at least
        (1 - c_T) T. min_task_cpu_hz: the least mean CPU rate F / T_c of a
        completed task, for (17g) (inf while none completed). With several UAVs per area, ``per_area``
        holds each area's eta, W_T, c_T, KB and J too.
        """
        self._require_reset()
        kb = self._processed / KB
        e = self._energy
        total_e = float(e.sum())
        cov = self._covered_ever.sum(axis=1)
        a, k = self.n_areas, self.n_ues
        n = a * k
        horizon_s = self.horizon * self.dt
        task_time = self._task_time
        # c_T and W_T count each UE once per area (covered when any UAV of its area served it); with one UAV per
        # area these are the UAVs' own numbers.
        by_area = lambda x: x.reshape(a, -1).sum(axis=1)  # noqa: E731
        area_cov = self._covered_ever.reshape(a, -1, k).any(axis=1).sum(axis=1)
        area_time = by_area(task_time)
        cov_all = int(area_cov.sum())
        out = {
            "eta": float(kb.sum()) / total_e if total_e > 0 else 0.0,
            "waiting_time": (float(area_time.sum()) + horizon_s * (n - cov_all)) / n,
            "waiting_time_covered": float(area_time.sum()) / cov_all if cov_all > 0 else math.nan,
            "coverage": cov_all / n,
            "min_task_cpu_hz": float(self._min_task_hz.min()),
            "processed_kb": float(kb.sum()),
            "energy_j": total_e,
            "tasks_completed": int(self._n_tasks.sum()),
            "per_uav": {
                "eta": np.where(e > 0, kb / np.where(e > 0, e, 1.0), 0.0),
                "waiting_time": self._waiting_per_uav(),
                "waiting_time_covered": np.where(cov > 0, task_time / np.maximum(cov, 1), np.nan),
                "coverage": cov / k,
                "min_task_cpu_hz": self._min_task_hz.copy(),
                "processed_kb": kb,
                "energy_j": e.copy(),
                "tasks_completed": self._n_tasks.copy(),
                "task_time_parts": self._task_parts.copy(),  # sums of T_w, T_r, T_q, T_c
            },
        }
        if self.uavs_per_area > 1:
            area_kb, area_e = by_area(kb), by_area(e)
            out["per_area"] = {
                "eta": np.where(area_e > 0, area_kb / np.where(area_e > 0, area_e, 1.0), 0.0),
                "waiting_time": (area_time + horizon_s * (k - area_cov)) / k,
                "coverage": area_cov / k,
                "processed_kb": area_kb,
                "energy_j": area_e,
            }
        return out

    # -------------------------------------------------------------- read-only
    @property
    def serving(self) -> np.ndarray:
        """``(U, K)``: True where the UE uploads to this UAV in the slot (with one UAV per area: in its coverage)."""
        return _readonly(self._serving)

    @property
    def min_cpu_hz(self) -> np.ndarray:
        """(U,) f_min of (17g): Table II gives none, so the share of one of W_j parallel tasks, f_max / W_j."""
        return self._cpu_hz / self._parallel

    @property
    def ue_xy(self) -> np.ndarray:
        return _readonly(self._ue_xy)

    @property
    def backlog_bytes(self) -> np.ndarray:
        return _readonly(self._backlog)

    @property
    def backlog_cycles(self) -> np.ndarray:
        return _readonly(self._backlog * self.cycles_per_byte)

    @property
    def t_full(self) -> np.ndarray:
        """Time the UE's backlog reached the cap (NaN while below it)."""
        return _readonly(self._t_full)

    @property
    def rate(self) -> np.ndarray:
        """Eq. (11) rate, bits/s, of each UE to its area's UAV."""
        return _readonly(self._rate)

    @property
    def distance(self) -> np.ndarray:
        return _readonly(self._dist)

    @property
    def in_coverage(self) -> np.ndarray:
        return _readonly(self._in_cov)

    @property
    def observed(self) -> np.ndarray:
        """UEs strictly inside the UAV's observe radius."""
        return _readonly(self._observed)

    @property
    def covered_ever(self) -> np.ndarray:
        return _readonly(self._covered_ever)

    @property
    def generated_bytes(self) -> np.ndarray:
        """Per-area total generated data, initial backlog included, ``(A,)`` (``(U,)`` with one UAV per area)."""
        return self._generated.sum(axis=1) if self.uavs_per_area == 1 else self._generated[self._first].sum(axis=1)

    @property
    def processed_bytes(self) -> np.ndarray:
        return _readonly(self._processed)

    @property
    def uploaded_bytes(self) -> np.ndarray:
        return _readonly(self._uploaded)

    @property
    def energy_j(self) -> np.ndarray:
        """Energy spent so far this episode, J, ``(U,)``."""
        return _readonly(self._energy)

    @property
    def in_flight_bytes(self) -> np.ndarray:
        """Uploaded, not yet completed (arriving, queued or running), ``(U,)``."""
        return self._pool.in_flight_bytes()
