"""SkyFed's Flower app (scripts/flower_app) on a real Flower deployment on this machine (loopback only).

    python scripts/flower_demo.py --nodes 3 --rounds 2 --out out/flower --json
    skyfed flower_demo --nodes 3 --rounds 2 --out out/flower --kill-node 2 --kill-round 1 --json

Generates a CA, a server certificate for 127.0.0.1/localhost and one
authentication key per SuperNode (:mod:`federation.flower.certs`); starts a
SuperLink (TLS, SuperNode authentication on), registers the nodes' public
keys with ``flwr supernode register``, starts the SuperNodes, each with a
warm SuperExec beside it (:mod:`federation.flower.warm`; ``--isolation
subprocess``: Flower's default, a cold ``flwr-clientapp`` per message), and
submits the checked-in app with ``flwr run scripts/flower_app skyfed
--run-config ...``: its ServerApp (:mod:`federation.flower.server_app`) runs
the rounds, its ClientApp (:mod:`federation.flower.client_app`) the nodes
(``scripts/flower_app/skyfed_nodes.py``). Every process is started in its
own process group and all of them are stopped on the way out, error or not.

Afterwards the same nodes are trained and federated in this process by
the in-process runtime (:func:`~federation.flower.simulation.inprocess_reference`)
and the final parameters compared: ``max_abs_diff_vs_inprocess``.

``--kill-node J --kill-round R`` kills SuperNode J (its process group) as
soon as it starts round R's local training: the server counts it as a
failed link (the round completes with the others, J keeps its parameters);
the in-process reference then treats J as gone from round R.

Printed JSON (``--json``; also DIR/summary.json): rounds_completed, nodes,
bytes_per_round, round_seconds, inprocess_round_seconds,
max_abs_diff_vs_inprocess, and details.

Its flags are argparse's, not an ``Args`` dataclass: ``main(argv)`` parses
them itself, with argparse's own wording for a malformed value or an unknown
flag (as one ``error:`` line, exit status 2).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from federation.flower.certs import make_node_key, make_tls
from federation.flower.node import node_uavs
from federation.flower.server_app import FlowerSettings
from federation.flower.simulation import inprocess_reference
from federation.link import DEFAULT_LINK_MODE, LINK_MODES
from mjsim.checks import in_range, integer, positive
from mjsim.constants import REPO_ROOT
from mjsim.outputs import MANIFEST, write_json, write_text
from skyfed import cli

#: The checked-in Flower app (pyproject.toml's [tool.flwr.app]; the nodes in skyfed_nodes.py). A folder of
#: the checkout, not of the installed packages: ``flwr run`` packs the whole folder into the app's bundle.
FLOWER_APP_DIR = REPO_ROOT / "scripts" / "flower_app"
BIN = Path(sys.executable).parent
ISOLATIONS = ("warm", "subprocess")
#: The name its outputs record (manifest.json, provenance.json), as for every command: its script's.
SCRIPT = "flower_demo.py"


def app_module(name: str):
    """Module ``name`` of the Flower app, imported from :data:`FLOWER_APP_DIR` under that name, as a warm
    SuperExec and a ClientApp import it (the folder is on their ``sys.path``; it is no installed package)."""
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, FLOWER_APP_DIR / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module  # before it runs: its dataclasses look their module up there
        try:
            spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[name]
            raise
    return sys.modules[name]


# The nodes' env and agent: the app's own module, the one its ClientApps build their nodes with.
_nodes = app_module("skyfed_nodes")
NodeSpec, make_factory = _nodes.NodeSpec, _nodes.make_factory


# ------------------------------------------------------------- deployment
def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    return json.dumps(str(v))


def run_config(s: FlowerSettings, spec: NodeSpec, out_dir: str = "") -> str:
    """``flwr run --run-config``'s argument for the run ``s`` of nodes ``spec`` (keys of the app's config)."""
    cfg = {**s.to_run_config(), **spec.to_run_config(), "out-dir": str(out_dir)}
    if s.policy_rate is None:
        cfg["policy-rate"] = ""
    return " ".join(f"{k}={_toml_value(v)}" for k, v in cfg.items())


class Deployment:
    """Starts and, on exit, stops (process group by process group) a SuperLink and SuperNodes."""

    def __init__(self, out: Path, n_nodes: int, timeout: float):
        self.out, self.n_nodes, self.timeout = out, n_nodes, timeout
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs = out / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        # A SuperExec asks its SuperNode for a task every FLWR_SUPEREXEC_TASK_POLL_INTERVAL seconds
        # (flwr's default 1 s); 0.2 s shortens a round for a few more requests a second (docs/performance.md).
        self.env = {"FLWR_SUPEREXEC_TASK_POLL_INTERVAL": "0.2", **os.environ, "FLWR_HOME": str(out / "flwr_home"),
                    "PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": "1", "FLWR_TELEMETRY_ENABLED": "0",
                    "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}"}

    def start(self, name: str, argv: list[str], group: int = 0) -> subprocess.Popen:
        """Start ``argv`` in a process group of its own (``group`` 0), or in process ``group``'s."""
        log = open(self.logs / f"{name}.log", "w")
        where = {"process_group": int(group)}
        p = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=self.env, cwd=self.out, **where)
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
                os.killpg(os.getpgid(p.pid), sig)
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


