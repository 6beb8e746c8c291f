"""Federation on Flower: the checked-in app is one Flower accepts, the simulation engine gives the in-process
runtime's parameters, the server half is the runtime's own code, certificates verify, and (slow) real loopback
deployments (warm SuperExecs with a killed node; Flower's own subprocess isolation) give them too."""

import json
import logging
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import tiny_fleet
import torch
from flower_app.skyfed_nodes import NodeSpec, make_factory

from federation.flower.bridge import ServerCore
from federation.flower.certs import make_node_key, make_tls
from federation.flower.client_app import load_factory, make_client_app
from federation.flower.node import node_uavs
from federation.flower.records import content_bytes, pack, unpack
from federation.flower.server_app import (
    FlowerResult,
    FlowerSettings,
    Owners,
    make_server_app,
    node_strategy,
    take_reply,
)
from federation.flower.simulation import inprocess_reference, simulate_run
from federation.link import Link
from federation.strategy import FederationRuntime, FleetPolicy, fleet_policy, make_strategy
from federation.uav_update import UavUpdateConfig
from federation.virtual_states import BoxSampler
from learning.batched import FleetMLP
from skyfed.commands import flower_demo

ROOT = Path(__file__).resolve().parent.parent

TINY = NodeSpec(horizon=6, n_ues=10, hidden=(8,), buffer_size=64, warmup=4, batch_size=8)
NODES = make_factory(TINY)


def tiny(strategy="dfrl", **kw):
    base = dict(n_uavs=4, n_nodes=2, rounds=2, strategy=strategy, G=2, M=16, epochs=1, batches=2, batch_size=8,
                link_success=0.75, link_seed=3, seed=5)
    return FlowerSettings(**{**base, **kw})


@pytest.mark.parametrize("strategy, link_mode", [("dfrl", "exchange"), ("fedavg", "exchange"), ("dfrl", "separate")])
def test_simulation_engine_gives_the_in_process_parameters(strategy, link_mode):
    torch.set_num_threads(1)
    s = tiny(strategy, link_mode=link_mode)
    result, _ = simulate_run(s, NODES)
    ref, stats, _ = inprocess_reference(s, NODES)
    assert result.final.shape == ref.shape and not np.isnan(result.final).any()
    np.testing.assert_allclose(result.final, ref, rtol=0, atol=1e-6)
    # The same rounds: same uploads accepted, same targets sent, same KL.
    assert [r["uploads"] for r in result.rounds] == [st["uploads"] for st in stats]
    assert [r["exchanged"] for r in result.rounds] == [st["exchanged"] for st in stats]
    np.testing.assert_allclose([r["mean_kl"] for r in result.rounds], [st["mean_kl"] for st in stats], rtol=1e-9)
    # Federation did something: without it the parameters differ (the check is not vacuous).
    alone, _, _ = inprocess_reference(tiny("none"), NODES)
    assert np.abs(alone - ref).max() > 1e-4
    assert all(r["bytes"] > 4 * ref.shape[1] for r in result.rounds)  # at least one vector each way
    assert all(0 < r["applied_nodes"] <= s.n_nodes for r in result.rounds if r["exchanged"])


def test_each_node_gets_one_message_per_round_and_the_query_the_last_targets():
    """A round's targets travel with the next round's train message (the last round's with the query):
    a deployed SuperNode starts a ClientApp per message and waits 3 s before looking again after finding
    none, so one message per round is one wait per round."""
    seen = []

    def count(msg, context, call_next):
        has_targets = "arrays" in msg.content and "targets" in msg.content["arrays"]
        seen.append((msg.metadata.message_type, int(context.node_config["partition-id"]), has_targets))
        return call_next(msg, context)

    torch.set_num_threads(1)
    s = tiny("fedavg", rounds=3, link_success=1.0)
    result, _ = simulate_run(s, NODES, mods=[count])
    assert sorted(seen) == sorted([("train", k, r > 0) for k in range(2) for r in range(3)]
                                  + [("query", k, True) for k in range(2)])
    assert [r["applied_nodes"] for r in result.rounds] == [2, 2, 2]


