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
EPISODES = 100_000  # several seconds of learning; past 2,048 raw episodes into buckets of 2..64


def record_fleet(
    tmp: Path, run: str = "rec", problem: list[str] | None = None, episodes: int = EPISODES,
    record_args: tuple[str, ...] = (), learner_timeout: float = 120.0,
) -> Path:  # fmt: skip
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
            "--stats-ms",
            "100",  # a few seconds of run: enough stats to span it
            "--episodes",
            str(episodes),
            *(problem or PROBLEM),
        )
        rec = procs.start(
            "recorder", "record", "--run", run, "--connect", ep, "--rrd", str(tmp / "run.rrd"),
            *record_args,
        )  # fmt: skip
        # One actor, started once the recorder is subscribed: it sees every batch.
        deadline = time.monotonic() + 40
        while "recorder: recording run" not in procs.log("recorder"):
            assert time.monotonic() < deadline and rec.poll() is None, procs.log("recorder")
            time.sleep(0.1)
        # Its stats (and so its policy lag) from the first 0.1 s: on an idle machine the
        # whole run lasts about a second, and the default 0.5 s put the first lag mid-run.
        actor = procs.start(
            "actor", "actor", "--run", run, "--id", "0", "--connect", ep, "--stats-ms", "100"
        )
        assert procs.wait(learner, learner_timeout) == 0, procs.log("learner")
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


def rows(batches: list, name: str, *index: str) -> list[tuple]:
    """(index values..., value) for every row that has ``name`` and all ``index`` columns."""
    out = []
    for rb in batches:
        if name not in rb.schema.names or any(i not in rb.schema.names for i in index):
            continue
        cols = [rb.column(i).cast("int64").to_pylist() for i in index]
        for k, v in enumerate(rb.column(name).to_pylist()):
            if v is not None:
                out.append((*(c[k] for c in cols), v))
    return sorted(out, key=lambda t: t[: len(index)])


def test_recording_matches_the_learner(recorded):
    from operator_console.series import Buckets

    ents = read_rrd(recorded / "run.rrd")
    for e in (
        "/metrics/episode_length",
        "/metrics/episode_length/min",
        "/metrics/episode_length/max",
        "/metrics/return",
        "/metrics/td_error",
        "/fleet/transitions_per_s",
        "/fleet/version",
        "/fleet/episodes",
        "/fleet/lag/actor0",
        "/fleet/lag/warning",
        "/fleet/members",
        "/events/fleet",
        "/world/agents",
        "/world/tasks",
        "/world/allocations",
        "/world/paths",
        "/cost/J",
        "/cost/levels",
        "/cost/colours",
        "/cost/labels",
        "/cost/legend",
        "/test/lengths",
        "/test/mean_length/learned",
        "/test/mean_length/greedy",
    ):
        assert e in ents, f"{e} missing; have {sorted(ents)}"
    summary = json.loads((recorded / "learner.json").read_text())
    ck = np.load(recorded / "ck" / "checkpoint.npz", allow_pickle=True)
    learned = ck["curve.lengths"].astype(float)  # every applied episode, in applied order
    assert len(learned) == summary["episodes"] >= EPISODES

    # Learning curve: every episode of the first 2,048 as the single actor sent them, then
    # geometric buckets whose mean, min and max are those of the same learned episodes.
    # A recorder that fell behind drops batches (counted, at the episode it noticed): the
    # curve is exact up to there.
    drops = [e for e, _ in rows(ents.get("/recorder/dropped_batches", []), "Scalars:scalars",
                                "episode")]  # fmt: skip
    exact = min(drops, default=len(learned))
    assert exact > 16384, f"the recorder dropped batches from episode {exact}"
    curve = rows(ents["/metrics/episode_length"], "Scalars:scalars", "episode")
    raw = [v[0] for e, v in curve if e < 2048]
    assert raw == list(learned[:2048])
    b = Buckets(2048)
    buckets = b.add(learned[:exact])  # complete buckets only: all before the first drop
    lo = dict(rows(ents["/metrics/episode_length/min"], "Scalars:scalars", "episode"))
    hi = dict(rows(ents["/metrics/episode_length/max"], "Scalars:scalars", "episode"))
    means = {e: v[0] for e, v in curve if e >= 2048}
    assert len(buckets.index) >= 1000 and set(buckets.index) <= set(means)
    for e, mn, mean, mx, n in zip(
        buckets.index, buckets.lo, buckets.mean, buckets.hi, buckets.count, strict=True
    ):
        start = e - n // 2
        assert n == b.width(start) and np.isclose(mean, learned[start : start + n].mean())
        assert np.isclose(means[e], mean)
        assert lo[e][0] == mn and hi[e][0] == mx
    widths = {int(n) for n in buckets.count}
    assert {2, 4, 8} <= widths, widths
    # Far fewer points than episodes: 2,048 + 1,024 per doubling.
    assert len(curve) < 2048 + 1024 * 7 < summary["episodes"]

    # The learner's stats series: the last published values are the learner's final ones.
    episodes = [v[0] for _, v in rows(ents["/fleet/episodes"], "Scalars:scalars", "episode")]
    version = [v[0] for _, v in rows(ents["/fleet/version"], "Scalars:scalars", "episode")]
    assert episodes[-1] == summary["episodes"] and version[-1] == summary["version"]
    assert episodes == sorted(episodes) and version == sorted(version)

    # The watched episode's world: n agents, m tasks, one cost row per agent.
    pos = column(ents["/world/agents"], "Points2D:positions")
    assert pos and all(len(p) == 2 for p in pos)
    tasks = column(ents["/world/tasks"], "Points2D:positions")
    assert tasks and all(len(t) == 2 for t in tasks)
    assert column(ents["/fleet/members"], "Scalars:scalars")

    # The blueprint is in the file, with the views the docs describe, on "episode".
    reader = RrdReader(str(recorded / "run.rrd"))
    (bp,) = reader.blueprints()
    names, timelines = set(), set()
    for c in reader.stream(store=bp).to_chunks():
        rb = c.to_record_batch()
        if "ViewBlueprint:display_name" in rb.schema.names:
            names.update(x[0] for x in rb.column("ViewBlueprint:display_name").to_pylist() if x)
        for col in rb.schema.names:
            if col.endswith(":timeline") and "TimePanel" in col:
                timelines.update(x[0] for x in rb.column(col).to_pylist() if x)
    assert {
        "watched episode",
        "cost matrix J",
        "J legend",
        "learning curve",
        "TD / Bellman error",
        "transitions/s",
        "policy lag per actor",
        "policy test",
        "fleet",
    } <= names, names
    assert timelines == {"episode"}, timelines
    # The learner's gap is against its test_baseline, and the line says which (vrp: greedy).
    assert "vs baseline" in names, names
    line = [n for v in column(ents["/test/gap_to_greedy"], "SeriesLines:names") for n in v]
    assert line and line[-1] == "gap to greedy", line


