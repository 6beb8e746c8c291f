"""SkyFed's federation on a real Flower deployment on this machine (loopback only).

    python scripts/flower_demo.py --nodes 3 --rounds 2 --out out/flower --json
    python scripts/flower_demo.py --nodes 3 --rounds 2 --out out/flower --kill-node 2 --kill-round 1 --json

Generates a CA, a server certificate for 127.0.0.1/localhost and one
authentication key per SuperNode (:mod:`federation.flower.certs`); starts a
SuperLink (TLS, SuperNode authentication on), registers the nodes' public
keys with ``flwr supernode register``, starts the SuperNodes, each hosting
its share of the UAVs (:func:`~federation.flower.node.node_uavs`) with
their areas (``mjsim.env.FleetEnv``) and a small SAC agent, and submits the
run with ``flwr run``: the ServerApp (:mod:`federation.flower.server_app`)
runs the rounds. Every process is started in its own process group and all
of them are stopped on the way out, error or not.

Afterwards the same nodes are trained and federated in this process by
the in-process runtime (:func:`~federation.flower.node.run_inprocess`) and
the final parameters compared: ``max_abs_diff_vs_inprocess``.

``--kill-node J --kill-round R`` kills SuperNode J (its process group) as
soon as it starts round R's local training: the server counts it as a
failed link (the round completes with the others, J keeps its parameters);
the in-process reference then treats J as gone from round R.

:func:`flower_bench` measures rounds of 20 nodes on Flower's simulation
engine against the in-process runtime (``scripts/bench.py flower``).

Printed JSON (``--json``; also DIR/summary.json): rounds_completed, nodes,
bytes_per_round, round_seconds, max_abs_diff_vs_inprocess, and details.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import signal
import socket
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import cli
import numpy as np
import torch

from federation.flower.certs import make_node_key, make_tls
from federation.flower.client_app import make_client_app
from federation.flower.node import NodeTrainer, node_uavs, run_inprocess
from federation.flower.server_app import FlowerResult, FlowerSettings, make_server_app
from federation.link import DEFAULT_LINK_MODE, LINK_MODES, Link
from federation.strategy import FederationRuntime
from federation.virtual_states import make_sampler
from learning.agents import SacAgent
from learning.sac import SacConfig
from mjsim.checks import in_range, integer, positive
from mjsim.env import FleetEnv
from mjsim.fleet import paper_fleet
from mjsim.outputs import prepare_out, write_json, write_text

SCRIPTS = Path(__file__).resolve().parent
BIN = Path(sys.executable).parent


# ------------------------------------------------------------------ nodes
@dataclass
class NodeSpec:
    """Each node's env and agent (small by default: the demo shows the plumbing, not learning)."""

    backend: str = "kinematic"
    horizon: int = 10
    n_ues: int = 20
    hidden: tuple[int, ...] = (32,)
    buffer_size: int = 256
    warmup: int = 8
    batch_size: int = 16


def make_factory(spec: NodeSpec):
    """The node factory (node, n_nodes, config) -> NodeTrainer the ClientApp and the reference share."""
    sac = SacConfig(hidden=tuple(spec.hidden), batch_size=spec.batch_size, buffer_size=spec.buffer_size,
                    warmup=spec.warmup)

    def factory(node: int, n_nodes: int, cfg: dict) -> NodeTrainer:
        n_uavs, seed = int(cfg["n-uavs"]), int(cfg["seed"])
        uavs = node_uavs(n_uavs, n_nodes, node)
        fleet = paper_fleet(max(20, n_uavs))
        env = FleetEnv([fleet[u] for u in uavs], backend=spec.backend, seed=seed * 1000 + node,
                       horizon=spec.horizon, n_ues=spec.n_ues)
        agent = SacAgent(len(uavs), env.single_observation_space.shape[0], int(env.single_action_space.n), sac,
                         seed=seed * 1000 + node)
        return NodeTrainer(env, agent, uavs, node, seed, int(cfg["episodes"]))

    return factory