# ------------------------------------------------------------ the checked-in app
APP = flower_demo.FLOWER_APP_DIR


def app_config() -> dict:
    import tomllib

    return tomllib.loads((APP / "pyproject.toml").read_text())["tool"]["flwr"]["app"]["config"]


def test_the_checked_in_app_is_one_flower_accepts_and_bundles_only_its_own_files():
    import io
    import zipfile

    from flwr.cli.build import build_fab_from_disk
    from flwr.cli.config_utils import load_and_validate
    from flwr.clientapp import ClientApp
    from flwr.serverapp import ServerApp

    from federation.flower.client_app import load_ref

    config, warnings = load_and_validate(APP / "pyproject.toml")  # components found in the installed package
    assert warnings == [] and "federations" not in config["tool"]["flwr"]
    components = config["tool"]["flwr"]["app"]["components"]
    assert components == {"serverapp": "federation.flower.server_app:app",
                          "clientapp": "federation.flower.client_app:app"}
    assert isinstance(load_ref(components["serverapp"]), ServerApp)
    assert isinstance(load_ref(components["clientapp"]), ClientApp)
    fab = build_fab_from_disk(APP)  # what `flwr run scripts/flower_app` ships to the nodes
    assert sorted(zipfile.ZipFile(io.BytesIO(fab)).namelist()) == [".info/CONTENT", "pyproject.toml",
                                                                   "skyfed_nodes.py"]


def test_the_app_config_holds_every_setting_with_make_flowers_values():
    cfg = app_config()
    assert set(cfg) == {*FlowerSettings().to_run_config(), "G", "policy-rate", *NodeSpec().to_run_config(),
                        "node-factory"}
    # scripts/flower_demo.py's defaults (make flower): 3 one-UAV nodes, 2 DFRL rounds, G = U = 3, M = 32.
    assert FlowerSettings.from_run_config(cfg) == FlowerSettings(
        n_uavs=3, n_nodes=3, rounds=2, strategy="dfrl", G=3, M=32, link_success=1.0, batch_size=16,
        round_timeout=120.0, join_timeout=120.0)
    assert NodeSpec.from_run_config(cfg) == NodeSpec()
    assert cfg["node-factory"] == "skyfed_nodes:from_run_config"


@pytest.mark.parametrize("extra", [{}, {"policy_rate": 1e-4, "link_mode": "separate", "upload_states": False}])
def test_the_demos_run_config_reaches_the_apps_settings_through_flowers_parser(extra):
    from dataclasses import replace

    from flwr.common.config import fuse_dicts, parse_config_args

    s = tiny(**extra)
    given = parse_config_args([flower_demo.run_config(s, TINY, "/tmp/out dir")])
    fused = fuse_dicts(app_config(), given)  # refuses a key the app's config does not have, as flwr run does
    assert FlowerSettings.from_run_config(fused) == replace(s, out_dir="/tmp/out dir")
    assert NodeSpec.from_run_config(fused) == TINY


def test_the_apps_clientapp_builds_its_nodes_from_the_run_config():
    """make_client_app() without a factory (the app's component) on the simulation engine, whose run
    config is empty: a mod hands it the app's config with TINY's node keys; the run equals in-process."""
    from flwr.app import Context

    from federation.flower.simulation import simulate

    cfg = {**app_config(), **TINY.to_run_config(), "node-factory": "flower_app.skyfed_nodes:from_run_config"}

    def with_run_config(msg, context, call_next):  # Flower refuses a change to a ClientApp's run_config
        return call_next(msg, Context(context.run_id, context.node_id, context.node_config, context.state, cfg))

    torch.set_num_threads(1)
    s = tiny("dfrl")
    result = FlowerResult()
    simulate(make_server_app(s, result), make_client_app(mods=[with_run_config]), s.n_nodes)
    ref, _, _ = inprocess_reference(s, NODES)
    np.testing.assert_allclose(result.final, ref, rtol=0, atol=1e-6)
    assert load_factory(cfg)(1, 2, s.node_config()).uavs == (2, 3)
    with pytest.raises(ValueError, match="module:attribute"):
        load_factory({"node-factory": "skyfed_nodes"})