def start_node(d: Deployment, k: int, port: int, tls: dict, key: dict, node_cfg: str, isolation: str,
               ready: Path) -> None:
    """SuperNode ``k`` (and, for ``warm``, its SuperExec, in the SuperNode's process group, which
    creates ``ready`` once it has loaded the app)."""
    runtime = free_port()
    sn = d.start(f"supernode{k}", [str(BIN / "flower-supernode"), "--superlink", f"127.0.0.1:{port}",
                                   "--root-certificates", str(tls["ca"]),
                                   "--auth-supernode-private-key", str(key["private"]),
                                   "--node-config", node_cfg, "--host", "127.0.0.1", "--port", str(runtime),
                                   "--isolation", "process" if isolation == "warm" else "subprocess"])
    if isolation == "warm":
        d.start(f"superexec{k}", [sys.executable, "-m", "federation.flower.warm",
                                  "--runtime-api-address", f"127.0.0.1:{runtime}", "--insecure",
                                  "--parent-pid", str(sn.pid), "--path", str(FLOWER_APP_DIR),
                                  "--preload", "federation.flower.client_app", "skyfed_nodes",
                                  "--warm-up", "skyfed_nodes:warm_up", "--ready-file", str(ready)], group=sn.pid)


def deploy(s: FlowerSettings, spec: NodeSpec, out: Path, kill: tuple[int, int] | None, timeout: float,
           isolation: str = "warm") -> dict:
    """The deployment run (module docstring); returns the ServerApp's result file and what was killed."""
    tls = make_tls(out / "certs")
    keys = [make_node_key(out / "keys", f"node{k}") for k in range(s.n_nodes)]
    # flwr 1.42 serves the Fleet, Control and Runtime APIs over HTTPS on one port.
    port = free_port()
    home = out / "flwr_home"
    home.mkdir(exist_ok=True)
    # The SuperLink connection `flwr run ... skyfed` submits to (flwr 1.42 reads connections from
    # $FLWR_HOME/config.toml; a pyproject's [tool.flwr.federations] is a legacy form it migrates).
    write_text(home / "config.toml",
               f'[superlink]\ndefault = "skyfed"\n\n[superlink.skyfed]\naddress = "127.0.0.1:{port}"\n'
               f'root-certificates = "{tls["ca"]}"\n')
    progress = out / "progress"
    progress.mkdir(exist_ok=True)
    for f in [*progress.glob("*.started"), *progress.glob("*.ready"), *(out / "state").glob("node*_run*.pt")]:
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
            start_node(d, k, port, tls, keys[k], node_cfg, isolation, progress / f"node{k}.ready")
        # The run starts once every warm SuperExec has loaded the app, so round 1 times a round, not a start.
        deadline = time.monotonic() + min(timeout, 120.0)
        while isolation == "warm" and not all((progress / f"node{k}.ready").exists() for k in range(s.n_nodes)):
            for name, proc in d.procs.items():
                if proc.poll() is not None:
                    raise RuntimeError(f"{name} exited with {proc.returncode} (logs in {d.logs})")
            if time.monotonic() > deadline:
                raise RuntimeError(f"the SuperExecs were not ready within {min(timeout, 120.0):.0f} s "
                                   f"(logs in {d.logs})")
            time.sleep(0.1)
        t0 = time.monotonic()
        d.cli([str(BIN / "flwr"), "run", str(FLOWER_APP_DIR), "skyfed", "--run-config",
               run_config(s, spec, str(out))])
        result_file = out / "flower_result.json"
        while not result_file.exists():
            if time.monotonic() - t0 > timeout:
                raise RuntimeError(f"no result within {timeout:.0f} s (logs in {d.logs})")
            if kill is not None and killed is None and (progress / f"node{kill[0]}_round{kill[1]}.started").exists():
                d.kill(f"supernode{kill[0]}")
                killed = {"node": kill[0], "round": kill[1] + 1, "after_seconds": time.monotonic() - t0}
            for name, proc in d.procs.items():
                gone = killed is not None and name in (f"supernode{kill[0]}", f"superexec{kill[0]}")
                if proc.poll() is not None and not gone:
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
    from skyfed import migrations

    factory = make_factory(spec)
    for k in range(s.n_nodes):
        uavs = list(node_uavs(s.n_uavs, s.n_nodes, k))
        saved = sorted((out / "state").glob(f"node{k}_run*.pt"))
        if np.isnan(final[uavs]).any() and saved:
            node = factory(k, s.n_nodes, s.node_config())
            # Through the one migration point, as every checkpoint this code reads.
            state, _ = migrations.upgrade(*load_checkpoint(saved[-1]), saved[-1])
            node.agent.load_state_dict(state["agent"])
            final[uavs] = node.vectors()


