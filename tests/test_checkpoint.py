"""Checkpoints: exact round trip of tensors, arrays and RNG states; damaged and mismatched files refused."""

import os

import numpy as np
import pytest
import torch

from learning.checkpoint import CheckpointError, layout_meta, load_checkpoint, save_checkpoint

LAYOUT = {"position": slice(0, 2), "velocity": slice(2, 4), "energy": slice(4, 5)}
META = {"algo": "sac", "n_agents": 2, "obs_dim": 5, "n_actions": 17, "layout": layout_meta(LAYOUT), "episode": 3}


def _state():
    g = np.random.default_rng(7)
    g.random(3)  # a generator part-way through its stream
    tg = torch.Generator().manual_seed(11)
    torch.rand(4, generator=tg)
    return {
        "weights": torch.linspace(-1, 1, 12).reshape(3, 4),
        "half": torch.tensor([0.1, 0.2], dtype=torch.bfloat16),
        "buffer": np.arange(6, dtype=np.int16).reshape(2, 3),
        "flags": np.array([True, False]),
        "count": np.int64(41),
        "scale": np.float32(0.3),
        "np_rng": g.bit_generator.state,
        "torch_rng": tg.get_state(),
        "nested": {"losses": [1.5, float("nan")], "pair": (1, "a"), "none": None, 3: "int key"},
        "empty": torch.zeros(0, 5),
    }


def _ckpt(tmp_path):
    path = tmp_path / "agent.pt"
    save_checkpoint(path, _state(), META)
    return path


def test_round_trip_is_exact_and_restores_rng_streams(tmp_path):
    path = _ckpt(tmp_path)
    state, meta = load_checkpoint(path, {"algo": "sac", "n_agents": 2, "layout": layout_meta(LAYOUT)})
    ref = _state()
    assert torch.equal(state["weights"], ref["weights"])
    assert state["half"].dtype == torch.bfloat16 and torch.equal(state["half"], ref["half"])
    assert isinstance(state["buffer"], np.ndarray) and state["buffer"].dtype == np.int16
    np.testing.assert_array_equal(state["buffer"], ref["buffer"])
    assert state["flags"].dtype == bool and state["flags"].tolist() == [True, False]
    assert state["count"] == 41 and state["count"].dtype == np.int64
    assert state["scale"].dtype == np.float32 and state["scale"] == np.float32(0.3)
    assert state["nested"]["pair"] == (1, "a") and state["nested"][3] == "int key"
    assert np.isnan(state["nested"]["losses"][1]) and state["nested"]["none"] is None
    assert state["empty"].shape == (0, 5)
    # The restored generators continue the stream the saved ones would have drawn.
    g = np.random.default_rng()
    g.bit_generator.state = state["np_rng"]
    g_ref = np.random.default_rng(7)
    g_ref.random(3)
    assert g.random(5).tolist() == g_ref.random(5).tolist()
    tg = torch.Generator()
    tg.set_state(state["torch_rng"])
    tg_ref = torch.Generator().manual_seed(11)
    torch.rand(4, generator=tg_ref)
    assert torch.equal(torch.rand(5, generator=tg), torch.rand(5, generator=tg_ref))
    assert meta["episode"] == 3 and meta["versions"]["torch"] == torch.__version__
    # Nothing but the checkpoint is left in the folder (the temporary file was renamed).
    assert os.listdir(tmp_path) == ["agent.pt"]


def test_saving_an_object_that_is_not_plain_data_names_its_key(tmp_path):
    with pytest.raises(TypeError, match=r"state\.nested\.bad"):
        save_checkpoint(tmp_path / "x.pt", {"nested": {"bad": object()}}, META)
    with pytest.raises(ValueError, match="strict JSON"):
        save_checkpoint(tmp_path / "x.pt", {}, {"algo": float("nan")})
    assert not list(tmp_path.iterdir())


def _one_line_error(path, expect=None) -> str:
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(path, expect or {})
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg
    return msg


@pytest.mark.parametrize("keep", [0.5, 0.9, 0.02])
def test_truncated_file_is_refused(tmp_path, keep):
    path = _ckpt(tmp_path)
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    assert "truncated or corrupted" in _one_line_error(path)


def test_random_bytes_and_missing_file_are_refused(tmp_path):
    path = tmp_path / "noise.pt"
    path.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    assert "truncated or corrupted" in _one_line_error(path)
    assert "no such file" in _one_line_error(tmp_path / "absent.pt")
    assert "not a file" in _one_line_error(tmp_path)


