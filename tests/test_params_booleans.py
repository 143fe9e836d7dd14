"""Boolean parameters take only true/false/1/0: 'loiter=maybe' used to be silently True."""

import os
import subprocess

import pytest
from procs import GPP, ROOT

from gpp.params import ParamError
from gpp.problems import make
from gpp.train import make_config


@pytest.mark.parametrize("word", ["maybe", "yes", "on", "2", "", "tru"])
def test_gpp_train_rejects_a_non_boolean_in_one_line(word):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run(
        [*GPP, "train", "maze", f"loiter={word}", "--episodes", "1"],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "'loiter'" in lines[0] and "true or false" in lines[0], r.stderr


@pytest.mark.parametrize(
    ("value", "want"),
    [(True, True), ("true", True), ("1", True), (1, True), ("FALSE", False), (0, False)],
)
def test_booleans_that_are_accepted(value, want):
    assert make("maze", loiter=value).params.loiter is want
    assert make_config({"sweeping": value}).sweeping is want


def test_config_flag_rejects_maybe_too():
    with pytest.raises(ParamError, match="'sweeping' = 'maybe' is not a boolean"):
        make_config({"sweeping": "maybe"})