def inprocess_reference(s: FlowerSettings, spec: NodeSpec, dead=None) -> tuple[np.ndarray, list[dict], float]:
    """The same nodes and rounds on the in-process runtime: (final (U, P), per-round stats, seconds)."""
    factory = make_factory(spec)
    nodes = [factory(k, s.n_nodes, s.node_config()) for k in range(s.n_nodes)]
    box = nodes[0].env.single_observation_space
    runtime = FederationRuntime(s.make_strategy(), Link(s.n_uavs, s.link_success, s.link_seed, mode=s.link_mode),
                                make_sampler(s.sampler, box.low, box.high), s.M, s.max_norm, s.seed)
    t0 = time.perf_counter()
    stats = run_inprocess(nodes, runtime, s.rounds, upload_states=s.upload_states, dead=dead)
    seconds = time.perf_counter() - t0
    final = np.zeros((s.n_uavs, nodes[0].actor.n_params), np.float32)
    for n in nodes:
        final[list(n.uavs)] = n.vectors()
    return final, stats, seconds


def simulate_run(s: FlowerSettings, spec: NodeSpec) -> tuple[FlowerResult, float]:
    """The run on Flower's simulation engine (clients in this process): (result, seconds)."""
    from federation.flower.simulation import simulate

    result = FlowerResult()
    t0 = time.perf_counter()
    simulate(make_server_app(s, result), make_client_app(make_factory(spec)), s.n_nodes)
    return result, time.perf_counter() - t0


def flower_bench(nodes: int = 20, rounds: int = 3, strategy: str = "dfrl", spec: NodeSpec | None = None,
                 seed: int = 0) -> dict:
    """Round latency and bytes per round of ``nodes`` one-UAV nodes on Flower's simulation engine, and
    the compute overhead against the in-process runtime on the same rounds (same seeds, same run).

    The 20 nodes run on the simulation engine, not as 20 SuperNode processes: a deployment's
    ClientApp is a fresh process per message (torch and mjsim imported each time), which two
    cores cannot carry for 20 nodes (see the README's Flower section for the 3-node figures).
    """
    torch.set_num_threads(1)
    spec = spec or NodeSpec()
    s = FlowerSettings(n_uavs=nodes, n_nodes=nodes, rounds=rounds, strategy=strategy, G=min(10, nodes),
                       M=128, seed=seed, batch_size=spec.batch_size)
    result, sim_seconds = simulate_run(s, spec)
    final, _, inproc_seconds = inprocess_reference(s, spec)
    rs = result.rounds
    flower_round = float(np.median([r["seconds"] for r in rs]))
    return {"engine": "flower simulation engine (in-process backend), loopback not used", "nodes": nodes,
            "rounds": rounds, "strategy": strategy,
            "round_seconds": flower_round,
            "bytes_per_round": float(np.mean([r["bytes"] for r in rs])),
            "inprocess_round_seconds": inproc_seconds / rounds,
            "overhead": flower_round / (inproc_seconds / rounds) - 1.0,
            "flower_seconds_total": sim_seconds, "inprocess_seconds_total": inproc_seconds,
            "max_abs_diff_vs_inprocess": float(np.nanmax(np.abs(result.final - final)))}


# ------------------------------------------------------------- deployment
def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


APP_MODULE = '''"""Generated by scripts/flower_demo.py: the Flower app's components."""
import sys
sys.path.insert(0, {scripts!r})
import flower_demo  # noqa: E402
server = flower_demo.make_server_app()
client = flower_demo.make_client_app(flower_demo.make_factory(flower_demo.NodeSpec(**{spec!r})))
'''

APP_TOML = '''[build-system]
requires = ["setuptools>=68"]
build-backend = "setuptools.build_meta"

[project]
name = "skyfed-federation"
version = "0.1.0"
description = "SkyFed DFRL/FedAvg over Flower"
license = "Apache-2.0"
dependencies = []

[tool.flwr.app]
publisher = "skyfed"

[tool.flwr.app.components]
serverapp = "skyfed_flower_app:server"
clientapp = "skyfed_flower_app:client"

[tool.flwr.app.config]
{config}
'''


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    return json.dumps(str(v))


