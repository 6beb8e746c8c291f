"""MEC model: UE walk, eq. (11), offloading schedule, metrics, conservation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mjsim import mec
from mjsim.city import City
from mjsim.fleet import UavSpec, paper_fleet
from mjsim.mec import KB, MecModel, uplink_rate

# A channel with round numbers: alpha P_Tr = 8.4375e-7 * 1 / 1e-12 * 0.1
# = 84375 = 15 H^2 (H = 75 m), so SNR = 15 H^2 / (H^2 + d^2):
#   d = 0        -> SNR 15 -> log2(16) = 4
#   d = 2H = 150 -> SNR 3  -> log2(4)  = 2
#   d = H sqrt14 -> SNR 1  -> log2(2)  = 1
# With B = 2 MHz: 8 Mbit/s = 1e6 B/s at d = 0 and 5e5 B/s at d = 150.
ROUND = dict(channel_gain=8.4375e-7, antenna_gain=1.0, bandwidth=2e6)


def spec(cpu_hz: float = 1e9, parallel: int = 1, cover: float = 200.0) -> UavSpec:
    return UavSpec(coverage_radius=cover, observe_radius=250.0, max_accel=5.0,
                   cpu_hz=cpu_hz, parallel_tasks=parallel)


def hand_model(n_uavs=1, n_ues=2, cpu_hz=1e9, parallel=1, horizon=150, **kw) -> MecModel:
    """Empty 500 m areas, no motion, no generation, the round channel."""
    params = dict(stride=0.0, task_bytes=0.0, **ROUND)
    params.update(kw)
    m = MecModel([spec(cpu_hz, parallel)] * n_uavs, [City()] * n_uavs, n_ues=n_ues,
                 horizon=horizon, **params)
    m.reset(np.random.default_rng(0))
    return m


CENTRE = np.array([[250.0, 250.0]])


def by_ue(done: dict) -> dict[int, dict]:
    return {int(ue): {k: float(v[i]) for k, v in done.items()} for i, ue in enumerate(done["ue"])}


# ------------------------------------------------------------------ UE motion
def test_ue_walk_stays_in_area_and_out_of_buildings():
    rng = np.random.default_rng(3)
    cities = [City.random(rng) for _ in range(3)]
    specs = paper_fleet(3)
    m = MecModel(specs, cities, n_ues=300, horizon=200, stride=4.0)  # long strides hit walls often
    m.reset(np.random.default_rng(4))
    uav = np.array([c.start for c in cities])
    moved = stayed = 0
    for _ in range(200):
        prev = m.ue_xy.copy()
        m.step(uav, np.zeros(3))
        xy = m.ue_xy
        for u, c in enumerate(cities):
            assert not c.outside(xy[u]).any()
            assert not c.blocked(xy[u]).any()
        step = np.linalg.norm(xy - prev, axis=-1)
        assert np.all((np.abs(step) < 1e-9) | (np.abs(step - 4.0) < 1e-9))
        moved += int((step > 1).sum())
        stayed += int((step < 1).sum())
    # Buildings cover a minority of each area: most strides must be taken.
    assert moved > 5 * stayed > 0


def test_ue_at_wall_never_leaves():
    m = hand_model(n_ues=4, stride=1.0, horizon=300)
    xy = np.array([[[0.2, 250.0], [499.9, 250.0], [250.0, 0.0], [0.0, 500.0]]])
    m.set_ue_state(xy=xy)
    for _ in range(300):
        m.step(CENTRE, np.zeros(1))
        assert np.all((m.ue_xy >= 0) & (m.ue_xy <= 500))


def test_blocked_test_matches_city_exactly():
    rng = np.random.default_rng(11)
    cities = [City.random(rng) for _ in range(4)]
    m = MecModel(paper_fleet(4), cities, n_ues=10)
    pts = rng.uniform(-20, 520, size=(4, 3000, 2))
    # Points exactly on box edges and corners count as blocked in City.
    for u, c in enumerate(cities):
        b = c.boxes[: 5]
        pts[u, : len(b)] = b[:, :2] + b[:, 2:] / 2
        pts[u, 5 : 5 + len(b), 0] = b[:, 0] - b[:, 2] / 2
        pts[u, 5 : 5 + len(b), 1] = b[:, 1]
    got = m._blocked(pts)
    want = np.stack([c.blocked(pts[u]) for u, c in enumerate(cities)])
    assert np.array_equal(got, want)
    assert want.any() and not want.all()


def test_initial_ues_outside_buildings_and_backlog_range():
    rng = np.random.default_rng(5)
    cities = [City.random(rng) for _ in range(2)]
    m = MecModel(paper_fleet(2), cities, n_ues=2000)
    m.reset(np.random.default_rng(6))
    for u, c in enumerate(cities):
        assert not c.blocked(m.ue_xy[u]).any() and not c.outside(m.ue_xy[u]).any()
    b = m.backlog_bytes
    assert b.min() >= 300e3 and b.max() <= 500e3
    assert b.mean() == pytest.approx(400e3, rel=0.02)
    assert np.allclose(m.backlog_cycles, b * 1000)  # 1e7 cycles per 10 KB


# ------------------------------------------------------------------ eq. (11)
def test_uplink_rate_paper_constants_by_hand():
    # alpha = g0 G0 / sigma^2 = 1.42e-4 * 2.2846 / 1e-12 = 3.244132e8
    # d = 0:  SNR = 3.244132e8 * 0.1 / 75^2 = 3.244132e7 / 5625 = 5767.3458
    #         R = 1e6 * log2(5768.3458) = 1e6 * 12.49394 = 12.494 Mbit/s = 1.5617 MB/s
    # d = 50: SNR = 3.244132e7 / (5625 + 2500) = 3992.7778
    #         R = 1e6 * log2(3993.7778) = 11.96354 Mbit/s = 1.4954 MB/s
    r = uplink_rate(np.array([0.0, 50.0]))
    assert r[0] == pytest.approx(12.49394e6, rel=1e-6)
    assert r[1] == pytest.approx(11.96354e6, rel=1e-6)
    assert 1.4e6 <= r[1] / 8 < r[0] / 8 <= 1.6e6  # the design notes (shared/DESIGN.md): about 1.4-1.6 MB/s


def test_uplink_rate_round_channel():
    d = np.array([0.0, 150.0, 75.0 * math.sqrt(14.0)])
    r = uplink_rate(d, channel_gain=8.4375e-7, antenna_gain=1.0, bandwidth=1e6)
    assert r == pytest.approx([4e6, 2e6, 1e6], rel=1e-12)
    assert uplink_rate(3.0).shape == ()


def test_model_rate_matches_eq11_and_coverage_is_strict():
    m = hand_model(n_ues=3)
    # d = 0, 150, and exactly the 200 m coverage radius (not covered).
    m.set_ue_state(xy=np.array([[[250, 250], [400, 250], [250, 450]]], float))
    assert m.rate[0, :2] == pytest.approx([8e6, 4e6])
    assert m.in_coverage.tolist() == [[True, True, False]]


# ------------------------------------------------------------------ offloading
def two_ue_case(**kw) -> MecModel:
    m = hand_model(**kw)
    # UE 0 under the UAV (1e6 B/s), UE 1 at 150 m (5e5 B/s).
    m.set_ue_state(xy=np.array([[[250.0, 250.0], [400.0, 250.0]]]),
                   backlog_bytes=np.array([[200e3, 150e3]]))
    return m


def test_offloading_fifo_single_processor_by_hand():
    # W = 1, f = 1e9 cycles/s, 1000 cycles/byte.
    # UE0: 2e5 B at 1e6 B/s -> T_r 0.2; 2e8 cycles -> T_c 0.2; done 0.4.
    # UE1: 1.5e5 B at 5e5 B/s -> T_r 0.3, arrives 0.3, processor busy until
    #      0.4 -> T_q 0.1; 1.5e8 cycles -> T_c 0.15; done 0.55.
    m = two_ue_case()
    info = m.step(CENTRE, np.array([10.0]))
    t = by_ue(info["completed"])
    assert sorted(t) == [0, 1]
    exp = {0: (0.0, 0.2, 0.0, 0.2, 0.4), 1: (0.0, 0.3, 0.1, 0.15, 0.55)}
    for ue, (tw, tr, tq, tc, done) in exp.items():
        assert t[ue]["t_w"] == pytest.approx(tw, abs=1e-12)
        assert t[ue]["t_r"] == pytest.approx(tr, abs=1e-12)
        assert t[ue]["t_q"] == pytest.approx(tq, abs=1e-12)
        assert t[ue]["t_c"] == pytest.approx(tc, abs=1e-12)
        assert t[ue]["t_done"] == pytest.approx(done, abs=1e-12)
        assert t[ue]["t_task"] == pytest.approx(tw + tr + tq + tc, abs=1e-12)
    assert info["processed_bytes"] == pytest.approx([350e3])
    assert info["task_time"] == pytest.approx([0.95])
    assert m.backlog_bytes.tolist() == [[0.0, 0.0]]
    assert m.in_flight_bytes == pytest.approx([0.0])


def test_offloading_processor_sharing_by_hand():
    # W = 2: UE0 runs alone 0.2-0.3 at 1e9 (1e8 of 2e8 done); from 0.3 both
    # share 5e8 each: UE0 needs 1e8 more -> done 0.5; UE1 has done 1e8 of
    # 1.5e8 by then and runs alone: 5e7 / 1e9 = 0.05 -> done 0.55.
    m = two_ue_case(parallel=2)
    t = by_ue(m.step(CENTRE, np.array([10.0]))["completed"])
    assert t[0]["t_q"] == pytest.approx(0.0, abs=1e-12)
    assert t[0]["t_c"] == pytest.approx(0.3, abs=1e-12)
    assert t[1]["t_q"] == pytest.approx(0.0, abs=1e-12)
    assert t[1]["t_c"] == pytest.approx(0.25, abs=1e-12)
    assert t[1]["t_done"] == pytest.approx(0.55, abs=1e-12)
    # Mean CPU rates F / T_c: UE0 2e8 / 0.3, UE1 1.5e8 / 0.25 = 6e8; both above f_max / W = 5e8.
    assert m.metrics()["min_task_cpu_hz"] == pytest.approx(6e8)
    assert m.min_cpu_hz == pytest.approx([5e8])


def test_offloading_across_slots_by_hand():
    # W = 1, f = 2e8. UE1 holds 7e5 B, so it uploads 5e5 B in slot 0 (all of
    # it, T_r = 1) and 2e5 B in slot 1 (T_r = 0.4): two chunks (tasks).
    # UE0: arrives 0.2, 2e8 cycles / 2e8 = 1 s -> done 1.2.
    # UE1 chunk 1: arrives 1.0, admitted 1.2 (T_q 0.2), 5e8 cycles -> 2.5 s, done 3.7.
    # UE1 chunk 2: arrives 1.4, admitted 3.7 (T_q 2.3), 2e8 cycles -> 1 s, done 4.7.
    m = hand_model(cpu_hz=2e8)
    m.set_ue_state(xy=np.array([[[250.0, 250.0], [400.0, 250.0]]]),
                   backlog_bytes=np.array([[200e3, 700e3]]))
    infos = [m.step(CENTRE, np.array([1.0])) for _ in range(5)]
    assert m.backlog_bytes.tolist() == [[0.0, 0.0]]
    assert infos[0]["uploaded_bytes"] == pytest.approx([700e3])
    assert infos[0]["in_flight_bytes"] == pytest.approx([700e3])
    assert infos[1]["uploaded_bytes"] == pytest.approx([200e3])
    assert [float(i["processed_bytes"][0]) for i in infos] == pytest.approx([0, 2e5, 0, 5e5, 2e5])
    rec = [(int(i["completed"]["ue"][0]), float(i["completed"]["t_r"][0]),
            float(i["completed"]["t_q"][0]), float(i["completed"]["t_c"][0]))
           for i in infos if len(i["completed"]["ue"])]
    assert rec == [
        (0, pytest.approx(0.2), pytest.approx(0.0, abs=1e-12), pytest.approx(1.0)),
        (1, pytest.approx(1.0), pytest.approx(0.2), pytest.approx(2.5)),
        (1, pytest.approx(0.4), pytest.approx(2.3), pytest.approx(1.0)),
    ]
    assert infos[4]["completed"]["t_done"][0] == pytest.approx(4.7)


def test_cap_pauses_generation_and_sets_t_w():
    # Cap 5e5 B, 10 KB per slot. UE starts at 495e3 B, 400 m away (d > R*).
    # Slot 0: +5e3 only (clipped) -> full at t_full = 0. Slots 1-2: no growth.
    # Slot 3: UAV above it: T_w = 3 - 0 = 3, T_r = 5e5 / 1e6 = 0.5,
    # T_c = 5e8 / 2e9 = 0.25 -> T_task = 3.75. Slot 4: generation resumes.
    m = hand_model(n_ues=1, cpu_hz=2e9, task_bytes=10 * KB, backlog_cap=500e3)
    m.set_ue_state(xy=np.array([[[450.0, 450.0]]]), backlog_bytes=np.array([[495e3]]))
    far = np.array([[50.0, 50.0]])
    m.step(far, np.ones(1))
    assert m.backlog_bytes[0, 0] == 500e3 and m.t_full[0, 0] == 0.0
    m.step(far, np.ones(1))
    m.step(far, np.ones(1))
    assert m.generated_bytes[0] == pytest.approx(500e3)
    t = by_ue(m.step(np.array([[450.0, 450.0]]), np.ones(1))["completed"])[0]
    assert (t["t_w"], t["t_r"], t["t_q"], t["t_c"]) == pytest.approx((3.0, 0.5, 0.0, 0.25))
    assert t["t_task"] == pytest.approx(3.75)
    assert np.isnan(m.t_full[0, 0])
    m.step(far, np.ones(1))
    assert m.backlog_bytes[0, 0] == pytest.approx(10e3)
    assert m.generated_bytes[0] == pytest.approx(510e3)


# ------------------------------------------------------------------ metrics
def test_metrics_tiny_hand_case():
    # Area 0: UE0 under the UAV with 2e5 B (done at 0.4 s: T_task 0.4), UE1
    # far. Area 1: both UEs far. T = 10 slots x 1 s. Energy [100, 200] J.
    # eta = 200 KB / 300 J; per UAV 200/100 = 2 and 0.
    # c_T = 1/4; per UAV 1/2 and 0.
    # W_T = (0.4 + 10 * 3) / 4 = 7.6; per UAV (0.4 + 10) / 2 = 5.2 and 20/2 = 10.
    m = hand_model(n_uavs=2, horizon=10)
    far = [10.0, 10.0]
    m.set_ue_state(xy=np.array([[[250.0, 250.0], far], [far, [490.0, 490.0]]]),
                   backlog_bytes=np.array([[200e3, 300e3], [300e3, 300e3]]))
    uav = np.array([[250.0, 250.0], [250.0, 250.0]])
    info = m.step(uav, np.array([100.0, 200.0]))
    met = m.metrics()
    assert met["eta"] == pytest.approx(200 / 300)
    assert met["coverage"] == pytest.approx(0.25)
    assert met["waiting_time"] == pytest.approx(7.6)
    assert met["per_uav"]["eta"] == pytest.approx([2.0, 0.0])
    assert met["per_uav"]["coverage"] == pytest.approx([0.5, 0.0])
    assert met["per_uav"]["waiting_time"] == pytest.approx([5.2, 10.0])
    # Over the covered UEs only: the one covered UE's 0.4 s; area 1 covered none.
    assert met["waiting_time_covered"] == pytest.approx(0.4)
    np.testing.assert_allclose(met["per_uav"]["waiting_time_covered"], [0.4, np.nan])
    # (17g): the one task ran alone at 1e9 cycles/s (2e8 cycles in T_c = 0.2 s).
    assert met["min_task_cpu_hz"] == pytest.approx(1e9)
    np.testing.assert_allclose(met["per_uav"]["min_task_cpu_hz"], [1e9, np.inf])
    np.testing.assert_allclose(m.min_cpu_hz, [1e9, 1e9])  # f_max / W with W = 1
    assert info["delta_eta"] == pytest.approx([2.0, 0.0])
    assert info["delta_coverage"] == pytest.approx([0.5, 0.0])
    assert info["delta_waiting"] == pytest.approx([5.2 - 10.0, 0.0])
    assert info["observed_coverage"] == pytest.approx([1.0, 0.0])  # 1 of 1 observed
    # A second slot with nothing to do: eta falls with the extra energy.
    info = m.step(uav, np.array([100.0, 100.0]))
    assert m.metrics()["eta"] == pytest.approx(200 / 500)
    assert m.metrics()["per_uav"]["eta"] == pytest.approx([1.0, 0.0])
    assert info["delta_eta"] == pytest.approx([0.0, 0.0])
    assert info["delta_coverage"] == pytest.approx([0.0, 0.0])
    assert m.covered_ever.tolist() == [[True, False], [False, False]]


# ------------------------------------------------------------------ invariants
def sweep(s: int, u: int) -> np.ndarray:
    """A UAV path circling the area, phase-shifted per UAV."""
    a = 2 * np.pi * s / 50 + np.arange(u)
    r = 60 + 150 * (s % 75) / 75
    return np.stack([250 + r * np.cos(a), 250 + r * np.sin(a)], axis=1)


def test_conservation_over_episode():
    rng = np.random.default_rng(21)
    cities = [City.random(rng) for _ in range(4)]
    m = MecModel(paper_fleet(4), cities)
    m.reset(np.random.default_rng(22))
    gen0 = m.generated_bytes.copy()
    gen_sum = np.zeros(4)
    prev_cov = np.zeros((4, 100), bool)
    for s in range(150):
        info = m.step(sweep(s, 4), np.full(4, 150.0))
        gen_sum += info["generated_bytes"]
        lhs = m.generated_bytes
        rhs = m.backlog_bytes.sum(axis=1) + m.in_flight_bytes + m.processed_bytes
        np.testing.assert_allclose(lhs, rhs, rtol=1e-12)
        assert np.all(m.in_flight_bytes >= 0) and np.all(m.backlog_bytes >= 0)
        assert np.all(m.backlog_bytes <= 1e6)
        assert np.all(m.covered_ever >= prev_cov) and np.all(m.covered_ever >= m.in_coverage)
        prev_cov = m.covered_ever.copy()
        d = info["completed"]
        np.testing.assert_allclose(d["t_task"], d["t_w"] + d["t_r"] + d["t_q"] + d["t_c"], atol=1e-9)
        assert np.all(d["t_r"] > 0) and np.all(d["t_r"] <= 1.0 + 1e-12)
        assert np.all(d["t_q"] >= -1e-12) and np.all(d["t_c"] > 0)
    np.testing.assert_allclose(m.generated_bytes, gen0 + gen_sum)
    assert np.all(m.processed_bytes > 0)
    with pytest.raises(RuntimeError):
        m.step(sweep(0, 4), np.zeros(4))


def test_schedule_is_processor_sharing_with_fifo():
    # A loaded UAV (W = 2, slow CPU) over a whole episode, then drained; the
    # task log must satisfy PS + FIFO exactly: at most W running; each task
    # gets f / n(t) while running; nobody waits while a processor slot is free.
    rng = np.random.default_rng(8)
    w, f = 2, 4e8
    m = MecModel([spec(f, w, 60.0)], [City.random(rng)], n_ues=60, horizon=400)
    m.reset(np.random.default_rng(9))
    log = []
    for s in range(400):
        xy = sweep(s, 1) if s < 120 else np.array([[-1000.0, -1000.0]])
        log.append(m.step(xy, np.ones(1))["completed"])
        if s >= 120 and m.in_flight_bytes[0] == 0:
            break
    assert m.in_flight_bytes[0] == 0
    d = {k: np.concatenate([x[k] for x in log]) for k in log[0]}
    n_tasks = len(d["ue"])
    assert n_tasks > 50 and np.any(d["t_q"] > 1e-6)  # queueing did happen
    adm = d["t_admit"]
    np.testing.assert_allclose(adm, d["t_arrive"] + d["t_q"], atol=1e-12)
    cyc = d["bytes"] * 1000.0
    edges = np.unique(np.concatenate([adm, d["t_done"], d["t_arrive"]]))
    mid = (edges[:-1] + edges[1:]) / 2
    seg = np.diff(edges)
    run = (adm[:, None] <= mid) & (mid < d["t_done"][:, None])  # task x segment
    n = run.sum(axis=0)
    assert n.max() <= w
    served = (run * np.where(n > 0, f / np.maximum(n, 1), 0) * seg).sum(axis=1)
    np.testing.assert_allclose(served, cyc, rtol=1e-7)
    waiting = (d["t_arrive"][:, None] <= mid) & (mid < adm[:, None])
    assert np.all(n[waiting.any(axis=0)] == w)
    order = np.lexsort((d["ue"], d["t_arrive"]))
    assert np.all(np.diff(adm[order]) >= -1e-12)  # FIFO admission


def test_same_seed_same_episode():
    rng = np.random.default_rng(30)
    cities = [City.random(rng) for _ in range(3)]

    def run(seed):
        m = MecModel(paper_fleet(3), cities)
        m.reset(np.random.default_rng(seed))
        out = []
        for s in range(40):
            i = m.step(sweep(s, 3), np.full(3, 160.0))
            out.append((m.ue_xy.copy(), m.backlog_bytes.copy(), i["processed_bytes"], i["completed"]["t_done"]))
        return out, m.metrics()

    a, ma = run(1)
    b, mb = run(1)
    c, _ = run(2)
    for x, y in zip(a, b):
        for p, q in zip(x, y):
            assert np.array_equal(p, q)
    assert ma["eta"] == mb["eta"] and ma["waiting_time"] == mb["waiting_time"]
    assert not np.array_equal(a[0][0], c[0][0])


# ------------------------------------------------------------------ errors
def test_bad_arguments_raise():
    c = City()
    s = spec()
    with pytest.raises(ValueError):
        MecModel([s, s], [c])
    with pytest.raises(ValueError):
        MecModel([], [])
    with pytest.raises(ValueError):
        MecModel([s], [c], n_ues=0)
    with pytest.raises(ValueError):
        MecModel([s], [c], horizon=0)
    with pytest.raises(ValueError):
        MecModel([s], ["city"])
    with pytest.raises(ValueError):
        MecModel([s], [c], stride=-1.0)
    with pytest.raises(ValueError):
        MecModel([s], [c], initial_backlog=(5e5, 2e6))
    with pytest.raises(ValueError):
        MecModel([s], [c], noise_power=0.0)
    with pytest.raises(ValueError):
        uplink_rate(-1.0)
    m = MecModel([s], [c], n_ues=3)
    with pytest.raises(RuntimeError):
        m.step(CENTRE, np.zeros(1))
    with pytest.raises(ValueError):
        m.reset(42)
    m.reset(np.random.default_rng(0))
    with pytest.raises(ValueError):
        m.step(np.zeros((2, 2)), np.zeros(1))
    with pytest.raises(ValueError):
        m.step(np.array([[np.nan, 1.0]]), np.zeros(1))
    with pytest.raises(ValueError):
        m.step(CENTRE, np.array([-1.0]))
    with pytest.raises(ValueError):
        m.step(CENTRE, np.zeros(2))
    with pytest.raises(ValueError):
        m.set_ue_state(backlog_bytes=np.full((1, 3), 2e6))
    with pytest.raises(ValueError):
        m.set_ue_state(xy=np.full((1, 3, 2), 600.0))
    with pytest.raises(ValueError):
        m.ue_xy[0, 0, 0] = 1.0  # read-only view


# ------------------------------------------------------------------ compiled schedule
def reference_ps_fifo(arr, cycles, running, f, w, t0, t1):
    """Plain event simulation of processor sharing + FIFO over [t0, t1].

    Tasks are in FIFO (arrival) order; ``running`` marks a prefix already on
    the processor at t0. Each running task's remaining cycles shrink by
    f / n_running per second; the next event is the earliest completion, the
    next FIFO task's arrival while a processor slot is free, or t1. Events at
    exactly t1 still count. Returns admission times, completion times (None
    where not reached) and the cycles left.
    """
    n = len(arr)
    left = list(cycles)
    adm, done = [None] * n, [None] * n
    active = [j for j in range(n) if running[j]]
    nxt = len(active)  # next task in FIFO order
    t = t0
    while True:
        while len(active) < w and nxt < n and arr[nxt] <= t:
            adm[nxt] = t
            active.append(nxt)
            nxt += 1
        share = f / len(active) if active else 0.0
        t_done = t + min(left[j] for j in active) / share if active else math.inf
        t_arr = arr[nxt] if nxt < n and len(active) < w else math.inf
        if t >= t1 and t_done > t1 and t_arr > t1:
            return adm, done, left
        t_next = min(t_done, t_arr, t1)
        for j in active:
            left[j] -= share * (t_next - t)
        for j in [j for j in active if left[j] <= 1e-9 * cycles[j]]:
            done[j] = t_next
            left[j] = 0.0
            active.remove(j)
        t = t_next


def compiled_ps_fifo(arr, cycles, running, f, w, t0, t1):
    """``mec._ps_fifo`` on one pool row built from the same task list."""
    m = len(arr)
    pf = np.zeros((mec._N_FLOAT, m + 2))
    pf[mec._ARR] = np.inf
    pf[mec._ARR, :m] = arr
    pf[mec._REM, :m] = cycles
    st = np.where(np.arange(m + 2) < m, mec._QUEUED, mec._EMPTY).astype(np.int8)
    st[:m][running] = mec._RUNNING
    mec._ps_fifo(pf, st, m, np.empty(m + 2), t0, t1, f, w)
    admitted = st[:m] != mec._QUEUED
    adm = [float(a) if ok and not r else None for a, ok, r in zip(pf[mec._ADM, :m], admitted, running)]
    done = [float(d) if s == mec._DONE else None for d, s in zip(pf[mec._TDONE, :m], st[:m])]
    left = np.where(st[:m] == mec._RUNNING, pf[mec._REM, :m], np.where(st[:m] == mec._DONE, 0.0, cycles))
    return adm, done, left


def random_pool(rng):
    """A small FIFO pool at t0 = 3: a running prefix, arrivals before, inside and
    after the slot, some exactly at the slot end, some equal sizes (ties)."""
    m = int(rng.integers(1, 9))
    n_run = int(rng.integers(0, min(m, 3) + 1))
    arr = np.sort(np.concatenate([
        rng.uniform(2.0, 3.0, n_run),  # already running
        rng.choice([rng.uniform(2.5, 4.5), 4.0, 3.5], m - n_run)]))
    cycles = rng.choice([2e8, 5e8, 1e9], m) * rng.choice([1.0, 1.0, rng.uniform(0.1, 1.0)], m)
    running = np.arange(m) < n_run
    w = int(rng.integers(max(n_run, 1), 5))
    return arr, cycles, running, float(rng.choice([5e8, 1e9, 3e9])), w


def test_compiled_schedule_matches_plain_event_simulation():
    rng = np.random.default_rng(12)
    n_done = n_queued = n_carried = 0
    for _ in range(400):
        arr, cycles, running, f, w = random_pool(rng)
        want = reference_ps_fifo(arr, cycles, running, f, w, 3.0, 4.0)
        got = compiled_ps_fifo(arr, cycles, running, f, w, 3.0, 4.0)
        for g, r in zip(got[:2], want[:2]):  # admission, completion times
            assert [x is None for x in g] == [x is None for x in r]
            assert [x for x in g if x is not None] == pytest.approx([x for x in r if x is not None], abs=1e-9)
        np.testing.assert_allclose(got[2], want[2], rtol=1e-9, atol=1e-3)  # cycles left
        n_done += sum(d is not None for d in want[1])
        n_queued += sum(a is None for a, r in zip(want[0], running) if not r)
        n_carried += sum(0 < c < c0 for c, c0 in zip(want[2], cycles))
    assert n_done > 300 and n_queued > 100 and n_carried > 100  # every branch was hit


def test_compiled_schedule_by_hand():
    # W = 2, f = 1e9 on [0, 1]. A runs from before t0 with 2e8 cycles left;
    # B (4e8) arrives 0.1, C (1e8) arrives 0.2 and waits for a free slot.
    # 0-0.1 A alone: 1e8 done, 1e8 left. 0.1-0.3 A, B share 5e8: A done at 0.3
    # (B has 1e8 of 4e8), C admitted at 0.3. 0.3-0.5 B, C share: C done 0.5,
    # B has 2e8 of 4e8. B alone: done 0.7.
    adm, done, left = compiled_ps_fifo([-0.5, 0.1, 0.2], [2e8, 4e8, 1e8], np.array([True, False, False]),
                                       1e9, 2, 0.0, 1.0)
    assert adm[1:] == pytest.approx([0.1, 0.3])
    assert done == pytest.approx([0.3, 0.7, 0.5])
    assert left.tolist() == [0.0, 0.0, 0.0]


def test_schedule_of_one_uav_does_not_depend_on_the_fleet():
    # UAV 0: three UEs about 150 m away holding more than a slot's upload, so
    # their chunks arrive exactly at the slot end; f = 1e9 / 3 makes the
    # service counter inexact. The other UAVs' pools take more events per
    # slot; UAV 0's results must be the same bits with or without them (an
    # event loop stepping all UAVs in lockstep handled UAV 0's slot-end
    # arrivals differently when others still had events, and drifted here).
    far = [10.0, 10.0]
    xy0 = np.array([[400.0, 250.0], [250.0, 400.0], [100.0, 250.0], far, far, far])
    b0 = np.array([9e5, 7e5, 8e5, 1e5, 1e5, 1e5])

    def run(n_uavs):
        m = hand_model(n_uavs=n_uavs, n_ues=6, cpu_hz=1e9 / 3, parallel=2, horizon=10)
        rng = np.random.default_rng(5)
        m.set_ue_state(xy=np.stack([xy0] + [rng.uniform(200, 300, (6, 2)) for _ in range(n_uavs - 1)]),
                       backlog_bytes=np.stack([b0] + [rng.uniform(1e4, 5e5, 6) for _ in range(n_uavs - 1)]))
        out = []
        for _ in range(10):
            d = m.step(np.full((n_uavs, 2), 250.0), np.ones(n_uavs))["completed"]
            out.append({k: v[d["uav"] == 0] for k, v in d.items()})
        return out, m.processed_bytes[0], m.in_flight_bytes[0]

    alone, crowd = run(1), run(3)
    assert sum(len(s["ue"]) for s in alone[0]) >= 5
    assert any(np.any(s["t_arrive"] == np.round(s["t_arrive"])) for s in alone[0])  # slot-end arrivals
    for a, c in zip(alone[0], crowd[0]):
        for k in a:
            assert np.array_equal(a[k], c[k]), k
    assert alone[1:] == crowd[1:]


def test_pool_grows_past_its_capacity_and_stays_fifo():
    # 4 UEs, each uploading every slot into a slow single-task CPU: the queue
    # outgrows the initial capacity (one row entry per UE) and must keep FIFO.
    m = hand_model(n_ues=4, cpu_hz=2e8, parallel=1, horizon=60, task_bytes=10 * KB)
    m.set_ue_state(xy=np.array([[[250.0, 250.0], [260.0, 250.0], [250.0, 260.0], [240.0, 250.0]]]),
                   backlog_bytes=np.full((1, 4), 3e5))
    cap0 = m._pool.state.shape[1]
    log = [m.step(CENTRE, np.ones(1))["completed"] for _ in range(60)]
    assert m._pool.state.shape[1] > cap0
    d = {k: np.concatenate([x[k] for x in log]) for k in log[0]}
    assert np.all(np.diff(d["t_admit"]) > 0) and np.all(np.diff(d["t_done"]) > 0)  # one at a time, in order
    # Never idle while a task waits: each starts when it arrives or when the previous one ends.
    np.testing.assert_allclose(d["t_admit"][1:], np.maximum(d["t_arrive"][1:], d["t_done"][:-1]), atol=1e-9)
    assert np.any(d["t_q"] > 0.5)  # a real queue built up
    order = np.lexsort((d["ue"], d["t_arrive"]))
    assert np.array_equal(order, np.arange(len(order)))  # admitted in arrival order, ties by UE
    np.testing.assert_allclose(m.generated_bytes, m.backlog_bytes.sum(axis=1) + m.in_flight_bytes + m.processed_bytes)


# ------------------------------------------------------------------ several UAVs over one area
def shared_model(n_ues=2, horizon=10, cpu_hz=1e9, **kw) -> MecModel:
    """Two UAVs over one empty 500 m area, the round channel, no motion and no generation unless asked."""
    params = dict(stride=0.0, task_bytes=0.0, **ROUND)
    params.update(kw)
    m = MecModel([spec(cpu_hz)] * 2, [City()], n_ues=n_ues, horizon=horizon, uavs_per_area=2, **params)
    m.reset(np.random.default_rng(0))
    return m


def test_a_ue_two_uavs_cover_uploads_to_the_nearer_and_both_rows_keep_its_backlog():
    m = shared_model()
    m.set_ue_state(xy=np.array([[[250.0, 250.0], [250.0, 60.0]]]), backlog_bytes=np.array([[300e3, 300e3]]))
    uav = np.array([[250.0, 230.0], [250.0, 260.0]])  # UE 0: 20 and 10 m; UE 1: 170 m and 200 m (not < 200)
    info = m.step(uav, np.ones(2))
    far = min(300e3, float(uplink_rate(170.0, **ROUND)) / 8)  # bytes UE 1 sends UAV 0 in the 1 s slot
    np.testing.assert_array_equal(m.serving, [[False, True], [True, False]])
    np.testing.assert_array_equal(m.in_coverage, [[True, True], [True, False]])  # the discs overlap on UE 0
    np.testing.assert_allclose(info["ue_uploaded_bytes"], [[0.0, far], [300e3, 0.0]])
    np.testing.assert_allclose(m.backlog_bytes, [[0.0, 300e3 - far], [0.0, 300e3 - far]])
    np.testing.assert_array_equal(info["n_in_coverage"], [1, 1])
    met = m.metrics()
    # c_T counts each UE once in its area; each UAV's own coverage is the UEs it served.
    assert met["coverage"] == 1.0 and met["per_area"]["coverage"].tolist() == [1.0]
    np.testing.assert_array_equal(met["per_uav"]["coverage"], [0.5, 0.5])
    np.testing.assert_allclose(m.generated_bytes, [600e3])


def test_a_tie_goes_to_the_lower_index():
    m = shared_model(n_ues=1)
    m.set_ue_state(xy=np.array([[[250.0, 250.0]]]), backlog_bytes=np.array([[100e3]]))
    info = m.step(np.array([[240.0, 250.0], [260.0, 250.0]]), np.ones(2))  # 10 m from both
    np.testing.assert_array_equal(m.serving, [[True], [False]])
    np.testing.assert_allclose(info["ue_uploaded_bytes"], [[100e3], [0.0]])


def test_a_ue_that_moves_from_one_disc_to_the_other_uploads_to_each_in_turn():
    half = {**ROUND, "bandwidth": 1e6}  # 0.5 MB/s at 10 m: two slots do not empty a full UE
    m = shared_model(n_ues=1, cpu_hz=1e12, **half)
    m.set_ue_state(xy=np.array([[[250.0, 250.0]]]), backlog_bytes=np.array([[1e6]]))
    uav = np.array([[250.0, 240.0], [250.0, 450.0]])
    rate = float(uplink_rate(10.0, **half)) / 8
    first = m.step(uav, np.ones(2))
    m.set_ue_state(xy=np.array([[[250.0, 440.0]]]))  # it walked into UAV 1's disc, out of UAV 0's
    second = m.step(uav, np.ones(2))
    np.testing.assert_allclose(first["ue_uploaded_bytes"][:, 0], [rate, 0.0])
    np.testing.assert_allclose(second["ue_uploaded_bytes"][:, 0], [0.0, rate])
    np.testing.assert_allclose(m.backlog_bytes[:, 0], [1e6 - 2 * rate] * 2)
    m.step(np.array([[-1e4, -1e4], [-1e4, -1e4]]), np.ones(2))  # nobody covers it; the chunks finish
    met = m.metrics()
    np.testing.assert_allclose(met["per_uav"]["processed_kb"], [rate / KB, rate / KB])
    assert met["per_area"]["coverage"].tolist() == [1.0]


def test_a_teammate_that_serves_nobody_leaves_the_other_uavs_episode_as_it_flies_alone():
    rng = np.random.default_rng(5)
    city = City.random(rng)
    kw = dict(n_ues=40, horizon=30, stride=2.0)
    alone = MecModel(paper_fleet(1), [city], **kw)
    pair = MecModel(paper_fleet(2), [city], uavs_per_area=2, **kw)
    alone.reset(np.random.default_rng(9))
    pair.reset(np.random.default_rng(9))
    path = np.random.default_rng(1).uniform(100.0, 400.0, size=(30, 2))
    for t in range(30):
        e = np.array([150.0])
        a = alone.step(path[t][None], e)
        p = pair.step(np.stack([path[t], [-1e4, -1e4]]), np.array([150.0, 150.0]))  # UAV 1 far off the map
        np.testing.assert_array_equal(p["ue_uploaded_bytes"][0], a["ue_uploaded_bytes"][0])
        assert not p["ue_uploaded_bytes"][1].any()
        # What was generated is in the backlog, done, or in flight, counted once per area.
        held = pair.backlog_bytes[0].sum() + pair.processed_bytes.sum() + pair.in_flight_bytes.sum()
        assert pair.generated_bytes[0] == pytest.approx(held, rel=1e-12)
    ma, mp = alone.metrics(), pair.metrics()
    for key in ("eta", "waiting_time", "coverage", "processed_kb"):
        assert mp["per_uav"][key][0] == ma["per_uav"][key][0], key
    assert mp["coverage"] == ma["coverage"] and mp["waiting_time"] == ma["waiting_time"]


def test_a_shared_layout_needs_one_city_per_area():
    with pytest.raises(ValueError, match="need 4 / 2 cities"):
        MecModel(paper_fleet(4), [City()] * 4, uavs_per_area=2)
    with pytest.raises(ValueError, match="uavs_per_area must be an integer >= 1"):
        MecModel(paper_fleet(2), [City()], uavs_per_area=0)


def test_a_full_ue_a_teammate_emptied_is_not_waiting_for_the_other_uav():
    m = shared_model(n_ues=4)
    m.set_ue_state(xy=np.array([[[250.0, 250.0], [260.0, 250.0], [240.0, 250.0], [250.0, 10.0]]]),
                   backlog_bytes=np.full((1, 4), 1e6))
    info = m.step(np.array([[250.0, 250.0], [250.0, 250.0]]), np.ones(2))  # UAV 0 serves the three it covers
    assert m.serving[0].tolist() == [True, True, True, False] and not m.serving[1].any()
    # Only UE 3, out of both discs, is still at the cap: each UAV of the area counts it, and it alone.
    np.testing.assert_array_equal(info["full_waiting"], [1.0, 1.0])