def test_a_changed_byte_in_tensor_data_is_caught_by_the_digest(tmp_path):
    # torch.load alone would load the altered number without complaint.
    path = tmp_path / "w.pt"
    w = torch.arange(1000, dtype=torch.float32)
    save_checkpoint(path, {"w": w}, META)
    data = bytearray(path.read_bytes())
    i = data.find(w[500:502].numpy().tobytes())
    assert i > 0
    data[i] ^= 0xFF
    path.write_bytes(bytes(data))
    assert "digest mismatch" in _one_line_error(path)


def test_foreign_pickles_and_other_torch_files_are_refused(tmp_path):
    unsafe = tmp_path / "unsafe.pt"
    torch.save({"x": np.arange(3)}, unsafe)  # numpy pickles need globals weights_only refuses
    assert "weights_only" in _one_line_error(unsafe)
    plain = tmp_path / "plain.pt"
    torch.save({"w": torch.ones(2)}, plain)
    assert "not a skyfed-checkpoint file" in _one_line_error(plain)


@pytest.mark.parametrize("key, value, words", [
    ("algo", "d3qn", "algo='sac', this run needs algo='d3qn'"),
    ("n_agents", 20, "n_agents=2, this run needs n_agents=20"),
    ("obs_dim", 129, "obs_dim=5"),
])
def test_mismatched_checkpoint_gives_the_one_line_error(tmp_path, key, value, words):
    path = _ckpt(tmp_path)
    assert words in _one_line_error(path, {key: value})


def test_other_layout_names_the_differing_part(tmp_path):
    path = _ckpt(tmp_path)
    other = {"position": slice(0, 2), "velocity": slice(2, 4), "energy": slice(4, 6)}
    msg = _one_line_error(path, {"layout": layout_meta(other)})
    assert "another observation layout" in msg and "'energy'" in msg
    assert "records no 'skills'" in _one_line_error(path, {"skills": ["a"]})


@pytest.mark.parametrize("meta, words", [
    (["sac", 2], "meta is list, not a JSON object"),
    ({**META, "n_agents": "2"}, "meta 'n_agents' is \"2\", expected an integer >= 1"),
    ({**META, "n_agents": True}, "meta 'n_agents' is true, expected an integer >= 1"),
    ({**META, "obs_dim": 0}, "meta 'obs_dim' is 0, expected an integer >= 1"),
    ({**META, "layout": 5}, "meta 'layout' is 5, expected a list of [name, start, stop]"),
    ({**META, "layout": [["position", 2, 0]]}, "meta 'layout'"),
    ({**META, "algo": None}, "meta 'algo' is null, expected a string"),
    ({**META, "parts": ["ue_info", 3]}, "meta 'parts'"),
    ({**META, "new_cities_every_episode": 1}, "expected true or false"),
])
def test_a_well_formed_file_with_a_malformed_meta_is_refused(tmp_path, meta, words):
    """The digest matches (the file is as its writer left it), but its meta is not what this code writes."""
    import json

    from learning.checkpoint import FORMAT, VERSION, _digest, _encode

    path = tmp_path / "crafted.pt"
    text, state = json.dumps(meta), _encode(_state(), "state")
    torch.save({"format": FORMAT, "version": VERSION, "meta": text, "digest": _digest(text, state),
                "state": state}, path)
    msg = _one_line_error(path)
    assert "malformed" in msg and words in msg


def test_every_shipped_checkpoint_meets_the_meta_schema():
    from pathlib import Path

    from learning.checkpoint import meta_problem, read_checkpoint

    shipped = sorted((Path(__file__).resolve().parent.parent / "assets" / "models").rglob("*.pt"))
    assert len(shipped) >= 7
    assert [meta_problem(read_checkpoint(p)[1]) for p in shipped] == [None] * len(shipped)


def test_atomic_file_replaces_whole_or_not_at_all(tmp_path):
    from learning.checkpoint import atomic_file

    target = tmp_path / "f.bin"
    target.write_bytes(b"old")
    with pytest.raises(ValueError):
        with atomic_file(target) as f:
            f.write(b"new, half")
            raise ValueError("the writer failed")
    assert target.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == ["f.bin"]
    with atomic_file(target, private=True) as f:
        f.write(b"new")
    assert target.read_bytes() == b"new" and (target.stat().st_mode & 0o077) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.bin"]