class Deployment:
    """Starts and, on exit, stops (process group by process group) a SuperLink and SuperNodes."""

    def __init__(self, out: Path, n_nodes: int, timeout: float):
        self.out, self.n_nodes, self.timeout = out, n_nodes, timeout
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs = out / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.env = {**os.environ, "FLWR_HOME": str(out / "flwr_home"), "PYTHONUNBUFFERED": "1",
                    "OMP_NUM_THREADS": "1", "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}"}

    def start(self, name: str, argv: list[str]) -> subprocess.Popen:
        log = open(self.logs / f"{name}.log", "w")
        p = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=self.env, cwd=self.out,
                             start_new_session=True)
        log.close()
        self.procs[name] = p
        return p

    def cli(self, argv: list[str], timeout: float | None = None) -> str:
        p = subprocess.run(argv, env=self.env, cwd=self.out, capture_output=True, text=True,
                           timeout=timeout or self.timeout, start_new_session=True)
        if p.returncode != 0:
            raise RuntimeError(f"{shlex.join(argv)} failed ({p.returncode}): {(p.stdout + p.stderr).strip()[-2000:]}")
        return p.stdout

    def kill(self, name: str, sig=signal.SIGKILL) -> None:
        p = self.procs.get(name)
        if p is not None and p.poll() is None:
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        for name in self.procs:
            self.kill(name, signal.SIGTERM)
        deadline = time.monotonic() + 10
        for p in self.procs.values():
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for name in self.procs:  # anything left, and the groups' children (ServerApp, ClientApps)
            self.kill(name, signal.SIGKILL)
        for p in self.procs.values():
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass
        return False


def _wait_port(port: int, timeout: float, proc: subprocess.Popen, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"{what} exited with {proc.returncode} before listening on {port}")
        with socket.socket() as sock:
            if sock.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    raise RuntimeError(f"{what} did not listen on 127.0.0.1:{port} within {timeout:.0f} s")