def test_the_warm_superexec_plugs_into_flowers_loop():
    """flwr 1.42's SuperExec builds its executor through run_superexec.get_executor, which
    federation.flower.warm replaces in its own process; this fails if that hook moves."""
    import inspect

    from flwr.supercore.constant import TaskType
    from flwr.supercore.superexec import run_superexec

    from federation.flower.warm import ForkExecutor

    assert callable(run_superexec.get_executor)
    assert "get_executor(" in inspect.getsource(run_superexec.run_superexec)
    types, fabs = ForkExecutor().get_eligible_capacity(set(TaskType))
    assert types == {TaskType.CLIENT_APP} and fabs == set()


# ------------------------------------------------- a server that trusts no node
BAD_NODE, BAD_UAVS = 1, (2, 3)  # tiny(): 4 UAVs on 2 nodes, node 1 hosts UAVs 2 and 3


def tampered_run(s, change):
    """The run on the simulation engine with node BAD_NODE's ``train`` replies passed through
    ``change(config, arrays)`` (a Flower client mod: what a compromised SuperNode could send)."""
    def mod(msg, context, call_next):
        reply = call_next(msg, context)
        if msg.metadata.message_type == "train" and int(context.node_config["partition-id"]) == BAD_NODE:
            c, a = unpack(reply.content)
            change(c, a)
            reply.content = pack(c, a)
        return reply

    return simulate_run(s, NODES, mods=[mod])[0]


def reference_with(s, monkeypatch, edit):
    """The in-process reference with every round's uploads and states passed through ``edit``."""
    class Edited(FederationRuntime):
        def exchange(self, agent, uploads, download, states=None):
            uploads, states = edit(dict(uploads), dict(states or {}))
            return super().exchange(agent, uploads, download, states)

    monkeypatch.setattr("federation.flower.simulation.FederationRuntime", Edited)
    final, stats, _ = inprocess_reference(s, NODES)
    monkeypatch.undo()
    return final, stats


def granted(s):
    link = Link(s.n_uavs, s.link_success, s.link_seed, mode=s.link_mode)
    return [link.draw().upload for _ in range(s.rounds)]


@pytest.mark.parametrize("strategy", ["dfrl", "fedavg"])
def test_a_node_cannot_upload_for_uavs_it_does_not_host(strategy, caplog):
    """Node 1 adds uploads for node 0's UAV 0 and for ids -1, U and 10**6: refused, logged, and every
    UAV ends as in the honest in-process run (nobody's policy rewritten, the rounds went on)."""
    torch.set_num_threads(1)
    s = tiny(strategy, rounds=3)
    forged = [0, -1, s.n_uavs, 10**6]

    def forge(c, a):
        dims = c["dims"]
        n_params = sum(i * o + o for i, o in zip(dims[:-1], dims[1:]))
        fake = np.full((len(forged), n_params), 0.05, np.float32)  # finite, in the norm bound: only the ids are wrong
        a["uploaded"] = np.concatenate([a["uploaded"], np.asarray(forged, np.int64)])
        a["vectors"] = np.concatenate([a["vectors"], fake]) if "vectors" in a else fake
        if "states" in a:
            a["states"] = np.concatenate([a["states"], np.repeat(a["states"][:1], len(forged), 0)])

    with caplog.at_level(logging.WARNING, logger="federation.flower"):
        result = tampered_run(s, forge)
    ref, stats, _ = inprocess_reference(s, NODES)
    np.testing.assert_allclose(result.final, ref, rtol=0, atol=1e-6)
    assert [r["rejected"] for r in result.rounds] == [len(forged)] * s.rounds
    assert [r["uploads"] for r in result.rounds] == [st["uploads"] for st in stats]
    for u in forged:
        assert f"uploaded UAV {u}, which it does not host" in caplog.text


