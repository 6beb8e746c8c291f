"""--sharing shared-outcome: networks that score each atomic action by the velocity it leads to, through a
layer that reads it (the 'mlp' head) or linearly through Legendre polynomials of it (the 'legendre' head)."""

import numpy as np
import pytest
import torch
from test_sharing import refused_in_one_line, resumed_exported_and_flown

from learning.agents import SacAgent
from learning.outcome import (
    LEGENDRE_DEGREE,
    FleetLegendreOutcomeMLP,
    FleetOutcomeMLP,
    legendre_features,
    next_velocity_features,
)
from learning.sac import SacConfig
from learning.sharing import AirframeInput
from mjsim import actions as act
from mjsim.fleet import paper_spec

TABLE = torch.tensor([[0.0, 0.0], [0.5, 0.0], [1.0, 0.0], [0.0, 1.0]])


def test_next_velocities_by_hand_with_eq5s_clip_at_vmax():
    v = torch.tensor([[0.5, 0.0], [0.9, 0.0], [0.8, 0.6]])
    step = torch.tensor([0.25, 0.25, 0.5])
    f = next_velocity_features(v, step, TABLE)
    assert f.shape == (3, 4, 3)
    hand = [[0.5, 0, 0.5], [0.625, 0, 0.625], [0.75, 0, 0.75], [0.5, 0.25, np.hypot(0.5, 0.25)]]
    assert f[0].numpy() == pytest.approx(np.array(hand))
    # 0.9 + 0.25 along +x passes V_max: back onto the unit circle, direction kept.
    assert f[1, 2].tolist() == pytest.approx([1.0, 0.0, 1.0])
    assert f[1, 1].tolist() == pytest.approx([1.0, 0.0, 1.0])       # 0.9 + 0.125 = 1.025 -> 1
    n = np.hypot(0.8, 1.1)
    assert f[2, 3].tolist() == pytest.approx([0.8 / n, 1.1 / n, 1.0])
    assert f[2, 0].tolist() == pytest.approx([0.8, 0.6, 1.0])        # already at V_max, no action: kept


def test_the_kinematic_env_flies_the_velocity_the_network_predicts():
    from learning.registry import FleetSpec
    from mjsim.env import FleetEnv

    env = FleetEnv(backend="kinematic", specs=[paper_spec(1), paper_spec(20), paper_spec(31)], seed=0)
    spec = FleetSpec.from_env(env)
    assert spec.action_table.tolist() == act.ACTION_TABLE.tolist()
    assert spec.velocity_step.tolist() == pytest.approx([5.25 / 20, 10.0 / 20, 12.75 / 20])
    velocity = spec.layout["velocity"]
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(12):
        a = rng.integers(0, act.N_ACTIONS, 3)
        f = next_velocity_features(torch.as_tensor(obs[:, velocity]), torch.as_tensor(spec.velocity_step),
                                   torch.as_tensor(spec.action_table))
        obs, _, _, _, info = env.step(a)
        ok = ~info["slot_violated"]                      # a hit stops the UAV instead
        got = obs[ok][:, velocity]
        assert got == pytest.approx(f[ok, a[ok], :2].numpy(), abs=1e-6)
        checked += int(ok.sum())
    assert checked >= 20


HEADS = {"mlp": FleetOutcomeMLP, "legendre": FleetLegendreOutcomeMLP}


def _net(table=TABLE, seed=0, hidden=(16,), head="mlp"):
    return HEADS[head](1, 3, table, slice(0, 2), 2, hidden, torch.Generator().manual_seed(seed))


def test_legendre_features_by_hand_and_orthogonal_on_the_square():
    f = legendre_features(torch.tensor([[0.5, -1.0]]), degree=3)[0]
    p_x = [1.0, 0.5, (3 * 0.25 - 1) / 2, (5 * 0.125 - 3 * 0.5) / 2]       # P_0..P_3 at 0.5
    p_y = [1.0, -1.0, 1.0, -1.0]                                          # P_n(-1) = (-1)^n
    hand = [p_x[m] * p_y[n] for m in range(4) for n in range(4 - m)]
    assert f.tolist() == pytest.approx(hand)
    # Gauss-Legendre quadrature on [-1, 1]^2 (exact to degree 2 x 8 - 1 per axis): the Gram matrix is
    # diag(4 / ((2m + 1)(2n + 1))), so the 21 functions are independent.
    t, w = np.polynomial.legendre.leggauss(8)
    x, y = np.meshgrid(t, t, indexing="ij")
    phi = legendre_features(torch.tensor(np.stack([x, y], -1).reshape(-1, 2)), LEGENDRE_DEGREE).numpy()
    gram = phi.T @ (phi * np.outer(w, w).reshape(-1, 1))
    orders = [(m, n) for m in range(LEGENDRE_DEGREE + 1) for n in range(LEGENDRE_DEGREE + 1 - m)]
    assert phi.shape[1] == 21
    assert gram == pytest.approx(np.diag([4 / ((2 * m + 1) * (2 * n + 1)) for m, n in orders]), abs=1e-9)


