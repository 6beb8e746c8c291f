"""FleetMLP against U plain torch networks; one agent's parameters in and out."""

import pytest
import torch
from torch import nn

from learning.batched import FleetMLP, polyak_update


def plain_net(dims):
    layers = []
    for i, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(dims) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers).double()


def fleet(U=3, dims=(5, 7, 6, 4), seed=0):
    g = torch.Generator().manual_seed(seed)
    return FleetMLP(U, dims[0], dims[-1], hidden=dims[1:-1], generator=g).double()


def test_fleet_equals_separate_linear_stacks_in_outputs_and_gradients():
    U, dims = 3, (5, 7, 6, 4)
    f = fleet(U, dims)
    nets = [plain_net(dims) for _ in range(U)]
    for j, net in enumerate(nets):
        net.load_state_dict(f.agent_state(j))
    g = torch.Generator().manual_seed(1)
    x = torch.randn(U, 9, dims[0], generator=g, dtype=torch.float64)
    target = torch.randn(U, 9, dims[-1], generator=g, dtype=torch.float64)

    out = f(x)
    ((out - target) ** 2 * torch.arange(1, U + 1).view(U, 1, 1)).sum().backward()
    for j, net in enumerate(nets):
        o = net(x[j])
        torch.testing.assert_close(out[j], o, rtol=0, atol=1e-12)
        ((o - target[j]) ** 2 * (j + 1)).sum().backward()
        for i in range(f.n_layers):
            lin = net[2 * i]
            torch.testing.assert_close(f.weights[i].grad[j], lin.weight.grad.t(), rtol=0, atol=1e-12)
            torch.testing.assert_close(f.biases[i].grad[j], lin.bias.grad, rtol=0, atol=1e-12)


def test_agents_are_independent():
    f = fleet()
    x = torch.randn(3, 4, 5, dtype=torch.float64)
    y0 = f(x)
    x2 = x.clone()
    x2[1] += 10.0
    y1 = f(x2)
    torch.testing.assert_close(y0[[0, 2]], y1[[0, 2]], rtol=0, atol=0)
    assert not torch.allclose(y0[1], y1[1])


def test_depth_and_widths_are_configurable():
    f = FleetMLP(2, 3, 5, hidden=(4,) * 5)
    assert f.n_layers == 6
    assert f(torch.zeros(2, 1, 3)).shape == (2, 1, 5)
    assert FleetMLP(2, 3, 5).dims == (3, 256, 256, 256, 5)
    assert f.n_params == 3 * 4 + 4 + 4 * (4 * 4 + 4) + 4 * 5 + 5


def test_initial_weights_follow_the_generator():
    a, b, c = fleet(seed=4), fleet(seed=4), fleet(seed=5)
    torch.testing.assert_close(a.vectors(), b.vectors(), rtol=0, atol=0)
    assert not torch.equal(a.vectors(), c.vectors())
    bound = 1 / 5 ** 0.5  # first layer fan_in 5, like nn.Linear
    assert a.weights[0].abs().max() <= bound


def test_agent_vector_and_state_round_trips():
    f, other = fleet(seed=0), fleet(seed=1)
    v = other.agent_vector(2)
    assert v.shape == (f.n_params,)
    before = f.vectors().clone()
    f.load_agent_vector(1, v)
    after = f.vectors()
    torch.testing.assert_close(after[1], v, rtol=0, atol=0)
    torch.testing.assert_close(after[[0, 2]], before[[0, 2]], rtol=0, atol=0)  # only agent 1 changed
    torch.testing.assert_close(f.agent_vector(1), v, rtol=0, atol=0)

    s = other.agent_state(0)
    f.load_agent_state(2, s)
    x = torch.randn(3, 4, 5, dtype=torch.float64)
    x[2] = x[0]
    torch.testing.assert_close(f(x)[2], other(x)[0], rtol=0, atol=0)
    # the vector order is the state's order, flattened
    torch.testing.assert_close(f.agent_vector(2), torch.cat([t.reshape(-1) for t in s.values()]), rtol=0, atol=0)

    # copies, not views
    s["0.bias"] += 1.0
    assert not torch.equal(other.agent_state(0)["0.bias"], s["0.bias"])

    vecs = other.vectors()
    f.load_vectors(vecs)
    torch.testing.assert_close(f(x), other(x), rtol=0, atol=0)


def test_loads_refuse_wrong_shapes_and_keys():
    f = fleet()
    with pytest.raises(ValueError, match="agent vector"):
        f.load_agent_vector(0, torch.zeros(f.n_params + 1))
    with pytest.raises(ValueError, match="keys"):
        f.load_agent_state(0, {"0.weight": torch.zeros(7, 5)})
    bad = f.agent_state(0)
    bad["0.weight"] = bad["0.weight"].t()
    with pytest.raises(ValueError, match="layer 0"):
        f.load_agent_state(0, bad)
    with pytest.raises(ValueError, match="agent index"):
        f.agent_state(3)
    with pytest.raises(ValueError, match="input"):
        f(torch.zeros(2, 1, 5, dtype=torch.float64))


def test_polyak_update_by_hand():
    a, b = fleet(seed=0), fleet(seed=1)
    ta, tb = a.vectors().clone(), b.vectors().clone()
    polyak_update(a, b, 0.05)
    torch.testing.assert_close(a.vectors(), 0.95 * ta + 0.05 * tb, rtol=0, atol=1e-15)
    polyak_update(a, b, 1.0)
    torch.testing.assert_close(a.vectors(), tb, rtol=0, atol=0)
    with pytest.raises(ValueError):
        polyak_update(a, b, 1.5)
