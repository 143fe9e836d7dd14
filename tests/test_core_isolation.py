"""The core package stays free of transport and UI code, and the tree is lint-clean."""

import ast
import pathlib
import shutil
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "zenoh",
    "rerun",
    "msgpack",
    "curses",
    "tkinter",
    "socket",
    "asyncio",
    "http",
    "urllib",
    "matplotlib",
    "gymnasium",
}
# Optional adapters in the core that may import one forbidden module, lazily.
ALLOWED = {"gpp/gym_env.py": {"gymnasium"}, "gpp/plots.py": {"matplotlib"}}


def imported_modules(path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module.split(".")[0]


def test_core_imports_no_transport_or_ui_module():
    offenders = []
    for path in sorted((ROOT / "gpp").rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        bad = set(imported_modules(path)) & (FORBIDDEN - ALLOWED.get(rel, set()))
        if bad:
            offenders.append(f"{rel}: {sorted(bad)}")
    assert offenders == []


def test_importing_the_core_loads_no_transport_module():
    code = (
        "import sys, gpp, gpp.problems, gpp.evaluation, gpp.baselines, gpp.cli;"
        "from gpp.problems import make; make('vrp'); make('maze');"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('zenoh', 'rerun')];"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_ruff_is_clean():
    ruff = shutil.which("ruff")
    cmd = [ruff] if ruff else [sys.executable, "-m", "ruff"]
    r = subprocess.run([*cmd, "check", str(ROOT)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