def test_malformed_states_leave_that_nodes_uavs_out_and_the_round_goes_on(monkeypatch, caplog):
    """Node 1's states have one feature too many: its UAVs' uploads are rejected in every round, as the
    in-process runtime rejects the same states, and node 0's UAVs end as in a run without node 1's uploads."""
    torch.set_num_threads(1)
    s = tiny("dfrl", rounds=3, link_success=1.0)

    def widen(st):
        return np.concatenate([st, np.zeros((*st.shape[:-1], 1), st.dtype)], axis=-1)

    def bad_states(c, a):
        a["states"] = widen(a["states"])

    with caplog.at_level(logging.WARNING, logger="federation"):
        result = tampered_run(s, bad_states)
    same_bad, _ = reference_with(s, monkeypatch, lambda up, st: (up, {**st, **{u: widen(st[u]) for u in BAD_UAVS}}))
    without, stats = reference_with(s, monkeypatch,
                                    lambda up, st: ({u: v for u, v in up.items() if u not in BAD_UAVS},
                                                    {u: v for u, v in st.items() if u not in BAD_UAVS}))
    np.testing.assert_array_equal(same_bad, without)
    np.testing.assert_allclose(result.final, without, rtol=0, atol=1e-6)
    assert [r["rejected"] for r in result.rounds] == [len(BAD_UAVS)] * s.rounds
    assert [r["exchanged"] for r in result.rounds] == [st["exchanged"] for st in stats] == [2, 2, 2]
    assert "rejected the upload of UAV 2: states of shape" in caplog.text
    alone, _, _ = inprocess_reference(tiny("none", rounds=3, link_success=1.0), NODES)
    assert np.abs(alone[:2] - without[:2]).max() > 1e-4  # node 0's UAVs were federated all the same


def test_a_node_that_changes_its_claim_is_refused_in_that_round_only(monkeypatch, caplog):
    """In round 2 node 1 claims node 0's UAVs: its reply is refused (no uploads, no targets for it),
    the others go on, and in round 3 its honest reply counts again."""
    torch.set_num_threads(1)
    s = tiny("fedavg", rounds=3, link_success=1.0)

    def impersonate(c, a):  # node 1 answers one train message per round
        if impersonate.calls == 1:
            c["uavs"] = [0, 1]
        impersonate.calls += 1

    impersonate.calls = 0
    with caplog.at_level(logging.WARNING, logger="federation.flower"):
        result = tampered_run(s, impersonate)
    rounds = iter(range(10))

    def drop_round_2(up, st):
        if next(rounds) != 1:
            return up, st
        return {u: v for u, v in up.items() if u not in BAD_UAVS}, {u: v for u, v in st.items() if u not in BAD_UAVS}

    ref, _ = reference_with(s, monkeypatch, drop_round_2)
    np.testing.assert_allclose(result.final, ref, rtol=0, atol=1e-6)
    assert [r["rejected"] for r in result.rounds] == [0, 1, 0]
    assert [r["uploads"] for r in result.rounds] == [4, 2, 4]
    assert "claims UAVs [0, 1], bound to [2, 3]" in caplog.text


def test_owners_bind_each_node_to_one_share_once():
    owners = Owners(5, 2)  # shares (0, 1, 2) and (3, 4)
    assert owners.claim(11, [3, 4]) is None and owners.of == {11: (3, 4)}
    assert "already bound to node 11" in owners.claim(12, [3, 4])
    assert "not one node's share" in owners.claim(12, [0, 1])
    assert "not one node's share" in owners.claim(12, [0, 1, 2, 3])
    assert "outside the fleet" in owners.claim(12, [0, 1, 5])
    assert "not an integer" in owners.claim(12, ["0", 1, 2])
    assert "no list" in owners.claim(12, None)
    assert owners.claim(12, [0, 1, 2]) is None
    assert "bound to [3, 4]" in owners.claim(11, [0, 1, 2]) and owners.of[11] == (3, 4)