@pytest.mark.parametrize("head", HEADS)
def test_the_action_index_enters_only_through_its_next_velocity(head):
    x = torch.tensor([[[0.1, -0.2, 0.3], [0.0, 0.5, 0.2]]])
    out = _net(head=head)(x)
    assert out.shape == (1, 2, 4)
    # Listing the actions in another order lists the scores in that order; a repeated action scores the same.
    order = [3, 0, 2, 1, 2]
    got = _net(TABLE[order], head=head)(x).detach().numpy()
    assert got == pytest.approx(out[..., order].detach().numpy(), abs=1e-6)
    # From rest with step s, full thrust reaches what half thrust reaches with step 2 s.
    rest = torch.zeros(1, 1, 3)
    net = _net(head=head)
    with torch.no_grad():
        net.trunk.weights[0][:, 2] = 0.0      # the state path blind to the step: only the outcome path reads it
    small, big = rest.clone(), rest.clone()
    small[..., 2], big[..., 2] = 0.2, 0.4
    assert net(small)[0, 0, 2].item() == pytest.approx(net(big)[0, 0, 1].item(), abs=1e-6)
    assert net(small)[0, 0, 2].item() != pytest.approx(net(small)[0, 0, 1].item(), abs=1e-6)
    with pytest.raises(ValueError, match="velocity must be a slice"):
        HEADS[head](1, 3, TABLE, slice(1, 3), 2)
    with pytest.raises(ValueError, match="action_table"):
        HEADS[head](1, 3, TABLE[:, :1], slice(0, 2), 2)


@pytest.mark.parametrize("head", HEADS)
def test_features_computed_once_score_exactly_as_computed_inside(head):
    """An update reads the actions' outcomes once per batch for its actor and critics: the scores, and
    the gradients, are bit for bit those of each network computing them itself, repeated rows included."""
    x = torch.rand(1, 5, 3, generator=torch.Generator().manual_seed(1)) * 2 - 1
    net = _net(head=head)
    alone, given = net(x), net(x, net.features(x))
    assert torch.equal(alone, given)
    alone.sum().backward()
    grads = [p.grad.clone() for p in net.parameters()]
    net.zero_grad()
    given.sum().backward()
    assert all(torch.equal(g, p.grad) for g, p in zip(grads, net.parameters()))
    twice = HEADS[head](2, 3, TABLE, slice(0, 2), 2, (16,), torch.Generator().manual_seed(0))
    f = net.features(x)  # the actor's rows, which a critic pair scores twice
    assert torch.equal(twice(x.repeat(2, 1, 1)), twice(x.repeat(2, 1, 1), f.repeat(2, 1, 1, 1)))
    with pytest.raises(ValueError, match="are not those of rows"):
        net(x, net.features(x[:, :3]))