def deploy(s: FlowerSettings, spec: NodeSpec, out: Path, kill: tuple[int, int] | None, timeout: float) -> dict:
    """The deployment run (module docstring); returns the ServerApp's result file and what was killed."""
    tls = make_tls(out / "certs")
    keys = [make_node_key(out / "keys", f"node{k}") for k in range(s.n_nodes)]
    # flwr 1.42 serves the Fleet, Control and Runtime APIs over HTTPS on one port.
    port = free_port()
    app = out / "app"
    app.mkdir(exist_ok=True)
    # Atomic writes: a full disk leaves the earlier files whole (and no temporaries), not a truncated app.
    write_text(app / "skyfed_flower_app.py", APP_MODULE.format(scripts=str(SCRIPTS), spec=asdict(spec)))
    cfg = {**s.to_run_config(), "out-dir": str(out)}
    write_text(app / "pyproject.toml", APP_TOML.format(
        config="\n".join(f"{k} = {_toml_value(v)}" for k, v in cfg.items())))
    home = out / "flwr_home"
    home.mkdir(exist_ok=True)
    write_text(home / "config.toml",
               f'[superlink]\ndefault = "skyfed"\n\n[superlink.skyfed]\naddress = "127.0.0.1:{port}"\n'
               f'root-certificates = "{tls["ca"]}"\n')
    progress = out / "progress"
    progress.mkdir(exist_ok=True)
    for f in [*progress.glob("*.started"), *(out / "state").glob("node*_run*.pt")]:
        f.unlink()  # a previous run's markers and node states would confuse this one
    (out / "flower_result.json").unlink(missing_ok=True)
    killed = None
    with Deployment(out, s.n_nodes, timeout) as d:
        link = d.start("superlink", [str(BIN / "flower-superlink"), "--ssl-ca-certfile", str(tls["ca"]),
                                     "--ssl-certfile", str(tls["cert"]), "--ssl-keyfile", str(tls["key"]),
                                     "--enable-supernode-auth", "--host", "127.0.0.1", "--port", str(port),
                                     "--disable-runtime-dependency-installation"])
        _wait_port(port, min(timeout, 60.0), link, "the SuperLink")
        for k in range(s.n_nodes):
            d.cli([str(BIN / "flwr"), "supernode", "register", str(keys[k]["public"]), "skyfed"])
        for k in range(s.n_nodes):
            node_cfg = (f"partition-id={k} num-partitions={s.n_nodes} state-dir={json.dumps(str(out / 'state'))} "
                        f"progress-dir={json.dumps(str(progress))}")
            d.start(f"supernode{k}", [str(BIN / "flower-supernode"), "--superlink", f"127.0.0.1:{port}",
                                      "--root-certificates", str(tls["ca"]),
                                      "--auth-supernode-private-key", str(keys[k]["private"]),
                                      "--node-config", node_cfg, "--host", "127.0.0.1", "--port", str(free_port())])
        t0 = time.monotonic()
        d.cli([str(BIN / "flwr"), "run", str(app), "skyfed"])
        result_file = out / "flower_result.json"
        while not result_file.exists():
            if time.monotonic() - t0 > timeout:
                raise RuntimeError(f"no result within {timeout:.0f} s (logs in {d.logs})")
            if kill is not None and killed is None and (progress / f"node{kill[0]}_round{kill[1]}.started").exists():
                d.kill(f"supernode{kill[0]}")
                killed = {"node": kill[0], "round": kill[1] + 1, "after_seconds": time.monotonic() - t0}
            for name, proc in d.procs.items():
                if proc.poll() is not None and not (killed and name == f"supernode{kill[0]}"):
                    raise RuntimeError(f"{name} exited with {proc.returncode} (logs in {d.logs})")
            time.sleep(0.01)
        result = json.loads(result_file.read_text())
    result["final"] = np.load(out / "flower_params.npz")["final"]
    result["killed"] = killed
    result["wall_seconds"] = time.monotonic() - t0
    return result


def _fill_from_state(final: np.ndarray, s: FlowerSettings, spec: NodeSpec, out: Path) -> None:
    """Rows of nodes that did not answer the final query, from their last saved state on disk
    (a killed node's parameters as it left them)."""
    from learning.checkpoint import load_checkpoint

    factory = make_factory(spec)
    for k in range(s.n_nodes):
        uavs = list(node_uavs(s.n_uavs, s.n_nodes, k))
        saved = sorted((out / "state").glob(f"node{k}_run*.pt"))
        if np.isnan(final[uavs]).any() and saved:
            node = factory(k, s.n_nodes, s.node_config())
            node.agent.load_state_dict(load_checkpoint(saved[-1])[0]["agent"])
            final[uavs] = node.vectors()


# -------------------------------------------------------------------- CLI
class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors are scripts/cli.py's: one ``error:`` line, exit status 2 (no usage line)."""

    def error(self, message):
        cli.fail(message)


def check_args(a) -> tuple[int, tuple[int, int] | None]:
    """Each flag on its own, before anything starts (ValueError naming it). Returns (UAVs, the kill)."""
    nodes = integer("--nodes", a.nodes, minimum=1)
    uavs = nodes if a.uavs is None else integer("--uavs", a.uavs, minimum=1)
    if nodes > uavs:
        raise ValueError(f"--nodes must be at most --uavs ({uavs}: one UAV at least per node), got {nodes}")
    rounds = integer("--rounds", a.rounds, minimum=1)
    integer("--G", a.G, minimum=1, maximum=uavs)
    integer("--M", a.M, minimum=1)
    in_range("--link-success", a.link_success, 0.0, 1.0)
    if a.policy_rate is not None:
        in_range("--policy-rate", a.policy_rate, 0.0, 1.0)
    integer("--seed", a.seed, minimum=0)
    positive("--round-timeout", a.round_timeout)
    positive("--timeout", a.timeout)
    if a.kill_node is None:
        if a.kill_round is not None:
            raise ValueError("--kill-round needs --kill-node")
        return uavs, None
    integer("--kill-node", a.kill_node, minimum=0, maximum=nodes - 1)
    r = rounds if a.kill_round is None else integer("--kill-round", a.kill_round, minimum=1, maximum=rounds)
    return uavs, (a.kill_node, r - 1)