def test_everything_is_on_the_episode_timeline_across_the_whole_run(recorded):
    """Curves, policy tests and fleet figures span the run's episodes (not a few hundred
    milliseconds of wall time), and every logged entity carries the episode timeline."""
    ents = read_rrd(recorded / "run.rrd")
    total = json.loads((recorded / "learner.json").read_text())["episodes"]
    for e in ents:
        for rb in ents[e]:
            if rb.num_rows and any(n in rb.schema.names for n in ("wall", "learner_step")):
                assert "episode" in rb.schema.names, (e, rb.schema.names)
    for e, lo_share in (
        ("/metrics/episode_length", 0.0),
        ("/metrics/return", 0.0),
        ("/fleet/transitions_per_s", 0.5),
        ("/fleet/episodes", 0.5),
        ("/fleet/lag/actor0", 0.5),
        ("/fleet/lag/warning", 0.5),
        ("/test/mean_length/learned", 0.5),
        ("/cost/J", 0.5),
    ):
        idx = [t[0] for t in rows(ents[e], "rerun.controls.RowId", "episode")]
        assert idx, e
        # From the start of the run (or its first half) to its end.
        assert min(idx) <= lo_share * total and max(idx) >= 0.9 * total, (e, min(idx), max(idx))


def test_cost_matrix_is_shown_per_decision_with_a_legend(recorded):
    """J at each decision of the watched episodes: per-step values that change within an
    episode, levels that are the problem's own J map of the raw costs, never only 'done'
    (the old heatmap ended as one solid colour), and a legend for every level."""
    from gpp.train import make_problem

    ents = read_rrd(recorded / "run.rrd")
    steps = rows(ents["/cost/levels"], "SegmentationImage:buffer", "episode_step", "episode")
    raw = dict(rows(ents["/cost/J"], "Tensor:data", "episode_step"))
    assert len(steps) >= 4, steps
    assert len({s for s, _, _ in steps}) == len(steps)  # one frame per step
    assert len({e for _, e, _ in steps}) == len(steps)  # each at its own episode index
    levels = {s: np.array(v, dtype=np.uint8).reshape(2, 2) for s, _, v in steps}
    assert len({lv.tobytes() for lv in levels.values()}) >= 2  # J changes during the run
    ((ctx,),) = column(ents["/cost"], "AnnotationContext:context")
    c = len(ctx)  # the legend's classes: level 0 (done) and c - 1 cost bins
    ((run,),) = column(ents["/run"], "TextDocument:text")
    config = json.loads(run.split(": ", 1)[1])
    assert make_problem(config["problem"], config["overrides"]).params.c == c
    for s, lv in levels.items():
        assert (lv > 0).any(), f"step {s}: every task done (a solid frame)"
        assert lv.max() < c
        cost = np.array(raw[s][0]["buffer"], dtype=np.float64).reshape(2, 2)
        assert np.array_equal(np.isnan(cost), lv == 0), (s, cost, lv)  # done <-> no cost
    ids = sorted(x["class_id"] for x in ctx)
    assert ids == list(range(c)), ids
    assert all(x["class_description"]["info"]["label"] for x in ctx)
    ((legend,),) = column(ents["/cost/legend"], "TextDocument:text")
    assert all(f"level {k}" in legend for k in range(c)), legend
    labels = column(ents["/cost/labels"], "Points2D:labels")
    assert all(len(lab) == 4 for lab in labels)


