"""learning/widen.py: an agent's state carried to an observation with parts appended, by hand and through
train.py --init-from into an --observe-wind run."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from learning.widen import appended_parts, widen_inputs


def test_appended_parts_reads_where_the_new_parts_start_and_refuses_anything_else():
    have = [["position", 0, 2], ["velocity", 2, 4]]
    assert appended_parts(have, have + [["wind", 4, 6]]) == (4, 2, ("wind",))
    assert appended_parts(have, have + [["teammates", 4, 9], ["wind", 9, 11]]) == (4, 7, ("teammates", "wind"))
    assert appended_parts(have, have) is None                                     # nothing appended
    assert appended_parts(have, [["velocity", 0, 2], ["position", 2, 4], ["wind", 4, 6]]) is None  # reordered
    assert appended_parts(have, [["position", 0, 2], ["velocity", 2, 5], ["wind", 5, 7]]) is None  # resized
    assert appended_parts(have + [["wind", 4, 6]], have) is None                  # a part dropped
    assert appended_parts(have, have + [["wind", 5, 7]]) is None                  # a gap
    assert appended_parts(None, have) is None


def test_widen_inputs_inserts_zeros_on_the_one_axis_that_grew_and_keeps_the_rest():
    w = torch.arange(2 * 3 * 4, dtype=torch.float32).view(2, 3, 4)   # (networks, inputs, outputs)
    template = {"w": torch.empty(2, 5, 4), "b": torch.empty(2, 4), "obs_dim": 3, "n": 7, "rng": torch.empty(3),
                "replay": {"obs": np.empty((2, 0, 5), np.float32)}, "pending": []}
    state = {"w": w, "b": torch.ones(2, 4), "obs_dim": 3, "n": 7, "rng": torch.tensor([1, 2, 3]),
             "replay": {"obs": np.arange(2 * 4 * 3, dtype=np.float32).reshape(2, 4, 3)}, "pending": []}
    out = widen_inputs(state, template, at=2, width=2)
    expected = torch.cat([w[:, :2], torch.zeros(2, 2, 4), w[:, 2:]], dim=1)
    assert torch.equal(out["w"], expected) and out["w"].shape == (2, 5, 4)
    assert torch.equal(out["b"], torch.ones(2, 4)) and out["b"] is not state["b"]
    assert out["obs_dim"] == 5 and out["n"] == 7 and torch.equal(out["rng"], state["rng"])
    # The replay's filled length is its own (the fresh template holds none); its columns grow.
    obs = out["replay"]["obs"]
    assert obs.shape == (2, 4, 5) and not obs[:, :, 2:4].any()
    assert np.array_equal(obs[:, :, [0, 1, 4]], state["replay"]["obs"])
    assert state["w"].shape == (2, 3, 4) and state["obs_dim"] == 3                # the input is left alone


def test_entries_the_fresh_agent_holds_in_another_form_widen_like_those_of_their_shape():
    # A fresh optimiser holds no moments; the trained one's follow the parameters they belong to.
    w, step = torch.ones(2, 3), torch.tensor(4.0)
    state = {"net": {"w": w, "b": torch.ones(3)},
             "opt": {"state": {0: {"exp_avg": 2 * w, "step": step}, 1: {"exp_avg": torch.ones(3)}}}}
    template = {"net": {"w": torch.empty(4, 3), "b": torch.empty(3)}, "opt": {"state": {}}}
    out = widen_inputs(state, template, at=1, width=2)
    moment = out["opt"]["state"][0]["exp_avg"]
    assert torch.equal(moment, torch.tensor([[2.0] * 3, [0.0] * 3, [0.0] * 3, [2.0] * 3]))
    assert torch.equal(out["opt"]["state"][0]["step"], step) and out["opt"]["state"][1]["exp_avg"].shape == (3,)
    # Skills the load replaces whole, stored in another form than the fresh agent's, by shape too.
    out = widen_inputs({"net": state["net"], "dsns": [{"fleet": 1, "weights": [torch.ones(2, 2)]}]},
                       {"net": template["net"], "dsns": [{"biases.0": torch.empty(2)}]}, at=1, width=2)
    assert torch.equal(out["dsns"][0]["weights"][0], torch.ones(2, 2)) and out["dsns"][0]["fleet"] == 1


def test_widen_inputs_names_the_place_of_a_difference_it_cannot_explain():
    with pytest.raises(ValueError, match=r"state\['w'\]: shape \(2, 3\) cannot become \(2, 6\)"):
        widen_inputs({"w": torch.zeros(2, 3)}, {"w": torch.zeros(2, 6)}, at=3, width=2)
    with pytest.raises(ValueError, match=r"state\['w'\]"):                     # two axes grew
        widen_inputs({"w": torch.zeros(2, 3)}, {"w": torch.zeros(4, 5)}, at=3, width=2)
    # An optimiser moment of a shape that one parameter widened on and another kept could be either's.
    w = torch.zeros(3, 3)
    with pytest.raises(ValueError, match=r"state\['opt'\]\[0\]: entries of shape \(3, 3\)"):
        widen_inputs({"w": w, "h": w, "opt": {0: w}}, {"w": torch.zeros(5, 3), "h": w, "opt": {}}, at=1, width=2)
    with pytest.raises(ValueError, match="entries"):
        widen_inputs({"a": [torch.zeros(1)]}, {"a": []}, at=0, width=1)
    with pytest.raises(ValueError, match="at must be"):
        widen_inputs({}, {}, at=-1, width=1)


def _first_layer(actor: dict) -> torch.Tensor:
    return actor["trunk.weights.0"]


def test_init_from_a_still_air_fleet_into_an_observe_wind_run_starts_and_learns_as_it(tmp_path, capsys):
    from learning.checkpoint import load_checkpoint
    from skyfed.wiring import training as train
    from tests.test_train import _flat_args

    kw = dict(sharing="shared-outcome", episodes=1)
    src = _flat_args(tmp_path / "still", "sac", **kw)
    src.sac.outcome_head = "legendre"
    train.main(src)
    # The same start and still air, once blind and once observing the wind: the wind columns read zero,
    # so both runs learn alike and the observing one's wind rows stay at zero weight.
    blind = _flat_args(tmp_path / "blind", "sac", init_from=tmp_path / "still", **kw)
    seeing = _flat_args(tmp_path / "seeing", "sac", init_from=tmp_path / "still", observe_wind=True, **kw)
    for args in (blind, seeing):
        args.sac = src.sac
        train.main(args)
    a, meta_a = load_checkpoint(tmp_path / "blind" / "checkpoint.pt")
    b, meta_b = load_checkpoint(tmp_path / "seeing" / "checkpoint.pt")
    at = dict((n, (s, e)) for n, s, e in meta_b["layout"])["wind"][0]
    assert at == meta_a["obs_dim"] and meta_b["obs_dim"] == at + 2
    for net in ("actor", "critic", "critic_target"):
        wa, wb = _first_layer(a["agent"]["learner"][net]), _first_layer(b["agent"]["learner"][net])
        assert wb.shape[1] == wa.shape[1] + 2
        assert not wb[:, at:at + 2].any()
        torch.testing.assert_close(torch.cat([wb[:, :at], wb[:, at + 2:]], dim=1), wa, rtol=0, atol=1e-5)
    ra, rb = a["agent"]["replay"]["data"]["obs"], b["agent"]["replay"]["data"]["obs"]
    assert not rb[..., at:at + 2].any()
    torch.testing.assert_close(torch.cat([rb[..., :at], rb[..., at + 2:]], dim=-1), ra, rtol=0, atol=0)
    assert "init_from" in (tmp_path / "seeing" / "config.json").read_text()

    # An observing fleet cannot start a blind run (its wind columns would be dropped): one line naming it.
    capsys.readouterr()
    with pytest.raises(SystemExit):
        back = _flat_args(tmp_path / "back", "sac", init_from=tmp_path / "seeing", **kw)
        back.sac = src.sac
        train.main(back)
    assert "--init-from" in capsys.readouterr().err
    # A blind fleet that flew in wind has no still-air replay to fill the columns with zeros: refused.
    windy = _flat_args(tmp_path / "windy", "sac", random_wind=(0.0, 5.0), **kw)
    windy.sac = src.sac
    train.main(windy)
    capsys.readouterr()
    with pytest.raises(SystemExit):
        seeing = _flat_args(tmp_path / "seeing2", "sac", init_from=tmp_path / "windy", observe_wind=True,
                            random_wind=(0.0, 5.0), **kw)
        seeing.sac = src.sac
        train.main(seeing)
    err = capsys.readouterr().err
    assert "flew in wind without observing it" in err and err.count("\n") == 1, err


def test_init_from_a_fleet_flown_alone_into_shared_areas_starts_acting_as_it_flew(tmp_path):
    from learning.checkpoint import load_checkpoint
    from learning.schedule import UpdateSchedule
    from mjsim.fleet import paper_fleet
    from skyfed.wiring import training as train
    from tests.test_train import _flat_args

    kw = dict(sharing="shared-outcome", episodes=1)
    src = _flat_args(tmp_path / "alone", "sac", **kw)
    src.sac.outcome_head = "legendre"
    train.main(src)
    pair = _flat_args(tmp_path / "pair", "sac", init_from=tmp_path / "alone", uavs_per_area=2, **kw)
    pair.sac = src.sac
    fleet = paper_fleet(2)

    def agent_of(args):
        env = train.make_env(fleet, args, None)
        return env, train.build_agent("sac", env, train.algo_config(args), args.seed, None, sharing=args.sharing,
                                      schedule=UpdateSchedule(), n_step=args.n_step, device="cpu")

    env1, alone = agent_of(src)
    alone.load_state_dict(load_checkpoint(tmp_path / "alone" / "checkpoint.pt")[0]["agent"])
    env2, widened = agent_of(pair)
    state, widen = train.read_init_checkpoint(pair, env2)
    at, width = widen
    assert (at, width) == (env1.single_observation_space.shape[0], 5)       # one teammate: dx, dy, dvx, dvy, 1
    widened.load_state_dict(widen_inputs(state["agent"], widened.state_dict(), at, width))
    # The teammate's columns read real values, but their zero weights leave every score as the lone fleet's.
    obs2 = env2.reset(seed=4)[0]
    assert obs2[:, at + width - 1].tolist() == [1.0, 1.0] and np.abs(obs2[:, at:at + 4]).sum() > 0
    obs1 = np.delete(obs2, np.s_[at:at + width], axis=1)
    p1 = alone.learner.probs(torch.as_tensor(alone.inputs(obs1), dtype=torch.float32)[None])
    p2 = widened.learner.probs(torch.as_tensor(widened.inputs(obs2), dtype=torch.float32)[None])
    torch.testing.assert_close(p2, p1, rtol=0, atol=1e-6)
    # Its stored transitions, collected alone, say so: no teammate.
    replay = widened.state_dict()["replay"]["data"]["obs"]
    assert replay.shape[-1] == alone.state_dict()["replay"]["data"]["obs"].shape[-1] + width
    assert not np.asarray(replay)[..., at:at + width].any()
    train.main(pair)                                                          # and the run trains from there
    assert "init_from" in (tmp_path / "pair" / "config.json").read_text()


def test_widening_to_teammates_takes_a_source_that_flew_in_wind_and_widening_to_wind_does_not(tmp_path, capsys):
    from skyfed.wiring import training as train
    from tests.test_train import _flat_args

    kw = dict(sharing="shared-outcome", episodes=1, random_wind=(0.0, 5.0))
    windy = _flat_args(tmp_path / "windy", "sac", **kw)
    train.main(windy)
    # Its replay met wind and no teammate: the teammates columns can be filled with the truth ...
    pair = _flat_args(tmp_path / "pair", "sac", init_from=tmp_path / "windy", uavs_per_area=2, **kw)
    pair.sac = windy.sac
    train.main(pair)
    assert "init_from" in (tmp_path / "pair" / "config.json").read_text()
    # ... the wind columns cannot, with the teammates or without them.
    capsys.readouterr()
    both = _flat_args(tmp_path / "both", "sac", init_from=tmp_path / "windy", uavs_per_area=2, observe_wind=True,
                      **kw)
    both.sac = windy.sac
    with pytest.raises(SystemExit) as e:
        train.main(both)
    err = capsys.readouterr().err
    assert e.value.code == 2 and "flew in wind without observing it" in err and err.count("\n") == 1, err
