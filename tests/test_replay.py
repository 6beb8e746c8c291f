"""Per-UAV replay: independent sampling, masks, ring overwrite, exact resume."""

import numpy as np
import pytest
import torch

from learning.replay import FleetReplay, SkillReplay


def fill(buf, n, start=0, mask=None):
    U, D = buf.n_agents, buf.obs_dim
    for t in range(start, start + n):
        # the entry written at step t by agent j carries the code 100 j + t
        code = 100 * np.arange(U) + t
        obs = np.repeat(code[:, None], D, axis=1).astype(np.float32)
        buf.add(obs, code % 17, code.astype(np.float32), obs + 0.5, (code % 2).astype(bool), mask=mask)


def test_sample_shapes_and_dtypes():
    buf = FleetReplay(3, 10, 4, seed=0)
    fill(buf, 5)
    s = buf.sample(8)
    assert s["obs"].shape == (3, 8, 4) and s["next_obs"].shape == (3, 8, 4)
    assert s["action"].dtype == torch.int64 and s["action"].shape == (3, 8)
    assert s["reward"].shape == (3, 8) and s["done"].dtype == torch.float32
    # every field of a sampled row comes from the same entry
    torch.testing.assert_close(s["obs"][..., 0], s["reward"])
    torch.testing.assert_close(s["next_obs"][..., 0], s["reward"] + 0.5)
    torch.testing.assert_close(s["action"], s["reward"].long() % 17)
    torch.testing.assert_close(s["done"], (s["reward"].long() % 2).float())


def test_each_agent_samples_only_its_own_entries_independently():
    buf = FleetReplay(3, 50, 2, seed=1)
    fill(buf, 20)
    s = buf.sample(200)
    code = s["reward"].long()
    for j in range(3):
        assert ((code[j] // 100) == j).all()
        assert set((code[j] % 100).tolist()) <= set(range(20))
    # independent indices: agents do not pick the same slots
    assert not torch.equal(code[0] % 100, code[1] % 100)
    # uniform over the 20 entries: every entry is drawn in 200 samples
    assert len(set((code[0] % 100).tolist())) == 20


def test_mask_stores_only_selected_agents():
    buf = FleetReplay(3, 10, 2, seed=0)
    fill(buf, 4, mask=np.array([True, False, True]))
    fill(buf, 2, start=4, mask=np.array([False, True, False]))
    assert buf.sizes().tolist() == [4, 2, 4]
    s = buf.sample(100)
    assert set((s["reward"][1].long() % 100).tolist()) == {4, 5}
    assert set((s["reward"][0].long() % 100).tolist()) == {0, 1, 2, 3}


def test_ring_overwrites_the_oldest_entries():
    buf = FleetReplay(2, 5, 1, seed=0)
    fill(buf, 8)
    assert buf.sizes().tolist() == [5, 5]
    s = buf.sample(400)
    assert set((s["reward"][0].long() % 100).tolist()) == {3, 4, 5, 6, 7}


def test_state_dict_round_trip_gives_identical_future_samples():
    buf = FleetReplay(3, 6, 2, seed=7)
    fill(buf, 9, mask=np.array([True, True, False]))
    fill(buf, 2, start=9)
    buf.sample(4)
    state = buf.state_dict()
    fresh = FleetReplay(3, 6, 2, seed=123)
    fresh.load_state_dict(state)
    assert fresh.sizes().tolist() == buf.sizes().tolist() == [6, 6, 2]
    for step in range(3):
        fill(buf, 1, start=20 + step)
        fill(fresh, 1, start=20 + step)
        a, b = buf.sample(5), fresh.sample(5)
        for k in a:
            torch.testing.assert_close(a[k], b[k], rtol=0, atol=0)
    # the saved state is a snapshot: later adds do not change it
    assert state["size"].tolist() == [6, 6, 2]
    with pytest.raises(ValueError, match="replay state"):
        FleetReplay(2, 6, 2).load_state_dict(state)


def test_seed_determines_samples():
    a, b, c = FleetReplay(2, 10, 1, seed=3), FleetReplay(2, 10, 1, seed=3), FleetReplay(2, 10, 1, seed=4)
    for buf in (a, b, c):
        fill(buf, 10)
    torch.testing.assert_close(a.sample(16)["reward"], b.sample(16)["reward"], rtol=0, atol=0)
    assert not torch.equal(a.sample(16)["reward"], c.sample(16)["reward"])


def test_sampling_an_empty_agent_is_refused():
    buf = FleetReplay(2, 5, 1)
    fill(buf, 1, mask=np.array([True, False]))
    with pytest.raises(ValueError, match=r"agents \[1\]"):
        buf.sample(2)


def test_skill_replay_carries_duration():
    buf = SkillReplay(2, 5, 3, seed=0)
    obs = np.zeros((2, 3), np.float32)
    buf.add(obs, [1, 4], [0.5, 2.0], obs, [False, True], duration=[3, 1])
    s = buf.sample(4)
    assert s["duration"].dtype == torch.int64
    assert s["duration"][0].tolist() == [3] * 4 and s["duration"][1].tolist() == [1] * 4
    assert s["action"][1].tolist() == [4] * 4
    with pytest.raises(ValueError, match="missing"):
        buf.add(obs, [1, 4], [0.5, 2.0], obs, [False, True])
    with pytest.raises(ValueError, match="duration"):
        buf.add(obs, [1, 4], [0.5, 2.0], obs, [False, True], duration=[0, 1])