def test_lag_warning_line_and_text(tmp_path):
    """The recorder draws the launcher's lag threshold as a line and logs a WARN when an
    actor's lag passes it (then again only when it doubles). Driven with learner stats
    directly into a real recording, read back with Rerun."""
    import rerun as rr

    from fleet.launcher import LagWatch
    from fleet_wire.protocol import Stats
    from operator_console import recorder as R

    assert R.LAG_WARN == LagWatch().floor
    rrd = tmp_path / "lag.rrd"
    rr.init("lag-test", recording_id="lag-test", spawn=False)
    rr.save(str(rrd))
    rec = R.Recorder("lag", None, R.Sink(rrd=rrd))
    lags = [10, 60, 120, 200, 250, 300, 390, 450, 500]
    for i, lag in enumerate(lags):
        st = Stats(
            role="learner", ident="learner", seq=i,
            values={"episodes": 1000 * (i + 1), "version": 10 * (i + 1),
                    "actors": {"0": {"lag": lag}, "1": {"lag": 5}}},
        )  # fmt: skip
        rec.log_learner_stats(st, now=rec.stats_timer.t0 + 1000.0 * (i + 1))  # always due
    R._flush_and_close()
    ents = read_rrd(rrd)
    texts = rows(ents["/events/fleet"], "TextLog:text", "episode")
    warnings = [(e, t[0]) for e, t in texts if "policy lag" in t[0]]
    levels = rows(ents["/events/fleet"], "TextLog:level", "episode")
    assert [e for e, _ in warnings] == [4000, 8000], warnings  # 200 > 128, then 450 > 400
    assert "actor 0" in warnings[0][1] and "200" in warnings[0][1]
    assert [v[0] for e, v in levels if e in (4000, 8000)] == ["WARN", "WARN"]
    line = rows(ents["/fleet/lag/warning"], "Scalars:scalars", "episode")
    assert [v[0] for _, v in line] == [128.0] * len(lags)
    actor0 = rows(ents["/fleet/lag/actor0"], "Scalars:scalars", "episode")
    assert [v[0] for _, v in actor0] == [float(x) for x in lags]


def test_a_recorder_whose_learner_was_killed_ends_and_keeps_its_file(tmp_path):
    """A learner SIGKILLed (no final stats sent): the recorder used to record forever; it
    ends ``--learner-gone-s`` after the learner's liveliness token went, saying why, exit
    0, with a file Rerun reads."""
    import os
    import signal

    port, run = free_port(), "gone"
    ep = f"tcp/127.0.0.1:{port}"
    procs = Procs(tmp_path)
    try:
        learner = procs.start(
            "learner", "learner", "--run", run, "--listen", ep, "--no-checkpoint",
            "--quiet", "--episodes", "100000000", *PROBLEM,
        )  # fmt: skip
        rec = procs.start(
            "recorder", "record", "--run", run, "--connect", ep,
            "--rrd", str(tmp_path / "run.rrd"), "--learner-gone-s", "2",
        )  # fmt: skip
        deadline = time.monotonic() + 40
        while "recorder: recording run" not in procs.log("recorder"):
            assert time.monotonic() < deadline and rec.poll() is None, procs.log("recorder")
            time.sleep(0.1)
        time.sleep(1.0)
        os.kill(learner.pid, signal.SIGKILL)
        t0 = time.monotonic()
        assert procs.wait(rec, 30) == 0, procs.log("recorder")
        took = time.monotonic() - t0
    finally:
        procs.stop_all()
    log = procs.log("recorder")
    assert "the learner left" in log and "the recording ends here" in log, log
    assert 2.0 <= took < 20.0, (took, log)
    assert read_rrd(tmp_path / "run.rrd"), "the file has no recording in it"


def test_learner_gone_s_out_of_range_is_one_line_and_exit_2(tmp_path):
    procs = Procs(tmp_path)
    try:
        p = procs.start("recorder", "record", "--run", "x", "--learner-gone-s", "0")
        assert procs.wait(p, 30) == 2
    finally:
        procs.stop_all()
    log = procs.log("recorder")
    assert "learner-gone-s" in log and "Traceback" not in log and log.count("\n") == 1, log
