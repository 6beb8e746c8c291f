"""Ship a trained fleet: the policy-only part of a train.py checkpoint.

    python scripts/export_policy.py out/train/shdrln-s0 --out assets/models/shdrln-fleet20

A resumable checkpoint holds replay buffers, critics and optimiser moments
(hundreds of MB); acting greedily needs only the actors (and, for SHDRLN, the
DSNs). This writes ``model.pt`` with those, as float16 by default (half the
size; evaluation upcasts to float32, so what is evaluated is the rounded
weights), and ``provenance.json`` with the run's command, seed, commit and
episodes and this export's command. ``scripts/evaluate.py --policy DIR`` and
``--policy DIR/model.pt`` read it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch
import tyro

from learning.checkpoint import cast_floats, load_checkpoint, save_checkpoint
from skyfed import cli, migrations
from skyfed.wiring import policies
from skyfed.wiring.policies import SHIPPED as MODEL
from skyfed.wiring.policies import checkpoint_file
from skyfed.wiring.provenance import command_line, recorded_path

OUTPUTS = (MODEL, "provenance.json")
DTYPES = {"float16": torch.float16, "float32": torch.float32}


@dataclass
class Args:
    checkpoint: tyro.conf.Positional[Path]
    """A train.py checkpoint, or its run folder."""
    out: Path = Path("out/model")
    """Output folder for model.pt and provenance.json."""
    dtype: str = "float16"
    """Storage precision of the weights: float16 or float32."""
    overwrite: bool = False
    """Replace the files of an earlier export in --out (refused otherwise)."""


def read_run_config(source: Path):
    """The training run's config.json beside ``source`` (None when there is none); ValueError when damaged."""
    config_file = source.parent / "config.json"
    if not config_file.exists():
        return None
    try:
        return json.loads(config_file.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise ValueError(f"--checkpoint {source}: its run's {config_file} cannot be read "
                         f"({type(e).__name__}: {e})") from None


def main(args: Args) -> Path:
    with cli.arguments():
        from mjsim.checks import choice

        choice("--dtype", args.dtype, DTYPES)
        source = checkpoint_file(args.checkpoint)
        state, meta = migrations.upgrade(*load_checkpoint(source), source)
        if "agent" not in state or "algo" not in meta:
            raise ValueError(f"--checkpoint {source}: holds no train.py agent state")
        if meta["algo"] not in policies.AGENTS:
            raise ValueError(f"--checkpoint {source}: algorithm {meta['algo']!r} is not one this code can build")
        policies.check_agent_config(source, meta)
        training_run = read_run_config(source)
    run = cli.prepare_out(args, OUTPUTS, "export_policy.py")
    from mjsim.env import FleetEnv
    from mjsim.fleet import paper_fleet

    env = FleetEnv(paper_fleet(int(meta["n_agents"])), backend="kinematic", seed=0, n_ues=1, horizon=1,
                   **policies.observation_options(meta))
    agent = policies.agent_from_checkpoint(state, meta, env)
    policy = cast_floats(agent.policy_state(), DTYPES[args.dtype])
    out_meta = {**meta, "kind": "policy", "dtype": args.dtype, "source": recorded_path(source)}
    save_checkpoint(run.path(MODEL), {"policy": policy}, out_meta)
    # From the arguments, not sys.argv: the experiments engine exports inside its own process.
    command = command_line("export_policy.py", args, positional=("checkpoint",))
    cli.add_provenance(run, command=command, source_checkpoint=recorded_path(source), dtype=args.dtype,
                       algo=meta["algo"], n_uavs=int(meta["n_agents"]), episodes=meta.get("episode"),
                       training_run=training_run)
    run.finish()
    print(f"written: {args.out / MODEL} ({(args.out / MODEL).stat().st_size / 1e6:.1f} MB), provenance.json")
    return args.out / MODEL