def test_take_reply_keeps_only_the_granted_uploads_of_the_senders_own_uavs():
    owners = Owners(4, 2)
    v = np.arange(12, dtype=np.float32).reshape(4, 3)
    st = np.zeros((4, 2, 5), np.float32)
    ups, sts, why = take_reply(7, {"uavs": [2, 3]}, {"uploaded": np.array([2, 3, 0, 2]), "vectors": v, "states": st},
                               owners, np.array([1, 1, 1, 0], bool))
    assert sorted(ups) == [2] and np.array_equal(ups[2], v[0]) and sorted(sts) == [2]
    assert len(why) == 3 and "UAV 3, whose upload the link did not grant" in why[0]
    assert "UAV 0, which it does not host" in why[1] and "UAV 2 twice" in why[2]
    for arrays in ({"uploaded": np.array([2, 3]), "vectors": v},                      # 2 ids, 4 vectors
                   {"uploaded": np.array([2]), "vectors": v[:1], "states": st},       # 1 id, 4 states
                   {"uploaded": np.array([[2]]), "vectors": v[:1]},                   # ids not a list
                   {"uploaded": np.array([2.0]), "vectors": v[:1]}):                  # ids not integers
        assert take_reply(7, {"uavs": [2, 3]}, arrays, owners, np.ones(4, bool))[:2] == ({}, {})
    assert take_reply(8, {"uavs": [2, 3]}, {}, owners, np.ones(4, bool))[2][0].endswith("already bound to node 7")


def test_a_policy_rate_reaches_the_nodes_eq28():
    torch.set_num_threads(1)
    s = tiny("dfrl", policy_rate=1e-4)
    result, _ = simulate_run(s, NODES)
    ref, _, _ = inprocess_reference(s, NODES)
    np.testing.assert_allclose(result.final, ref, rtol=0, atol=1e-6)
    printed, _, _ = inprocess_reference(tiny("dfrl"), NODES)  # eq. (28) as printed: step tau
    assert np.abs(printed - ref).max() > 1e-6


@pytest.mark.parametrize("rate", [None, 1e-4])
def test_a_node_steps_eq28_as_the_in_process_dfrl_built_like_train_py(rate):
    s = tiny("dfrl", policy_rate=rate)
    cfg, _ = unpack(pack(s.node_config()))  # what a node reads from its message
    node = node_strategy(cfg)
    assert node.update == s.update_config() and node.update.policy_rate == rate
    # train.py: UavUpdateConfig(tau, epochs, policy_rate) into make_strategy (batches as these settings').
    inproc = make_strategy("dfrl", s.G, UavUpdateConfig(tau=s.tau, epochs=s.epochs, batches=s.batches,
                                                         batch_size=s.batch_size, policy_rate=rate))
    printed = make_strategy("dfrl", s.G, UavUpdateConfig(s.tau, s.epochs, s.batches, s.batch_size))
    out = []
    for strategy in (node, inproc, printed):
        agent = tiny_fleet.tiny_agent(3, 5, 4, seed=2)
        fleet = fleet_policy(agent)
        target = fleet.actor.vectors()[1].numpy() + 0.05
        strategy.apply(fleet, {0: target, 2: target})
        out.append(fleet.actor.vectors().clone())
    assert torch.equal(out[0], out[1])
    assert torch.equal(out[0], out[2]) == (rate is None)  # a rate other than tau steps otherwise


def test_server_core_draws_one_exchange_per_uav_by_default_and_uses_the_box():
    core = ServerCore(make_strategy("fedavg"), 6, link_success=0.5, link_seed=1)
    draws = [core.draw() for _ in range(40)]
    assert all(np.array_equal(d.upload, d.download) for d in draws) and 0 < sum(d.upload.sum() for d in draws) < 240
    sep = ServerCore(make_strategy("fedavg"), 6, link_success=0.5, link_seed=1, link_mode="separate")
    assert not all(np.array_equal(d.upload, d.download) for d in (sep.draw() for _ in range(40)))
    assert core.sampler_name == FlowerSettings().sampler == "box" and FlowerSettings().link_mode == "exchange"


