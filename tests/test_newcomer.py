"""scripts/newcomer.sh, the first-use check of issue 11, in the test suite.

The full script (fresh clone, fresh venv, `pip install .`, every README and docs command)
is run by hand or in CI with `sh scripts/newcomer.sh`; here its fast subset runs against
this working tree (`--here --fast`: no clone, no install) so the suite stays quick, and
the README's commands are checked to be among the script's.
"""

import os
import re
import shutil
import subprocess
import sys

import pytest
from procs import ROOT

SCRIPT = ROOT / "scripts" / "newcomer.sh"


@pytest.mark.skipif(shutil.which("sh") is None, reason="needs a POSIX sh")
def test_newcomer_fast_subset_passes_on_this_tree(tmp_path):
    env = {**os.environ, "PYTHON": sys.executable, "TMPDIR": str(tmp_path)}
    r = subprocess.run(
        ["sh", str(SCRIPT), "--here", "--fast"],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    out = r.stdout + r.stderr
    assert r.returncode == 0, out[-6000:]
    m = re.search(r"all (\d+) checks passed", out)
    assert m and int(m[1]) >= 25, out[-3000:]
    assert list(tmp_path.iterdir()) == [], "the script left its temp dir behind"


def test_newcomer_script_refuses_an_unknown_option():
    r = subprocess.run(["sh", str(SCRIPT), "--fsat"], capture_output=True, text=True)
    assert r.returncode == 2 and "unknown option '--fsat'" in r.stderr


def readme_commands():
    text = (ROOT / "README.md").read_text()
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        for line in block.splitlines():
            line = line.split("#", 1)[0].strip()
            for part in line.split("&&"):
                words = part.split()
                if words[:1] == ["gpp"] and len(words) > 1:
                    yield words


def test_every_readme_gpp_command_is_in_the_newcomer_script():
    script = SCRIPT.read_text()
    commands = list(readme_commands())
    assert len(commands) >= 5
    for words in commands:
        # The subcommand and its first argument (a problem, a flag, an experiment).
        head = " ".join(words[1:3] if len(words) > 2 else words[1:2])
        assert f"gpp {head}" in script, f"README's `{' '.join(words)}` is not checked"


def test_experiment_without_matplotlib_says_so_before_training(tmp_path):
    # matplotlib made unimportable, as after a plain `pip install .` (it is an extra).
    code = (
        "import sys; sys.modules['matplotlib'] = None\n"
        "from cli.main import main\n"
        "sys.exit(main(['experiment', 'sweeping']))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.count("\n") == 1 and "gpp-fleet[plots]" in r.stderr, r.stderr
    assert "--no-plots" in r.stderr
    assert "episodes" not in r.stdout  # refused before the first run started training
    assert not (tmp_path / "runs").exists()


def test_experiment_writes_under_runs_not_docs_results(tmp_path):
    # The bundled sweeping experiment as a user's file (the same code path picks the
    # folder), without its OR-Tools column: that is 30 plans of 1 s whatever --scale says.
    bundled = (ROOT / "gpp" / "experiments" / "sweeping.toml").read_text()
    (tmp_path / "sweeping.toml").write_text(
        bundled.replace("[test]\n", "[test]\nplanner = false\n")
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "cli",
            "experiment",
            "sweeping.toml",
            "--scale",
            "0.01",
            "--no-plots",
        ],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr
    run = os.readlink(tmp_path / "runs" / "latest")
    assert (tmp_path / "runs" / run / "sweeping" / "results.md").is_file()
    assert not (tmp_path / "docs").exists()
    md = (tmp_path / "runs" / run / "sweeping" / "results.md").read_text()
    assert "--out" not in md.split("```")[1]  # the reproducing command is the default one


@pytest.mark.parametrize("where", ["before", "after"])
def test_console_flags_count_before_or_after_the_action(tmp_path, where):
    """`gpp console --run X --connect Y status` used to ignore both flags and talk to the
    default fleet (so `stop` could stop the wrong one)."""
    flags = ["--run", "X", "--connect", "tcp/127.0.0.1:1"]
    argv = [*flags, "status"] if where == "before" else ["status", *flags]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run(
        [sys.executable, "-m", "cli", "console", *argv],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "tcp/127.0.0.1:1)]" in r.stderr, r.stderr
    assert "7447" not in r.stderr
