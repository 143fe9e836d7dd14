"""`gpp record` against a real fleet (learner, actor, recorder: real processes, real Zenoh on
127.0.0.1), read back with Rerun's own API (rerun.chunk.RrdReader)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from procs import Procs, free_port
from rerun.chunk import RrdReader

PROBLEM = ["vrp", "n=2", "m=2"]
EPISODES = 3000


def record_fleet(tmp: Path, run: str = "rec") -> Path:
    """Run learner + one actor + recorder to completion; returns the run directory."""
    tmp.mkdir(parents=True, exist_ok=True)
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    procs = Procs(tmp)
    try:
        learner = procs.start(
            "learner",
            "learner",
            "--run",
            run,
            "--listen",
            ep,
            "--checkpoint-dir",
            str(tmp / "ck"),
            "--summary",
            str(tmp / "learner.json"),
            "--quiet",
            "--episodes",
            str(EPISODES),
            *PROBLEM,
        )
        rec = procs.start(
            "recorder", "record", "--run", run, "--connect", ep, "--rrd", str(tmp / "run.rrd")
        )
        # One actor, started once the recorder is subscribed: it sees every batch.
        deadline = time.monotonic() + 40
        while "recorder: recording run" not in procs.log("recorder"):
            assert time.monotonic() < deadline and rec.poll() is None, procs.log("recorder")
            time.sleep(0.1)
        actor = procs.start("actor", "actor", "--run", run, "--id", "0", "--connect", ep)
        assert procs.wait(learner, 60) == 0, procs.log("learner")
        assert procs.wait(actor, 30) == 0, procs.log("actor")
        assert procs.wait(rec, 30) == 0, procs.log("recorder")
    finally:
        procs.stop_all()
    return tmp


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    return record_fleet(tmp_path_factory.mktemp("rerun_run"))


def read_rrd(path: Path) -> dict[str, list]:
    """entity path -> list of record batches of the recording store."""
    out: dict[str, list] = {}
    for c in RrdReader(str(path)).stream().to_chunks():
        out.setdefault(str(c.entity_path), []).append(c.to_record_batch())
    return out


def column(batches: list, name: str, index: str | None = None) -> list:
    """All values of column ``name`` (sorted by ``index`` when given)."""
    rows = []
    for rb in batches:
        if name not in rb.schema.names:
            continue
        vals = rb.column(name).to_pylist()
        idx = rb.column(index).cast("int64").to_pylist() if index else range(len(vals))
        rows += [(i, v) for i, v in zip(idx, vals, strict=True) if v is not None]
    if index:
        rows.sort(key=lambda t: t[0])
    return [v for _, v in rows]


def test_recording_matches_the_learner(recorded):
    ents = read_rrd(recorded / "run.rrd")
    for e in (
        "/metrics/episode_length",
        "/metrics/return",
        "/metrics/td_error",
        "/fleet/transitions_per_s",
        "/fleet/version",
        "/fleet/episodes",
        "/fleet/lag/actor0",
        "/fleet/members",
        "/events/fleet",
        "/world/agents",
        "/world/tasks",
        "/world/allocations",
        "/world/paths",
        "/cost/J",
        "/cost/heatmap",
        "/test/lengths",
    ):
        assert e in ents, f"{e} missing; have {sorted(ents)}"
    summary = json.loads((recorded / "learner.json").read_text())
    ck = (
        np.load(sorted((recorded / "ck").glob("*.npz"))[-1], allow_pickle=True)
        if list((recorded / "ck").glob("*.npz"))
        else None
    )

    # Learning curve: the episode lengths the recorder logged, in the order the single actor
    # sent them, start with exactly the episodes the learner applied (the learner stops at
    # its target; the actor's last batches in flight reach the recorder but not the table).
    lengths = [v[0] for v in column(ents["/metrics/episode_length"], "Scalars:scalars", "episode")]
    assert len(lengths) >= summary["episodes"] >= EPISODES
    if ck is not None and "curve.lengths" in ck.files:
        learned = ck["curve.lengths"]
        assert np.array_equal(np.array(lengths[: len(learned)]), learned.astype(float))

    # The learner's stats series: the last published values are the learner's final ones.
    episodes = [v[0] for v in column(ents["/fleet/episodes"], "Scalars:scalars", "wall")]
    version = [v[0] for v in column(ents["/fleet/version"], "Scalars:scalars", "wall")]
    assert episodes[-1] == summary["episodes"] and version[-1] == summary["version"]
    assert episodes == sorted(episodes) and version == sorted(version)

    # The watched episode's world: n agents, m tasks, one cost row per agent.
    pos = column(ents["/world/agents"], "Points2D:positions")
    assert pos and all(len(p) == 2 for p in pos)
    tasks = column(ents["/world/tasks"], "Points2D:positions")
    assert tasks and all(len(t) == 2 for t in tasks)
    assert column(ents["/fleet/members"], "Scalars:scalars")

    # The blueprint is in the file, with the views the docs describe.
    reader = RrdReader(str(recorded / "run.rrd"))
    (bp,) = reader.blueprints()
    names = set()
    for c in reader.stream(store=bp).to_chunks():
        rb = c.to_record_batch()
        if "ViewBlueprint:display_name" in rb.schema.names:
            names.update(x[0] for x in rb.column("ViewBlueprint:display_name").to_pylist() if x)
    assert {
        "watched episode",
        "cost matrix J",
        "learning curve",
        "TD / Bellman error",
        "transitions/s",
        "policy lag per actor",
        "fleet",
    } <= names, names
