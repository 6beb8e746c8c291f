"""Dependency direction: mjsim never imports torch; learning never imports
mjsim; federation sees only learning's interfaces."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FORBIDDEN = {
    "mjsim": {"torch", "learning", "federation"},
    "learning": {"mjsim", "mujoco", "dm_control", "federation"},
    "federation": {"mjsim", "mujoco", "dm_control"},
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


# ------------------------------------------------------------ the commands in scripts/
SCRIPTS = ROOT / "scripts"
#: Local modules of scripts/ any command may import: the wiring, the CLI helper.
SHARED = {"wiring", "cli"}
#: Besides SHARED, what one command is made of: the experiments engine, bench.py's subcommands.
OWN_PARTS = {"experiments": {"experiment"}, "flower_demo": {"flower_app"},
             "bench": {"bench_common", "bench_physics", "bench_env", "bench_render", "bench_scaling", "bench_learn",
                       "bench_federate", "bench_train", "bench_flower"}}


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
    assert not names & ({"cli"} | OWN_PARTS["bench"])


@pytest.mark.parametrize("command", _commands(), ids=lambda p: p.stem)
def test_a_command_imports_only_the_packages_the_wiring_and_the_cli_helper(command):
    local = imported_roots(command) & _local_modules()
    allowed = SHARED | OWN_PARTS.get(command.stem, set())
    assert local <= allowed, f"{command.name} imports {sorted(local - allowed)} (another command?)"


def test_the_shared_modules_import_no_command():
    commands = {p.stem for p in _commands()}
    shared = [*(SCRIPTS / "wiring").glob("*.py"), *(SCRIPTS / "experiment").glob("*.py"), SCRIPTS / "cli.py",
              *(SCRIPTS / f"{m}.py" for m in OWN_PARTS["bench"])]
    for f in shared:
        bad = imported_roots(f) & commands
        assert not bad, f"{f.relative_to(ROOT)} imports the command(s) {sorted(bad)}"


def test_no_test_edits_sys_path():
    """The commands' modules are found through pytest's ``pythonpath`` setting, as a command finds them."""
    edits = ("sys.path." + "insert", "sys.path." + "append")  # spelt apart, so that this file passes its own check
    for f in sorted((ROOT / "tests").glob("test_*.py")) + [ROOT / "tests" / "conftest.py"]:
        assert not any(e in f.read_text() for e in edits), f.name
