"""SkyFed from Python: what the commands do, as functions (``import skyfed``).

    import skyfed

    env = skyfed.make_env(n_uavs=20, backend="kinematic", seed=1000)
    result = skyfed.evaluate(["manual", "random", "sac-legendre-fleet20"], env, episodes=3, seed=1000)
    print(result.table[0])                       # {"policy": "manual", "eta_mean": ..., ...}

    config = skyfed.train_config("sac", n_uavs=4, episodes=5, run_dir="out/api/sac")
    run = skyfed.train(config)                   # a train.py run: its folder, metrics and averages
    model = skyfed.export(run.run_dir, "out/api/sac-model")
    policy = skyfed.load_policy(model, env)

The commands are these functions with flags: a bad argument raises ValueError
with the message a command prints after ``error:``. A policy is named as
``evaluate.py --policy`` names it: a baseline (``random``, ``manual``,
``skill:NAME``), a shipped model (a folder of ``assets/models``, e.g.
``sac-legendre-fleet20``), a train.py run folder, an export_policy.py folder
or a checkpoint file; or it is given as an object with ``reset()`` and
``act(obs)``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from mjsim.constants import MODELS_DIR, SKILLS_DIR
from mjsim.env import FleetEnv
from skyfed import cli
from skyfed.wiring import evaluation, training
from skyfed.wiring import export as exporting
from skyfed.wiring import policies as named
from skyfed.wiring.policies import SHIPPED


def shipped_models() -> list[str]:
    """The names of the shipped fleets (``assets/models/NAME/model.pt``)."""
    return sorted(p.parent.name for p in MODELS_DIR.glob(f"*/{SHIPPED}"))


def _source(name: str | Path) -> str:
    """A policy name as :func:`skyfed.wiring.named.make_policy` takes it: a shipped model's name
    becomes its folder."""
    text = str(name)
    if text in named.POLICIES or named.is_checkpoint_label(text):
        return text
    if (MODELS_DIR / text / SHIPPED).is_file():
        return str(MODELS_DIR / text)
    raise ValueError(f"unknown policy {text!r}; valid: {', '.join(named.POLICIES)}, a shipped model "
                     f"({', '.join(shipped_models())}) or a checkpoint path (a .pt file or a run folder)")


def make_env(n_uavs: int = 20, backend: str = "kinematic", seed: int = 0, first_uav: int = 1, **kwargs) -> FleetEnv:
    """The paper fleet's UAVs j = first_uav .. first_uav + n_uavs - 1 over the cities of ``seed``;
    ``kwargs`` go to :class:`mjsim.env.FleetEnv` (horizon, power_model, weights, ...)."""
    with cli.raising():
        return FleetEnv(cli.paper_fleet(n_uavs, first_uav), backend=backend, seed=seed, **kwargs)


def make_baseline(name: str, env: FleetEnv, seed: int = 0):
    """A baseline by name (``random``, ``manual``, ``skill:NAME``) for ``env``; the manual route flies
    each airframe's least-energy speed."""
    if name not in named.POLICIES:
        raise ValueError(f"unknown baseline {name!r}; valid: {', '.join(named.POLICIES)}")
    return named.make_policy(name, env, seed)


def make_agent(algo: str, env: FleetEnv, config=None, seed: int = 0, **options):
    """A new, untrained fleet agent of a registered algorithm for ``env``, as train.py builds it: ``config``
    its hyperparameters (default: the algorithm's), ``options`` those of
    :func:`skyfed.wiring.policies.build_agent` (``sharing``, ``n_step``, ``skills_dir``, ``device``); SHDRLN's
    skills are the shipped ones (``mjsim.constants.SKILLS_DIR``) unless ``skills_dir`` names others."""
    if algo not in named.AGENTS:
        raise ValueError(f"unknown algorithm {algo!r}; valid: {', '.join(named.AGENTS)}")
    if config is None:
        config = named.AGENTS[algo].make_default()
    options.setdefault("skills_dir", SKILLS_DIR)
    return named.build_agent(algo, env, config, seed, **options)


def load_policy(source: str | Path, env: FleetEnv, seed: int = 0, sample: bool = False):
    """A trained fleet as a policy for ``env``: a shipped model's name, a run or model folder, or a
    checkpoint file, checked against ``env``'s fleet and observation layout. It acts greedily, or
    with ``sample`` draws its actions (seeded by ``seed``)."""
    path = _source(source)
    if path in named.POLICIES:
        raise ValueError(f"{path!r} is a baseline, not a trained model: use make_baseline")
    try:
        return named.make_policy(path, env, seed, sample=sample)
    except named.CheckpointError as e:
        raise ValueError(str(e)) from None


