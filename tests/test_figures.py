"""Results figures a person can read at a glance (issue 11), redrawn from the committed
results.json files without training: one panel per problem size, the baselines as
horizontal lines in the learning curve's unit, no colour repeated within a panel, and a
log episode axis where the runs of a panel differ in length."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from gpp import figures, plots

ROOT = Path(__file__).resolve().parents[1]
TABLE = ROOT / "docs" / "results" / "table_4_5"


def test_table_4_5_has_a_panel_per_task_count_with_its_baselines():
    data = json.loads((TABLE / "results.json").read_text())
    runs = figures.runs_from_json(data)
    assert len(runs) == len(data["runs"]) == 13
    panels = figures.panels(runs, "length")
    assert [p.title for p in panels] == [f"vrp n=2 m={m}" for m in (1, 2, 3, 4)]
    for m, p in zip((1, 2, 3, 4), panels, strict=True):
        assert all(f"m={m}" in label for label in p.curves)
        kinds = {k for _, _, k in p.refs}
        assert {"greedy", "optimal"} <= kinds, p.refs
        assert plots.needs_log_x(p.curves)  # 30k-episode Q runs beside 0.5-2M SMDP-Q runs
    # The reference levels are the baselines' mean primitive steps on completed episodes,
    # the learning curve's unit (the results table gives the normalised length instead).
    b = next(b for b in data["baselines"] if b["problem"] == ["vrp", {"m": 2, "n": 2}])
    steps = np.array(b["greedy"]["steps"], float)[np.array(b["greedy"]["completed"], bool)]
    assert ("greedy (smdp view)", pytest.approx(steps.mean()), "greedy") in [
        (lab, pytest.approx(v), k) for lab, v, k in panels[1].refs
    ]


def test_colours_never_repeat_within_a_panel():
    for n in (1, 7, 10, 13, 20, 27):
        cols = [tuple(np.round(c, 6)) for c in plots.palette(n)]
        assert len(set(cols)) == n


def test_replot_redraws_the_figures_from_results_json(tmp_path):
    out = tmp_path / "table_4_5"
    out.mkdir()
    shutil.copy(TABLE / "results.json", out / "results.json")
    paths = figures.replot(out)
    assert [p.name for p in paths] == ["learning_curves.png", "utility.png"]
    from PIL import Image

    for p in paths:
        img = np.asarray(Image.open(p).convert("RGB"))
        assert img.shape[0] > 600 and img.shape[1] > 1000  # a 2 x 2 grid of panels
        assert len(np.unique(img.reshape(-1, 3)[::5], axis=0)) > 50


def test_replot_without_results_is_one_line(tmp_path, capsys):
    assert figures.main([str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no results.json" in err[0]