def test_server_core_is_the_runtime_server_half():
    """ServerCore's targets are the in-process runtime's, applied by FedAvg's replacement."""
    U = 5
    g = torch.Generator().manual_seed(0)
    actor = FleetMLP(U, 3, 4, (6,), generator=g)
    P = actor.n_params
    vecs = actor.vectors().numpy()
    low, high = -np.ones(3), np.ones(3)
    upload = np.array([1, 1, 0, 1, 1], bool)
    download = np.array([1, 0, 1, 1, 1], bool)
    uploads = {j: vecs[j].copy() for j in np.flatnonzero(upload)}
    uploads[4] = np.full(P, np.nan, np.float32)  # rejected: UAV 4 gets nothing and is in nobody's aggregate
    for name in ("dfrl", "fedavg"):
        core = ServerCore(make_strategy(name, G=2), U, n_states=8, seed=1, sampler="box")
        targets, st = core.serve(uploads, download, actor.dims, low, high)
        rt = FederationRuntime(make_strategy(name, G=2), Link(U), BoxSampler(low, high), 8, seed=1)
        ref_actor = FleetMLP(U, 3, 4, (6,))
        ref_actor.load_vectors(torch.as_tensor(vecs))
        if name == "fedavg":
            rt.exchange(FleetPolicy(actor=ref_actor), uploads, download)
            after = ref_actor.vectors().numpy()
            assert sorted(targets) == [0, 3]
            for j in targets:
                np.testing.assert_array_equal(targets[j], after[j])
            np.testing.assert_allclose(targets[0], vecs[[0, 1, 3]].mean(axis=0), atol=1e-6)
        else:
            assert sorted(targets) == [0, 3] and st["rejected"] == 1
            kl = core.last_kl
            for j in targets:  # top-2 of column j among the valid copies, j itself first
                others = [p for p in (0, 1, 3) if p != j]
                best = min(others, key=lambda p: (kl[p, j], p))
                np.testing.assert_allclose(targets[j], (vecs[j] + vecs[best]) / 2, atol=1e-6)


def test_records_round_trip_and_count_the_array_bytes():
    v = np.arange(12, dtype=np.float32).reshape(3, 4)
    rd = pack({"round": 2, "upload": [1, 0]}, {"vectors": v})
    cfg, arr = unpack(rd)
    assert cfg["round"] == 2 and list(cfg["upload"]) == [1, 0]
    np.testing.assert_array_equal(arr["vectors"], v)
    assert v.nbytes < content_bytes(rd) < v.nbytes + 2000


def test_node_uavs_partition_the_fleet():
    groups = [node_uavs(7, 3, k) for k in range(3)]
    assert groups == [(0, 1, 2), (3, 4), (5, 6)]
    with pytest.raises(ValueError):
        node_uavs(2, 3, 0)


@pytest.mark.parametrize("extra", [{}, {"policy_rate": 1e-4, "link_mode": "separate", "sampler": "recent"}])
def test_settings_travel_through_a_run_config(extra):
    s = tiny(upload_states=False, link_success=0.5, **extra)
    cfg = s.to_run_config()
    assert None not in cfg.values()  # a Flower run config holds no None
    back = FlowerSettings.from_run_config({k: str(v) if isinstance(v, bool) else v for k, v in cfg.items()})
    assert back == s
    assert FlowerSettings.from_run_config({"policy-rate": ""}).policy_rate is None


def test_certificates_verify_and_node_keys_load(tmp_path):
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    paths = make_tls(tmp_path)
    ca = x509.load_pem_x509_certificate(paths["ca"].read_bytes())
    cert = x509.load_pem_x509_certificate(paths["cert"].read_bytes())
    cert.verify_directly_issued_by(ca)
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "localhost" in san.get_values_for_type(x509.DNSName)
    assert [str(ip) for ip in san.get_values_for_type(x509.IPAddress)] == ["127.0.0.1"]
    keys = make_node_key(tmp_path, "n0")
    priv = serialization.load_ssh_private_key(keys["private"].read_bytes(), None)
    pub = serialization.load_ssh_public_key(keys["public"].read_bytes())
    assert priv.public_key().public_numbers() == pub.public_numbers()
    assert (paths["key"].stat().st_mode & 0o077) == 0