@dataclass(frozen=True)
class Evaluation:
    """What :func:`evaluate` measured: evaluate.py's summary.json, table.csv and per_uav.csv."""

    summary: dict
    """Policy label -> means and stds of every metric, constraint shares, per-UAV means and stds."""
    table: list[dict]
    """One row per policy: the columns of table.csv (``eta_mean``, ``eta_std``, ...)."""
    per_uav: list[dict]
    """One row per policy and UAV: the columns of per_uav.csv."""


def evaluate(policies: Sequence[str | Path] | Mapping[str, object], env: FleetEnv | Callable[[], FleetEnv],
             episodes: int = 5, seed: int = 0, sample: bool = False, first_uav: int = 1) -> Evaluation:
    """Fly every policy for ``episodes`` episodes (seeds seed, seed + 1, ...) in ``env`` (or in the env a
    factory makes): evaluate.py's numbers, as data. ``policies``: names or paths, or labels mapped to
    policy objects; ``first_uav`` numbers the per-UAV rows as Table II does."""
    from mjsim import checks

    checks.integer("episodes", episodes, minimum=1)
    checks.integer("seed", seed, minimum=0)
    env = env() if callable(env) and not isinstance(env, FleetEnv) else env
    if isinstance(policies, Mapping):
        built = dict(policies)
    else:
        labels = [str(p) for p in policies]
        if len(set(labels)) != len(labels):
            raise ValueError(f"a policy is named twice: {labels}")
        built = {label: (make_baseline(label, env, seed) if label in named.POLICIES
                         else load_policy(label, env, seed, sample)) for label in labels}
    if not built:
        raise ValueError("evaluate needs at least one policy")
    summary = {label: evaluation.run_policy(policy, env, seed, episodes) for label, policy in built.items()}
    table = [dict(zip(evaluation.TABLE_COLUMNS, row)) for row in evaluation.table_rows(summary)]
    per_uav = [dict(zip(evaluation.PER_UAV_COLUMNS, row)) for row in evaluation.per_uav_rows(summary, first_uav)]
    return Evaluation(summary, table, per_uav)


def train_config(algo: str = training.DEFAULT_ALGO, **settings):
    """train.py's arguments for ``algo`` with ``settings`` by field name (``n_uavs=4``, ``episodes=5``,
    ``run_dir="out/x"``; hyperparameters as ``sac=SacConfig(...)``): the dataclass ``train`` takes. The
    skills default to the shipped ones (``mjsim.constants.SKILLS_DIR``), wherever the current folder is."""
    kind = training.args_for(algo)
    names = {f.name for f in dataclasses.fields(kind)}
    unknown = sorted(set(settings) - names)
    if unknown:
        raise ValueError(f"train_config({algo!r}): unknown setting(s) {', '.join(unknown)}; "
                         f"valid: {', '.join(sorted(names))}")
    if "run_dir" in settings:
        settings["run_dir"] = Path(settings["run_dir"])
    # The command's default is relative to the repository root it runs from; from Python, the shipped skills.
    settings["skills_dir"] = Path(settings.get("skills_dir", SKILLS_DIR))
    return kind(algo=algo, **settings)


@dataclass(frozen=True)
class TrainResult:
    """A finished training run."""

    run_dir: Path
    """Its folder: config.json, metrics.csv, averages.csv, checkpoint.pt, ... (docs/outputs.md)."""
    rows: list[dict]
    """One row per episode of metrics.csv."""
    averages: list[dict]
    """averages.csv: the metrics averaged over blocks of episodes."""


def train(config, fleet=None) -> TrainResult:
    """Run train.py as ``config`` (:func:`train_config`) says, in its run folder; ``fleet``: UAV specs to
    fly instead of the paper fleet's first ``n_uavs``."""
    with cli.raising():
        out = training.main(config, fleet)
    return TrainResult(Path(out["run_dir"]), out["rows"], out["averages"])


def export(checkpoint: str | Path, out: str | Path, dtype: str = "float16", overwrite: bool = False) -> Path:
    """export_policy.py: the policy-only model of a run folder or checkpoint, in ``out``; its model.pt."""
    with cli.raising():
        return exporting.main(exporting.Args(Path(checkpoint), Path(out), dtype, overwrite))
