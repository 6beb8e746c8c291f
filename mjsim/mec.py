"""Mobile-edge-computing accounting: UE motion, tasks, uplink, UAV compute, metrics.

Implements the paper's section III-B/III-C (eqs. 9-16) for all U areas at once;
per-UE state is shaped ``(U, K)``, one UAV per area. Numpy only.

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
  schedule, vectorised over UAVs; per slot the loop takes at most
  ``2 M + 2`` passes, M = the largest UAV task pool (carried tasks + this
  slot's chunks, <= carried + K): each pass is an arrival, a completion, or
  the slot end for every UAV still before the slot end.
* Metrics: processed bytes (``Lambda*_j``, eq. 13) count completed tasks; a
  task's ``T_task`` enters eq. (14) when it completes (tasks still in flight
  at the end are not counted); eta is 0 while no energy has been spent.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .city import City, pad_boxes
from .fleet import ALTITUDE, UavSpec, check_fleet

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

# Task states in the UAV pool.
_EMPTY, _PENDING, _WAITING, _RUNNING, _DONE = 0, 1, 2, 3, 4
# Running tasks whose finish times agree to this relative tolerance finish
# together; it stops float noise from splitting a tie into two events.
_TIE_REL = 1e-9
# Cell side, m, of the grid that pre-filters the UE-in-building test.
_CELL = 5.0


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


class _Pool:
    """UAV task pool, arrays ``(U, M)``; row u holds UAV u's tasks in FIFO order."""

    FIELDS = ("ue", "bytes", "rem", "start", "arr", "adm", "tw", "tdone", "state")

    def __init__(self, u: int, m: int) -> None:
        self.ue = np.zeros((u, m), dtype=np.int64)
        self.bytes = np.zeros((u, m))
        self.rem = np.zeros((u, m))  # cycles still to compute
        self.start = np.zeros((u, m))  # upload start
        self.arr = np.full((u, m), np.inf)  # upload end = arrival at the UAV
        self.adm = np.zeros((u, m))  # admission to the processor
        self.tw = np.zeros((u, m))  # T_w of eq. (12)
        self.tdone = np.zeros((u, m))
        self.state = np.zeros((u, m), dtype=np.int8)

    @property
    def m(self) -> int:
        return self.state.shape[1]

    def merge(self, new: dict[str, np.ndarray]) -> None:
        """Append ``new`` (fields shaped ``(U, K)``), drop empty slots, sort rows by arrival."""
        u = self.state.shape[0]
        cat = {f: np.concatenate([getattr(self, f), new[f]], axis=1) for f in self.FIELDS}
        live = cat["state"] != _EMPTY
        width = live.shape[1]
        m = int(live.sum(axis=1).max()) if live.size else 0
        # Stable: carried tasks (earlier in the row) stay ahead of new ties.
        idx = np.argsort(np.where(live, cat["arr"], np.inf), axis=1, kind="stable")[:, :m]
        flat = (idx + (np.arange(u) * width)[:, None]).ravel()
        for f in self.FIELDS:
            setattr(self, f, cat[f].ravel().take(flat).reshape(u, m))
        dead = self.state == _EMPTY
        if np.count_nonzero(dead):
            self.arr[dead] = np.inf  # padding must never look like an arrival
            self.bytes[dead] = 0.0
            self.rem[dead] = 0.0

    def in_flight_bytes(self) -> np.ndarray:
        # Harvest empties done slots and padding holds 0 bytes.
        return self.bytes.sum(axis=1)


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
    ) -> None:
        # Areas may differ in size here; the physics asks for one size.
        specs, cities = check_fleet(specs, cities, same_size=False)
        for name, v in (("n_ues", n_ues), ("horizon", horizon)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        self.n_uavs = len(specs)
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

        self._cover_r = np.array([s.coverage_radius for s in specs])
        self._observe_r = np.array([s.observe_radius for s in specs])
        self._cpu_hz = np.array([s.cpu_hz for s in specs], dtype=float)
        self._parallel = np.array([int(s.parallel_tasks) for s in specs])
        self._size = np.array([c.size for c in cities])
        self.boxes, self.box_valid = pad_boxes(cities)
        # Padding gets a negative half-size, so it never contains a point.
        self._box_c = self.boxes[..., :2]
        self._box_half = np.where(self.box_valid[..., None], self.boxes[..., 2:] / 2, -1.0)
        # Coarse occupancy grid: only points in a cell a box touches get the
        # exact box test, which keeps the per-slot cost near O(U K).
        self._ncell = int(math.ceil(float(self._size.max()) / _CELL)) + 1
        self._grid = np.zeros((self.n_uavs, self._ncell, self._ncell), dtype=bool)
        for u, c in enumerate(cities):
            for cx, cy, bw, bh in c.boxes:
                # Grown by a hair so float rounding at an edge can't escape the grid.
                ex, ey = bw / 2 + 1e-6, bh / 2 + 1e-6
                i0, i1 = (int(np.clip(math.floor(v / _CELL), 0, self._ncell - 1)) for v in (cx - ex, cx + ex))
                j0, j1 = (int(np.clip(math.floor(v / _CELL), 0, self._ncell - 1)) for v in (cy - ey, cy + ey))
                self._grid[u, i0 : i1 + 1, j0 : j1 + 1] = True
        self._ue_index = np.broadcast_to(np.arange(self.n_ues), (self.n_uavs, self.n_ues))
        self._rng: np.random.Generator | None = None

    # ----------------------------------------------------------------- geometry
    def _blocked(self, p: np.ndarray) -> np.ndarray:
        """Exact ``City.blocked`` (margin 0) for points ``(U, K, 2)``."""
        out = np.zeros(p.shape[:2], dtype=bool)
        if self._box_c.shape[1] == 0:
            return out
        cell = np.floor(p / _CELL)
        ci = np.clip(cell, 0, self._ncell - 1).astype(np.intp)
        flag = self._grid[np.arange(self.n_uavs)[:, None], ci[..., 0], ci[..., 1]]
        flag |= (cell != ci).any(axis=-1)  # off the grid: test exactly
        ui, ki = np.nonzero(flag)
        if ui.size:
            # City.blocked's own arithmetic, so edge points agree bit for bit.
            d = np.abs(p[ui, ki][:, None, :] - self._box_c[ui])
            out[ui, ki] = (d <= self._box_half[ui]).all(axis=-1).any(axis=-1)
        return out

    def _outside(self, p: np.ndarray) -> np.ndarray:
        s = self._size[:, None]
        return (p[..., 0] < 0) | (p[..., 1] < 0) | (p[..., 0] > s) | (p[..., 1] > s)

    def _sample_free(self, rng: np.random.Generator) -> np.ndarray:
        u, k = self.n_uavs, self.n_ues
        size = np.broadcast_to(self._size[:, None, None], (u, k, 1))
        xy = rng.uniform(size=(u, k, 2)) * size
        for _ in range(10_000):
            bad = self._outside(xy) | self._blocked(xy)
            if not bad.any():
                return xy
            xy[bad] = rng.uniform(size=(int(bad.sum()), 2)) * size[bad]
        raise ValueError("could not place UEs outside buildings: an area is (almost) fully built")

    def _link(self, uav_xy: np.ndarray) -> None:
        self._uav_xy = uav_xy.copy()
        diff = self._ue_xy - uav_xy[:, None, :]
        self._dist = np.hypot(diff[..., 0], diff[..., 1])
        # Same expression as uplink_rate(), minus its per-call validation.
        self._rate = self._bw_over_ln2 * np.log1p(self._snr0 / (self._h2 + self._dist**2))
        self._in_cov = self._dist < self._cover_r[:, None]
        self._observed = self._dist < self._observe_r[:, None]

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
        self._ue_xy = self._sample_free(rng)
        self._backlog = rng.uniform(*self.initial_backlog, size=(u, k))
        self._t_full = np.where(self._backlog >= self.backlog_cap, 0.0, np.nan)
        self._generated = self._backlog.copy()  # per UE
        self._covered_ever = np.zeros((u, k), dtype=bool)
        self._pool = _Pool(u, 0)
        self._processed = np.zeros(u)
        self._uploaded = np.zeros(u)
        self._energy = np.zeros(u)
        self._task_time = np.zeros(u)  # sum of T_task over completed tasks
        self._task_parts = np.zeros((u, 4))  # sums of T_w, T_r, T_q, T_c
        self._n_tasks = np.zeros(u, dtype=np.int64)
        if uav_xy is None:
            uav_xy = np.array([c.start for c in self.cities], dtype=float)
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
        shape = (self.n_uavs, self.n_ues)
        if xy is not None:
            xy = np.asarray(xy, dtype=float)
            if xy.shape != shape + (2,) or not np.all(np.isfinite(xy)):
                raise ValueError(f"xy must be finite with shape {shape + (2,)}, got {xy.shape}")
            if (self._outside(xy) | self._blocked(xy)).any():
                raise ValueError("UE positions must lie inside the area and outside buildings")
            self._ue_xy = xy.copy()
        if backlog_bytes is not None:
            b = np.asarray(backlog_bytes, dtype=float)
            if b.shape != shape or not np.all(np.isfinite(b)) or np.any(b < 0) or np.any(b > self.backlog_cap):
                raise ValueError(f"backlog_bytes must have shape {shape} and lie in [0, backlog_cap]")
            self._generated += b - self._backlog
            self._backlog = b.copy()
            self._t_full = np.where(b >= self.backlog_cap, self.t * self.dt, np.nan)
        if t_full is not None:
            tf = np.asarray(t_full, dtype=float)
            if tf.shape != shape:
                raise ValueError(f"t_full must have shape {shape}, got {tf.shape}")
            self._t_full = np.where(self._backlog >= self.backlog_cap, tf, np.nan)
        self._link(self._uav_xy)
        self._prev_obs_cov = self._observed_coverage()

    def _observed_coverage(self) -> np.ndarray:
        """Covered / observed UEs per UAV (0 when none is observed): the paper's c_t^j."""
        n_obs = self._observed.sum(axis=1)
        return np.where(n_obs > 0, self._in_cov.sum(axis=1) / np.maximum(n_obs, 1), 0.0)

    def _require_reset(self) -> None:
        if self._rng is None:
            raise RuntimeError("call reset() first")

    # --------------------------------------------------------------------- step
    def step(self, uav_xy: np.ndarray, energy: np.ndarray) -> dict:
        """Advance one slot; returns per-slot quantities, arrays shaped ``(U,)``.

        Keys: processed_bytes, uploaded_bytes, generated_bytes, in_flight_bytes,
        n_in_coverage, n_observed, new_covered, delta_coverage (change of the
        UAV's c_T), observed_coverage (covered / observed UEs, the paper's
        reward c_t^j) and its delta_observed_coverage, delta_eta (eq. 19, KB/J,
        0 where no energy was spent), task_time (sum of T_task completed this
        slot), waiting_time and delta_waiting (the UAV's running W_T, eq. 14),
        full_waiting (s of waiting added this slot by UEs sitting at the cap
        unserved: the growth of their T_w),
        completed (per-task arrays), events (event-loop iterations), t.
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
        u, k = self.n_uavs, self.n_ues
        t0 = self.t * self.dt
        t1 = t0 + self.dt

        # Eq. (9): a stride is drawn every slot (even with stride 0) so the
        # random stream does not depend on the stride.
        theta = self._rng.uniform(0.0, 2.0 * np.pi, size=(u, k))
        cand = self._ue_xy + self.stride * np.stack([np.cos(theta), np.sin(theta)], axis=-1)
        ok = ~(self._outside(cand) | self._blocked(cand))
        self._ue_xy = np.where(ok[..., None], cand, self._ue_xy)
        self._link(xy)

        # Generation at the slot start, clipped at the cap.
        new_b = np.minimum(self._backlog + self.task_bytes, self.backlog_cap)
        gen = new_b - self._backlog
        self._generated += gen
        self._backlog = new_b
        self._t_full = np.where((new_b >= self.backlog_cap) & np.isnan(self._t_full), t0, self._t_full)

        # Upload from the slot start, one chunk per UE and slot.
        cov = self._in_cov
        bps = self._rate / 8.0  # bytes/s
        up = np.where(cov, np.minimum(self._backlog, bps * self.dt), 0.0)
        sending = up > 0
        emptied = sending & (up >= self._backlog)
        # An emptied UE finishes at backlog / rate; otherwise it sent all slot.
        tau = np.where(emptied, self._backlog / bps, self.dt)
        tau = np.minimum(tau, self.dt)
        tw = np.where(sending & ~np.isnan(self._t_full), t0 - np.nan_to_num(self._t_full), 0.0)
        self._backlog = np.where(emptied, 0.0, self._backlog - up)
        self._t_full = np.where(self._backlog < self.backlog_cap, np.nan, self._t_full)
        self._uploaded += up.sum(axis=1)

        new = {
            "ue": self._ue_index,
            "bytes": up,
            "rem": up * self.cycles_per_byte,
            "start": np.full((u, k), t0),
            "arr": np.where(sending, t0 + tau, np.inf),
            "adm": np.zeros((u, k)),
            "tw": tw,
            "tdone": np.zeros((u, k)),
            "state": np.where(sending, _PENDING, _EMPTY).astype(np.int8),
        }
        self._pool.merge(new)
        events = self._compute(t0, t1)
        done = self._harvest()

        processed = np.bincount(done["uav"], weights=done["bytes"], minlength=u)
        task_time = np.bincount(done["uav"], weights=done["t_task"], minlength=u)
        for i, part in enumerate(("t_w", "t_r", "t_q", "t_c")):
            self._task_parts[:, i] += np.bincount(done["uav"], weights=done[part], minlength=u)
        self._n_tasks += np.bincount(done["uav"], minlength=u)
        w_prev = self._waiting_per_uav()
        self._processed += processed
        self._task_time += task_time
        self._energy += e
        new_cov = cov & ~self._covered_ever
        self._covered_ever |= cov
        n_cov = cov.sum(axis=1)
        n_obs = self._observed.sum(axis=1)
        obs_cov = self._observed_coverage()
        # UEs still at the cap after this slot's uploads: each waited the whole slot.
        full_waiting = self.dt * np.count_nonzero(~np.isnan(self._t_full), axis=1)
        w_now = self._waiting_per_uav()
        info = {
            "t": self.t,
            "processed_bytes": processed,
            "uploaded_bytes": up.sum(axis=1),
            "generated_bytes": gen.sum(axis=1),
            "in_flight_bytes": self._pool.in_flight_bytes(),
            "n_in_coverage": n_cov,
            "n_observed": n_obs,
            "new_covered": new_cov.sum(axis=1),
            "delta_coverage": new_cov.sum(axis=1) / k,
            "observed_coverage": obs_cov,
            "delta_observed_coverage": obs_cov - self._prev_obs_cov,
            "delta_eta": np.where(e > 0, processed / KB / np.where(e > 0, e, 1.0), 0.0),
            "task_time": task_time,
            "waiting_time": w_now,
            "delta_waiting": w_now - w_prev,
            "full_waiting": full_waiting,
            "completed": done,
            "events": events,
        }
        self._prev_obs_cov = obs_cov
        self.t += 1
        return info

    def _compute(self, t0: float, t1: float) -> int:
        """Exact processor sharing with FIFO admission over [t0, t1]; returns passes.

        Rows are sorted by arrival, so arrived and admitted tasks are row
        prefixes, tracked by two counters per UAV. All running tasks of a UAV
        gain service at the same rate, so one counter ``serv`` (cycles given
        to each running task since t0) replaces per-task updates: a running
        task finishes when ``serv`` reaches its tag = cycles left + ``serv``
        at admission.
        """
        p = self._pool
        m = p.m
        if m == 0:
            return 0
        st, arr = p.state, p.arr
        u = self.n_uavs
        rows = np.arange(u)
        col_idx = np.arange(m)[None, :]
        arr_flat = np.concatenate([arr, np.full((u, 1), np.inf)], axis=1).ravel()
        base = rows * (m + 1)
        running0 = st == _RUNNING
        # Not running (waiting, pending, done, empty) <=> tag = inf.
        tag = np.where(running0, p.rem, np.inf)
        n_run = running0.sum(axis=1)
        n_adm = n_run.copy()
        n_arr = (arr <= t0).sum(axis=1)
        serv = np.zeros(u)
        clock = np.full(u, t0)
        f, w = self._cpu_hz, self._parallel
        # Each pass is, for every UAV still before t1, an arrival, a
        # completion or the slot end: at most 2 M + 1 passes, + 1 to notice.
        # (count_nonzero is the cheap any() for these small arrays.)
        for it in range(2 * m + 2):  # noqa: B007 (the pass count is returned)
            if not np.count_nonzero(clock < t1):
                break
            q_new = np.minimum(n_adm + (w - n_run), n_arr)
            if np.count_nonzero(q_new > n_adm):  # FIFO admission of the arrived prefix
                admit = (col_idx >= n_adm[:, None]) & (col_idx < q_new[:, None])
                np.copyto(p.adm, clock[:, None], where=admit)
                np.add(p.rem, serv[:, None], out=tag, where=admit)
                n_run += q_new - n_adm
                n_adm = q_new
            share = f / np.maximum(n_run, 1)
            tmin = tag.min(axis=1)
            rmin = np.maximum(tmin - serv, 0.0)  # float overshoot must not turn time back
            t_cmp = clock + rmin / share
            t_arr = arr_flat.take(base + n_arr)
            nxt = np.minimum(np.minimum(t_cmp, t_arr), t1)
            completes = t_cmp <= nxt
            serv += (nxt - clock) * share
            n_arr += t_arr <= nxt
            if np.count_nonzero(completes):
                # Tags within a relative hair of the minimum finish together,
                # so float noise cannot split one tie into two events.
                fin = tag <= np.where(completes, tmin + rmin * _TIE_REL, -np.inf)[:, None]
                np.copyto(p.tdone, nxt[:, None], where=fin)
                np.copyto(tag, np.inf, where=fin)
                n_run -= fin.sum(axis=1)
            clock = nxt
        else:
            raise RuntimeError("compute event loop exceeded its bound")  # pragma: no cover
        admitted = col_idx < n_adm[:, None]
        running = np.isfinite(tag)
        done = admitted & ~running
        np.subtract(tag, serv[:, None], out=p.rem, where=running)
        p.rem[done] = 0.0
        st[(col_idx < n_arr[:, None]) & (st != _EMPTY)] = _WAITING
        st[running] = _RUNNING
        st[done] = _DONE
        return it

    def _harvest(self) -> dict:
        p = self._pool
        uav, j = np.nonzero(p.state == _DONE)
        sel = (uav, j)
        start, arr, adm, tdone, tw = p.start[sel], p.arr[sel], p.adm[sel], p.tdone[sel], p.tw[sel]
        out = {
            "uav": uav,
            "ue": p.ue[sel],
            "bytes": p.bytes[sel],
            "t_w": tw,
            "t_r": arr - start,
            "t_q": adm - arr,
            "t_c": tdone - adm,
            "t_task": tw + (tdone - start),
            "t_arrive": arr,
            "t_admit": adm,
            "t_done": tdone,
        }
        p.state[sel] = _EMPTY
        p.bytes[sel] = 0.0
        return out

    # ------------------------------------------------------------------ metrics
    def _waiting_per_uav(self) -> np.ndarray:
        horizon_s = self.horizon * self.dt
        uncovered = self.n_ues - self._covered_ever.sum(axis=1)
        return (self._task_time + horizon_s * uncovered) / self.n_ues

    def metrics(self) -> dict:
        """Eqs. (13)-(16) so far: fleet values and ``per_uav`` arrays ``(U,)``.

        eta in KB/J (0 while no energy was spent); waiting_time in s, with
        uncovered UEs counting the episode length; coverage a fraction.
        """
        self._require_reset()
        kb = self._processed / KB
        e = self._energy
        total_e = float(e.sum())
        cov = self._covered_ever.sum(axis=1)
        n = self.n_uavs * self.n_ues
        horizon_s = self.horizon * self.dt
        return {
            "eta": float(kb.sum()) / total_e if total_e > 0 else 0.0,
            "waiting_time": (float(self._task_time.sum()) + horizon_s * (n - int(cov.sum()))) / n,
            "coverage": float(cov.sum()) / n,
            "processed_kb": float(kb.sum()),
            "energy_j": total_e,
            "tasks_completed": int(self._n_tasks.sum()),
            "per_uav": {
                "eta": np.where(e > 0, kb / np.where(e > 0, e, 1.0), 0.0),
                "waiting_time": self._waiting_per_uav(),
                "coverage": cov / self.n_ues,
                "processed_kb": kb,
                "energy_j": e.copy(),
                "tasks_completed": self._n_tasks.copy(),
                "task_time_parts": self._task_parts.copy(),  # sums of T_w, T_r, T_q, T_c
            },
        }

    # -------------------------------------------------------------- read-only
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
        """Per-area total generated data, initial backlog included, ``(U,)``."""
        return self._generated.sum(axis=1)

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