@pytest.mark.slow
def test_loopback_deployment_with_a_killed_node(tmp_path):
    out = tmp_path / "flower"
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "flower_demo.py"), "--nodes", "3", "--rounds", "2",
                        "--out", str(out), "--json", "--kill-node", "2", "--kill-round", "2", "--timeout", "400",
                        "--round-timeout", "90"], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    summary = json.loads(p.stdout)
    assert summary["rounds_completed"] == 2 and summary["nodes"] == 3
    assert summary["replies_per_round"] == [3, 2]
    assert summary["killed"]["node"] == 2
    assert summary["max_abs_diff_vs_inprocess"] < 1e-5 and summary["isolation"] == "warm"
    left = subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True).stdout.split()
    assert not left, f"processes left running: {left}"


@pytest.mark.slow
def test_loopback_deployment_on_flowers_own_isolation_gives_the_in_process_parameters(tmp_path):
    """Flower's default: a cold flwr-clientapp per message, which imports skyfed_nodes from the run's FAB."""
    out = tmp_path / "flower"
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "flower_demo.py"), "--nodes", "2", "--rounds", "1",
                        "--isolation", "subprocess", "--out", str(out), "--json"],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    summary = json.loads(p.stdout)
    assert summary["rounds_completed"] == 1 and summary["replies_per_round"] == [2]
    assert summary["max_abs_diff_vs_inprocess"] == 0.0 and summary["isolation"] == "subprocess"


def test_flower_demo_refuses_another_commands_results_before_starting_anything(tmp_path):
    # An evaluate.py folder (its manifest and a run's staging folder): refused in one line, untouched.
    out = tmp_path / "eval"
    out.mkdir()
    (out / "manifest.json").write_text('{"script": "evaluate.py", "files": ["summary.json"]}')
    (out / "summary.json").write_text("{}")
    (out / ".partial-999999").mkdir()
    (out / ".partial-999999" / "summary.json").write_text("{}")
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "flower_demo.py"), "--nodes", "1", "--rounds", "1",
                        "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stderr.strip().count("\n") == 0, p.stderr
    assert "holds an earlier run's files" in p.stderr and "--overwrite" in p.stderr
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before


def test_the_demo_runs_as_skyfed_flower_demo_from_any_folder(tmp_path):
    """The command finds the app's folder and nodes through the installed package, with neither scripts/ on
    sys.path nor the checkout as the current folder: a bad flag gets its one line, exit 2, nothing made."""
    out = tmp_path / "flower"
    p = subprocess.run([sys.executable, "-m", "skyfed", "flower_demo", "--nodes", "0", "--out", str(out)],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 2 and p.stderr == "error: --nodes must be an integer in [1, inf], got 0\n", p.stderr
    assert not out.exists()
    assert APP == ROOT / "scripts" / "flower_app"


def test_a_killed_nodes_last_state_is_read_through_the_migrations(tmp_path):
    """The demo fills a node that missed the final query from its saved state as skyfed.migrations reads it:
    one written before content versions (no warm-slot count) gives the trained parameters too."""
    from learning.checkpoint import save_checkpoint

    torch.set_num_threads(1)
    s = tiny(n_uavs=2, G=2, rounds=1)
    node = flower_demo.make_factory(TINY)(1, 2, s.node_config())
    fresh = node.vectors()
    node.train_round(0)
    trained = node.vectors()
    assert np.abs(trained - fresh).max() > 0  # the check is not vacuous: a fresh node differs
    agent = {k: v for k, v in node.agent.state_dict().items() if k != "warm_slots"}
    (tmp_path / "state").mkdir()
    save_checkpoint(tmp_path / "state" / "node1_run3.pt", {"agent": agent},
                    {"node": 1, "uavs": [1], "content_version": 1})
    final = np.full((2, trained.shape[1]), np.nan, np.float32)
    final[0] = 0.0  # node 0 answered
    flower_demo._fill_from_state(final, s, TINY, tmp_path)
    np.testing.assert_array_equal(final[1:], trained)
    assert not final[0].any()
