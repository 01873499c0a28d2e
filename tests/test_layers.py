"""The gates of docs/layers.md in the suite: ruff and the import-linter contracts pass, and the
simulator is imported by production code only inside the functions that start a dry run or a
simulator command (import-linter sees module edges, not where in a module an import is)."""

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PRODUCTION = ["cli.py", "cli_render.py", "gcs", "rig", "flightlog", "controller", "planner", "frames", "timebase"]

# (file, the function whose body imports sim): the dry-run wiring and the CLI's sim commands.
SIM_IMPORTS_ALLOWED = {
    ("gcs/fly.py", "dry_run"),
    ("rig/app.py", "_software_rig"),
    ("cli.py", "sim_vehicle_cmd"),
    ("cli.py", "sim_mocap_cmd"),
}


def _tool(name: str) -> str:
    path = Path(sys.executable).parent / name
    found = str(path) if path.exists() else shutil.which(name)
    if found is None:
        pytest.fail(f"{name} not installed: pip install -e '.[test]'")
    return found


@pytest.mark.parametrize("cmd", [["ruff", "check", "."], ["lint-imports"]], ids=["ruff", "lint-imports"])
def test_gate_passes(cmd):
    r = subprocess.run([_tool(cmd[0]), *cmd[1:]], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]


def _sim_imports(path: Path):
    """(function name or None for module level, line) of every import of sim in a file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []

    def visit(node, func):
        for child in ast.iter_child_nodes(node):
            f = child.name if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)) else func
            if isinstance(child, ast.Import):
                names = [a.name for a in child.names]
            elif isinstance(child, ast.ImportFrom) and child.level == 0:
                names = [child.module or ""]
            else:
                names = []
            if any(n == "sim" or n.startswith("sim.") for n in names):
                found.append((func, child.lineno))
            visit(child, f)

    visit(tree, None)
    return found


def test_sim_is_imported_only_by_the_dry_run_wiring():
    files = []
    for room in PRODUCTION:
        p = ROOT / room
        files += [p] if p.is_file() else sorted(p.rglob("*.py"))
    seen = set()
    for path in files:
        rel = path.relative_to(ROOT).as_posix()
        for func, line in _sim_imports(path):
            assert (rel, func) in SIM_IMPORTS_ALLOWED, f"{rel}:{line} imports sim outside the dry-run wiring"
            seen.add((rel, func))
    assert seen == SIM_IMPORTS_ALLOWED, f"no longer importing sim (drop from the list): {SIM_IMPORTS_ALLOWED - seen}"