# -------------------------------------------------------------------- CLI
#: What a deployment writes into --out (files and folders).
OUTPUTS = ("certs", "keys", "flwr_home", "logs", "progress", "state", "flower_params.npz", "flower_result.json",
           "summary.json", "provenance.json")


class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors are skyfed/cli.py's: one ``error:`` line, exit status 2 (no usage line)."""

    def error(self, message):
        cli.fail(message)


def check_args(a) -> tuple[int, tuple[int, int] | None]:
    """Each flag on its own, before anything starts (ValueError naming it). Returns (UAVs, the kill)."""
    nodes = integer("--nodes", a.nodes, minimum=1)
    uavs = nodes if a.uavs is None else integer("--uavs", a.uavs, minimum=1)
    if nodes > uavs:
        raise ValueError(f"--nodes must be at most --uavs ({uavs}: one UAV at least per node), got {nodes}")
    rounds = integer("--rounds", a.rounds, minimum=1)
    if a.G is not None:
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


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """The command on ``argv`` (default: this process's arguments); ``prog`` names it in ``--help``'s
    usage line (default: the script's name)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    p = _Parser(prog=prog, description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--nodes", type=int, default=3, help="SuperNodes (each hosts --uavs / --nodes UAVs)")
    p.add_argument("--uavs", type=int, default=None, help="UAVs in the fleet (default: one per node)")
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--strategy", choices=["dfrl", "fedavg", "none"], default="dfrl")
    p.add_argument("--G", type=int, default=None,
                   help="DFRL group size (default: the whole fleet, G = U, as Fig. 7's server)")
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
    p.add_argument("--isolation", choices=ISOLATIONS, default="warm",
                   help="warm: each ClientApp forked from a SuperExec that has loaded it (federation.flower.warm); "
                        "subprocess: Flower's default, a fresh flwr-clientapp process per message")
    p.add_argument("--out", required=True, help="output folder (certificates, logs, state, summary.json)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an earlier run's files in --out (refused otherwise, as every command does)")
    a = p.parse_args(argv)
    with cli.arguments():
        uavs, kill = check_args(a)
    out = Path(a.out)
    # A file, an uncreatable or read-only folder, a full disk, a folder in use or an earlier run's files
    # (unless --overwrite) fail here, before any process starts; the run's provenance record begins.
    run = cli.prepare_out(a, OUTPUTS, SCRIPT)
    # argparse flags are no dataclass to list: the command line as given.
    cli.add_provenance(run, command=shlex.join(["python", f"scripts/{SCRIPT}", *argv]))
    # The deployment writes into --out as it goes (its processes need the paths): with --overwrite the
    # earlier run's files go first, its manifest first of all, so no manifest names files no longer its.
    for name in [MANIFEST, *run.earlier]:
        target = out / name
        if target.is_dir() and not target.is_symlink():
            shutil.rmtree(target)
        else:
            target.unlink(missing_ok=True)
    spec = NodeSpec()
    s = FlowerSettings(n_uavs=uavs, n_nodes=a.nodes, rounds=a.rounds, strategy=a.strategy, G=a.G, M=a.M,
                       link_success=a.link_success, link_mode=a.link_mode, policy_rate=a.policy_rate,
                       seed=a.seed, batch_size=spec.batch_size,
                       round_timeout=a.round_timeout, join_timeout=min(120.0, a.timeout))
    res = deploy(s, spec, out, kill, a.timeout, a.isolation)
    dead = None if res["killed"] is None else {res["killed"]["node"]: res["killed"]["round"] - 1}
    if dead:
        _fill_from_state(res["final"], s, spec, out)
    ref, _, ref_seconds = inprocess_reference(s, make_factory(spec), dead=dead)
    rounds = res["rounds"]
    summary = {"rounds_completed": len(rounds), "nodes": res["nodes"], "uavs": uavs, "strategy": a.strategy,
               "isolation": a.isolation,
               "bytes_per_round": [r["bytes"] for r in rounds], "round_seconds": [r["seconds"] for r in rounds],
               "inprocess_round_seconds": ref_seconds / a.rounds,
               "replies_per_round": [r["replies"] for r in rounds],
               "max_abs_diff_vs_inprocess": float(np.nanmax(np.abs(res["final"] - ref))),
               "final_params_missing": int(np.isnan(res["final"]).any(axis=1).sum()),
               "killed": res["killed"], "tls": True, "node_authentication": True,
               "wall_seconds": res["wall_seconds"]}
    # Its processes wrote into --out itself, not into the run's staging folder, and the manifest names their
    # folders too (the staged run's finish() moves and lists files only): the last files are written in
    # place, the record prepare_out began among them, the manifest last.
    record = cli.provenance_of(run)
    write_json(out / "summary.json", summary)
    write_json(out / cli.PROVENANCE, record.record())
    write_json(out / MANIFEST, {"script": SCRIPT, "files": sorted(n for n in OUTPUTS if (out / n).exists()),
                                "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
    diff = summary["max_abs_diff_vs_inprocess"]
    print(json.dumps(summary, indent=2) if a.json else
          f"{len(rounds)} rounds on {res['nodes']} nodes, max |diff| vs in-process {diff:.3g}")
    return 0
