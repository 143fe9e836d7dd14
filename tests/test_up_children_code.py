"""`gpp up` runs its learner, actors and recorder on the launcher's own code.

The README's first command is `pip install . && gpp up` in the checkout: the `gpp` script
imports the installed package, and its children ran `python -m cli`, which puts the
current directory first on their path, so they imported the checkout instead. Two copies
of the code in one fleet: a checkout edited after the install ran new actors under an old
launcher, and numba compiled every kernel twice on a fresh machine (the launcher's cache
in site-packages, the children's in the checkout), which held the learner's loop for
about 9 s on its first batch (2026-12-24, a fresh virtualenv).

Here the launcher starts as the `gpp` script does, from a file outside the working
directory, and the working directory holds another `cli` package that only leaves a mark.
The children must not import it.
"""

import os
import subprocess
import sys

from procs import ROOT, free_port

SHADOW = """import pathlib, sys
pathlib.Path(sys.argv[0]).resolve().parents[1].joinpath("shadow-ran").write_text(" ".join(sys.argv))
sys.exit(3)
"""


def test_children_import_the_launchers_code_not_the_working_directorys(tmp_path):
    work = tmp_path / "work"
    (work / "cli").mkdir(parents=True)
    (work / "cli" / "__init__.py").write_text("")
    (work / "cli" / "__main__.py").write_text(SHADOW)
    script = tmp_path / "bin" / "gpp"
    script.parent.mkdir()
    script.write_text("import sys\nfrom cli.main import main\nsys.exit(main())\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run(
        [sys.executable, str(script), "up", "vrp", "m=2", "--episodes", "64",
         "--port", str(free_port()), "--checkpoint-dir", str(tmp_path / "run"),
         "--no-record", "--no-progress", "--insecure", "--test-episodes", "10"],
        cwd=work, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    log = out.stdout + out.stderr
    assert not (work / "shadow-ran").exists(), (work / "shadow-ran").read_text()
    assert out.returncode == 0, log[-3000:]
    assert "learner finished" in log, log[-3000:]
