"""Dependency direction: mjsim never imports torch; learning never imports
mjsim; federation sees only learning's interfaces; skyfed (the commands, their
wiring, the experiments engine, the API) sits above all three, and nothing
below it imports it."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FORBIDDEN = {
    "mjsim": {"torch", "learning", "federation", "skyfed"},
    "learning": {"mjsim", "mujoco", "dm_control", "federation", "skyfed"},
    "federation": {"mjsim", "mujoco", "dm_control", "skyfed"},
    "skyfed": set(),
}


def imported_roots(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    roots = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            roots.add(node.module.split(".")[0])
    return roots


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_imports_respect_the_layering(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"no python files under {package}/"
    for f in files:
        bad = imported_roots(f) & FORBIDDEN[package]
        assert not bad, f"{f.relative_to(ROOT)} imports {sorted(bad)}"


def imported_modules(path: Path) -> set[str]:
    """Every module ``path`` imports, dotted in full (``from a.b import c`` counts ``a.b``)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module)
            if node.module == "skyfed":
                out |= {f"skyfed.{a.name}" for a in node.names}
    return out


def test_skyfeds_layers_point_down():
    """wiring, then the API over it, then the experiments engine, then the commands: skyfed.wiring sees
    none of the others, the API neither the engine nor a command, the engine no command."""
    above = {"wiring": ("skyfed.experiment", "skyfed.commands", "skyfed.api"),
             "api.py": ("skyfed.experiment", "skyfed.commands"),
             "experiment": ("skyfed.commands",)}
    for sub, banned in above.items():
        where = ROOT / "skyfed" / sub
        for f in sorted(where.rglob("*.py") if where.is_dir() else [where]):
            bad = {m for m in imported_modules(f) if m.startswith(banned)}
            assert not bad, f"{f.relative_to(ROOT)} imports {sorted(bad)}"


def test_the_engine_and_the_flower_app_train_export_and_build_agents_through_the_api():
    """One API for the commands, the engine and the Flower app: the engine trains and exports through
    skyfed.api, the app's nodes build their agents through it, and neither reaches past it for those."""
    engine = imported_modules(ROOT / "skyfed" / "experiment" / "running.py")
    assert "skyfed.api" in engine and not engine & {"skyfed.wiring.training", "skyfed.wiring.export"}
    nodes = imported_modules(ROOT / "scripts" / "flower_app" / "skyfed_nodes.py")
    assert "skyfed.api" in nodes and "skyfed.wiring.policies" not in nodes


def test_commands_import_no_other_command():
    commands = ROOT / "skyfed" / "commands"
    names = {p.stem for p in commands.glob("*.py")} - {"__init__"}
    for f in sorted(commands.glob("*.py")):
        others = {f"skyfed.commands.{n}" for n in names - {f.stem}}
        bad = imported_modules(f) & others
        assert not bad, f"{f.relative_to(ROOT)} imports {sorted(bad)}"


# ------------------------------------------------------------ the commands in scripts/
SCRIPTS = ROOT / "scripts"
#: What one script is made of besides skyfed: bench.py's subcommands.
OWN_PARTS = {"bench": {"bench_common", "bench_physics", "bench_env", "bench_render", "bench_scaling", "bench_learn",
                       "bench_federate", "bench_train", "bench_flower"}}
#: The scripts a user runs that are no ``skyfed`` command: the benchmarks (bench_tree.py times any version
#: of the code, so it imports nothing of this one's layout).
NOT_COMMANDS = {"bench", "bench_tree"}


def _local_modules() -> set[str]:
    """Modules and folders of modules in scripts/ (a folder without ``__init__.py`` imports too)."""
    return {p.stem for p in SCRIPTS.glob("*.py")} | {p.name for p in SCRIPTS.iterdir()
                                                     if p.is_dir() and any(p.glob("*.py"))}


def _commands() -> list[Path]:
    """The scripts a user runs (bench.py's parts run alone too, but are bench.py's)."""
    return sorted(p for p in SCRIPTS.glob("*.py")
                  if 'if __name__ == "__main__"' in p.read_text() and p.stem not in OWN_PARTS["bench"])


def test_the_commands_are_found():
    names = {p.stem for p in _commands()}
    assert {"train", "evaluate", "export_policy", "plot_curves", "pretrain_skills", "render_rollout",
            "experiments", "bench"} <= names
    assert not names & OWN_PARTS["bench"]


@pytest.mark.parametrize("command", _commands(), ids=lambda p: p.stem)
def test_a_script_imports_only_skyfed_and_its_own_parts(command):
    local = imported_roots(command) & _local_modules()
    allowed = OWN_PARTS.get(command.stem, set())
    assert local <= allowed, f"{command.name} imports {sorted(local - allowed)} (another command?)"


def test_every_script_but_the_benchmarks_is_a_skyfed_command():
    """A command's logic lives in its module of skyfed.commands, so that the check below holds every script
    a user runs (flower_demo.py's included) to a thin wrapper."""
    from skyfed.commands import COMMANDS

    unregistered = {p.stem for p in _commands()} - NOT_COMMANDS - set(COMMANDS)
    assert not unregistered, f"scripts that are no skyfed command: {sorted(unregistered)}"


def test_every_skyfed_command_has_its_script():
    """``python scripts/NAME.py`` and ``skyfed NAME`` are the same command: a thin script each."""
    from skyfed.commands import COMMANDS

    for name in COMMANDS:
        script = SCRIPTS / f"{name}.py"
        assert script.is_file(), f"skyfed {name} has no {script.relative_to(ROOT)}"
        assert f'run_command("{name}")' in script.read_text(), script.name
        code = [line for line in script.read_text().split('"""')[-1].splitlines() if line.strip()]
        assert len(code) <= 3, f"{script.name} is more than a wrapper: {code}"


def test_skyfed_imports_no_script():
    scripts = _local_modules()
    for f in sorted((ROOT / "skyfed").rglob("*.py")):
        bad = imported_roots(f) & scripts
        assert not bad, f"{f.relative_to(ROOT)} imports the script module(s) {sorted(bad)}"


def test_no_test_edits_sys_path():
    """The commands' modules are found through pytest's ``pythonpath`` setting, as a command finds them."""
    edits = ("sys.path." + "insert", "sys.path." + "append")  # spelt apart, so that this file passes its own check
    for f in sorted((ROOT / "tests").glob("test_*.py")) + [ROOT / "tests" / "conftest.py"]:
        assert not any(e in f.read_text() for e in edits), f.name