def main(argv=None) -> int:
    p = _Parser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--nodes", type=int, default=3, help="SuperNodes (each hosts --uavs / --nodes UAVs)")
    p.add_argument("--uavs", type=int, default=None, help="UAVs in the fleet (default: one per node)")
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--strategy", choices=["dfrl", "fedavg", "none"], default="dfrl")
    p.add_argument("--G", type=int, default=2, help="DFRL group size")
    p.add_argument("--M", type=int, default=32, help="virtual states per round")
    p.add_argument("--link-success", type=float, default=1.0,
                   help="V, the probability that a UAV's exchange (upload and download) happens in a round")
    p.add_argument("--link-mode", choices=LINK_MODES, default=DEFAULT_LINK_MODE,
                   help="exchange: one draw per UAV and round for its upload and download; separate: two "
                        "independent draws (a UAV exchanges with probability V^2)")
    p.add_argument("--policy-rate", type=float, default=None,
                   help="step size of eq. (28)'s policy-difference term (default: tau, as printed)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--kill-node", type=int, default=None, help="kill this SuperNode during --kill-round")
    p.add_argument("--kill-round", type=int, default=None, help="1-based round (default: the last)")
    p.add_argument("--round-timeout", type=float, default=120.0, help="seconds the server waits for a phase")
    p.add_argument("--timeout", type=float, default=300.0, help="seconds the whole deployment may take")
    p.add_argument("--out", required=True, help="output folder (certificates, logs, state, summary.json)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    a = p.parse_args(argv)
    with cli.arguments():
        uavs, kill = check_args(a)
        out = Path(a.out)
        # A file, an uncreatable or read-only folder or a full disk fail here, before any process starts.
        prepare_out(out, True, (), script="flower_demo.py", flag="--out")
    spec = NodeSpec()
    s = FlowerSettings(n_uavs=uavs, n_nodes=a.nodes, rounds=a.rounds, strategy=a.strategy, G=a.G, M=a.M,
                       link_success=a.link_success, link_mode=a.link_mode, policy_rate=a.policy_rate,
                       seed=a.seed, batch_size=spec.batch_size,
                       round_timeout=a.round_timeout, join_timeout=min(120.0, a.timeout))
    res = deploy(s, spec, out, kill, a.timeout)
    dead = None if res["killed"] is None else {res["killed"]["node"]: res["killed"]["round"] - 1}
    if dead:
        _fill_from_state(res["final"], s, spec, out)
    ref, _, _ = inprocess_reference(s, spec, dead=dead)
    rounds = res["rounds"]
    summary = {"rounds_completed": len(rounds), "nodes": res["nodes"], "uavs": uavs, "strategy": a.strategy,
               "bytes_per_round": [r["bytes"] for r in rounds], "round_seconds": [r["seconds"] for r in rounds],
               "replies_per_round": [r["replies"] for r in rounds],
               "max_abs_diff_vs_inprocess": float(np.nanmax(np.abs(res["final"] - ref))),
               "final_params_missing": int(np.isnan(res["final"]).any(axis=1).sum()),
               "killed": res["killed"], "tls": True, "node_authentication": True,
               "wall_seconds": res["wall_seconds"]}
    write_json(out / "summary.json", summary)
    diff = summary["max_abs_diff_vs_inprocess"]
    print(json.dumps(summary, indent=2) if a.json else
          f"{len(rounds)} rounds on {res['nodes']} nodes, max |diff| vs in-process {diff:.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(cli.guard(main))