def _fit_and_regret(net, step_range, table, target, n, seed, train_steps=0):
    """Fit ``net`` (when ``train_steps``) to Q(s, a) = -|v'_a - v*|^2 over velocities in the disc and
    steps in ``step_range``; returns the mean regret of its greedy action on a fresh draw of ``n`` states."""
    g = torch.Generator().manual_seed(seed)

    def draw(size):
        r, th = torch.rand(size, generator=g).sqrt() * 0.95, torch.rand(size, generator=g) * 2 * np.pi
        v = torch.stack([r * th.cos(), r * th.sin()], -1)
        step = step_range[0] + (step_range[1] - step_range[0]) * torch.rand(size, generator=g)
        q = -((next_velocity_features(v, step, table)[..., :2] - target) ** 2).sum(-1)
        return torch.cat([v, step[:, None]], -1)[None], q

    opt = torch.optim.Adam(net.parameters(), lr=3e-3) if train_steps else None
    for _ in range(train_steps):
        x, q = draw(256)
        loss = ((net(x)[0] - q) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    x, q = draw(n)
    with torch.no_grad():
        pick = net(x)[0].argmax(-1, keepdim=True)
    return float((q.max(-1).values - q.gather(-1, pick).squeeze(-1)).mean())


def test_it_keeps_choosing_well_on_thrusts_it_never_trained_with():
    """Values -|v'_a - v*|^2 learnt with steps 0.26-0.5 (Table II's j = 1..20 over V_max) and flown with
    0.7: scored by outcome, the greedy action loses within twice (+ 0.001) what it loses on the trained
    steps; scored by index (a plain MLP fitted alike), at least three times what the outcome-scored one does."""
    from learning.batched import FleetMLP

    table = torch.tensor([[0.0, 0.0], [0.5, 0.0], [1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -0.5]])
    target = torch.tensor([0.4, 0.1])
    regret = {}
    for kind in (*HEADS, "index"):
        torch.manual_seed(0)
        gen = torch.Generator().manual_seed(0)
        net = HEADS[kind](1, 3, table, slice(0, 2), 2, (64, 64), gen) if kind in HEADS \
            else FleetMLP(1, 3, len(table), (64, 64), gen)
        trained = _fit_and_regret(net, (0.26, 0.5), table, target, 2000, seed=1, train_steps=600)
        regret[kind] = (trained, _fit_and_regret(net, (0.7, 0.7), table, target, 2000, seed=2))
    for kind in HEADS:
        assert regret[kind][1] < 2 * regret[kind][0] + 1e-3, (kind, regret)
        assert regret[kind][1] * 3 < regret["index"][1], (kind, regret)


def test_an_outcome_network_goes_with_shared_outcome_only():
    outcome = (slice(0, 2), act.ACTION_TABLE, np.full(2, 0.3))
    for sharing, given in (("shared", outcome), ("independent", outcome), ("shared-outcome", None)):
        with pytest.raises(ValueError, match="goes with sharing 'shared-outcome'"):
            SacAgent(2, 6, sharing=sharing, airframes=np.ones((2, 1)), outcome=given)


def test_its_input_appends_the_velocity_step_and_refuses_new_airframes():
    x = AirframeInput("shared-outcome", [[0.5], [0.25]], n_uavs=2, velocity_step=[0.3, 0.6])
    out = x(np.zeros((2, 4), np.float32))
    assert x.extra_dim == 2 and out.shape == (2, 6) and out[:, 5].tolist() == pytest.approx([0.3, 0.6])
    for bad in (None, [0.3], [0.3, 0.0], [0.3, np.nan]):
        with pytest.raises(ValueError, match="velocity step"):
            AirframeInput("shared-outcome", [[0.5], [0.25]], velocity_step=bad)
    with pytest.raises(ValueError, match="velocity step"):
        x.set_airframes([[0.1], [0.2]])


def test_a_shared_outcome_run_resumes_exactly_and_its_model_flies_other_airframes(tmp_path, capsys):
    from mjsim.env import FleetEnv
    from skyfed.wiring.policies import make_policy

    model = resumed_exported_and_flown(tmp_path, "shared-outcome")
    # The model rebuilt for j = 21..23 reads their steps, alpha_c = 5 + 0.25 j over V_max = 20, not the trained ones.
    env = FleetEnv(backend="kinematic", specs=[paper_spec(j) for j in (21, 22, 23)], seed=0, n_ues=4, horizon=8)
    agent = make_policy(str(model), env, 0).agent
    assert agent.inputs.velocity_step.tolist() == pytest.approx([(5 + 0.25 * j) / 20 for j in (21, 22, 23)])
    # D3QN's and the SPN's heads score action indices, and the step is fixed per airframe: refused in one line.
    mode = "shared-outcome"
    refused_in_one_line(tmp_path, capsys, mode,
                        (({"algo": "shdrln"}, f"--sharing {mode}: --algo shdrln has"),
                         ({"algo": "d3qn"}, f"--sharing {mode}: --algo d3qn has"),
                         ({"algo": "sac", "random_airframes": True}, f"--random-airframes with --sharing {mode}")))


def test_a_legendre_outcome_run_resumes_exactly_and_other_modes_refuse_the_head(tmp_path, capsys):
    from test_train import TINY_SAC

    from mjsim.env import FleetEnv
    from skyfed.wiring.policies import make_policy

    legendre = SacConfig(**TINY_SAC, outcome_head="legendre")
    model = resumed_exported_and_flown(tmp_path, "shared-outcome", sac=legendre)
    env = FleetEnv(backend="kinematic", specs=[paper_spec(j) for j in (21, 22, 23)], seed=0, n_ues=4, horizon=8)
    agent = make_policy(str(model), env, 0).agent
    assert isinstance(agent.learner.actor, FleetLegendreOutcomeMLP)
    refused_in_one_line(tmp_path, capsys, "shared", (({"algo": "sac", "sac": legendre},
                                                      "--sac.outcome-head legendre: only --sharing shared-outcome"),))
    with pytest.raises(ValueError, match="outcome_head must be one of mlp, legendre"):
        SacConfig(outcome_head="rbf")
