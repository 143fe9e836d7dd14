"""The recording stays bounded (issue 10 item 4, issue 11): per-episode series in geometric
buckets, logging intervals that grow with the run, and a size budget after which only
aggregates are recorded, said once.

Pure logic against a plain loop; then a real fleet (learner, actor, recorder on 127.0.0.1)
with a tiny budget, read back with Rerun's own reader.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from test_rerun_recording import read_rrd, record_fleet, rows

from operator_console.series import Buckets, Interval, Segments


def brute_force(values: np.ndarray, raw: int) -> tuple[list, list]:
    """Every (centre, min, mean, max, n) bucket by a plain loop over episodes."""
    kept, buckets, e = [], [], 0
    b = Buckets(raw)
    while e < len(values):
        w = b.width(e)
        if w == 1:
            kept.append((e, values[e]))
            e += 1
            continue
        chunk = values[e : e + w]
        if len(chunk) < w:
            break
        buckets.append((e + w // 2, chunk.min(), chunk.mean(), chunk.max(), w))
        e += w
    return kept, buckets


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_buckets_match_a_plain_loop_whatever_the_batch_sizes(seed):
    rng = np.random.default_rng(seed)
    values = rng.normal(20, 5, 70_000)
    raw = 256
    b = Buckets(raw)
    got_raw, got = [], []
    i = 0
    while i < len(values):
        n = int(rng.choice([1, 3, 64, 1000, 4097]))
        pts = b.add(values[i : i + n])
        got_raw += list(zip(pts.raw_index.tolist(), pts.raw.tolist(), strict=True))
        got += list(
            zip(pts.index.tolist(), pts.lo, pts.mean, pts.hi, pts.count.tolist(), strict=True)
        )
        i += n
    want_raw, want = brute_force(values, raw)
    assert got_raw == want_raw
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        assert g[0] == w[0] and g[4] == w[4]
        assert np.allclose(g[1:4], w[1:4])
    # The partial last bucket comes out on flush, with what it holds.
    tail = b.flush()
    done = sum(w[4] for w in want) + len(want_raw)
    assert int(tail.count.sum()) == len(values) - done


def test_points_grow_with_the_log_of_the_run():
    b = Buckets(2048)
    total = 0
    for _ in range(2000):  # 2,048,000 episodes
        pts = b.add(np.ones(1024))
        total += len(pts.raw) + len(pts.index)
    # 2,048 raw + 1,024 per doubling: 10 doublings to 2M episodes.
    assert total <= 2048 + 1024 * math.ceil(math.log2(2_048_000 / 2048))
    assert b.width(2_000_000) == 1024  # octave [2048 * 512, 2048 * 1024)


def test_interval_points_grow_with_the_log_of_the_elapsed_time():
    def count(seconds: float) -> int:
        it = Interval(0.5, 400.0, t0=0.0)
        return sum(it.due(t) for t in np.arange(0.0, seconds, 0.5))

    hour, day = count(3600), count(86_400)
    assert hour < 400 * (1 + math.log(3600 / 200)) + 10
    assert day < 400 * (1 + math.log(86_400 / 200)) + 10
    assert day < 2 * hour  # 24 times the run, not 24 times the points


def test_segments_keep_the_head_and_the_newest_tails_within_the_budget(tmp_path):
    from gpp.runs import next_segment

    head = tmp_path / "run.rrd"
    seg = Segments(head, 8000, next_segment, keep=4, every_s=0.0)  # shares 4000 and 1000
    head.write_bytes(b"x" * 100)  # its preamble
    seg.started(100)
    assert not seg.check(0.0)
    for size in (1100, 2100):  # steps of 1000, as the recorder's flushes arrive
        head.write_bytes(b"x" * size)
        assert not seg.check(1.0)
    head.write_bytes(b"x" * 3100)
    assert seg.check(2.0)  # the next step would take it past 4000
    on_disk, preamble = [], 300
    for k in range(1, 10):
        new, gone = seg.rotate()
        assert new == tmp_path / f"run.{k}.rrd"
        new.write_bytes(b"p" * preamble)
        seg.started(new.stat().st_size)
        for g in gone:  # what the recorder does once the new file is in use
            g.unlink()
        assert [p.name for p in gone] == ([f"run.{k - 4}.rrd"] if k > 4 else [])
        assert not seg.check(3.0 + k)  # nothing past its preamble yet
        new.write_bytes(b"p" * 600)
        assert not seg.check(3.2 + k)  # 600 + a step of 300 < 1000
        new.write_bytes(b"p" * 900)
        assert seg.check(3.4 + k)
        on_disk.append(sum(f.stat().st_size for f in seg.files()))
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["run.6.rrd", "run.7.rrd", "run.8.rrd", "run.9.rrd", "run.rrd"]
    assert seg.files()[0] == head and seg.removed == 5
    # Each file within its share, so the whole within the budget.
    assert max(on_disk) == 3100 + 4 * 900 <= 8000


def test_a_preamble_larger_than_a_share_does_not_rotate_at_every_check(tmp_path):
    from gpp.runs import next_segment

    head = tmp_path / "run.rrd"
    head.write_bytes(b"x" * 5000)
    seg = Segments(head, 2000, next_segment, keep=2, every_s=0.0)  # shares 1000 and 500
    seg.started(5000)
    assert not seg.check(0.0) and not seg.check(1.0)  # only its preamble: it stays
    head.write_bytes(b"x" * 5001)
    assert seg.check(2.0)  # one step past it: full


def test_segments_count_the_manifest_a_closed_file_grew_by(tmp_path):
    from gpp.runs import next_segment

    head = tmp_path / "run.rrd"
    head.write_bytes(b"x" * 1000)
    seg = Segments(head, 4000, next_segment, keep=2, every_s=0.0)  # shares 2000 and 1000
    seg.started(1000)
    head.write_bytes(b"x" * 1400)
    assert not seg.check(0.0)  # 1400 + a step of 400 < 2000
    head.write_bytes(b"x" * 1600)
    assert seg.check(1.0)  # 1600 + 400 >= 2000
    new, _ = seg.rotate()
    head.write_bytes(b"x" * 1900)  # closed: Rerun wrote its manifest, 300 bytes
    new.write_bytes(b"p" * 100)
    seg.started(100)
    new.write_bytes(b"p" * 400)
    # 400 + a step of 300 < 1000, but with the last file's manifest it would not fit.
    assert seg.check(2.0) and seg.manifest == 300


def test_segments_never_remove_a_file_they_did_not_open(tmp_path):
    from gpp.runs import next_segment

    (tmp_path / "run.rrd").write_bytes(b"x" * 10)
    (tmp_path / "run.1.rrd").write_bytes(b"x" * 10)  # an earlier life of the run
    head = next_segment(tmp_path / "run.rrd")
    assert head.name == "run.2.rrd"
    head.write_bytes(b"x" * 600)
    seg = Segments(head, 1000, next_segment, keep=1, every_s=0.0)
    seg.started(0)
    removed = []
    for _ in range(3):
        assert seg.check(0.0)
        new, gone = seg.rotate()
        removed += gone
        new.write_bytes(b"x" * 700)
        seg.started(100)  # full at 100 + 1000 / 2
    assert {p.name for p in removed} == {"run.3.rrd", "run.4.rrd"}
    assert new.name == "run.5.rrd"


def test_next_segment_goes_past_the_highest_even_after_removals(tmp_path):
    from gpp.runs import next_segment

    assert next_segment(tmp_path / "run.rrd").name == "run.rrd"
    for name in ("run.rrd", "run.5.rrd", "run.7.rrd", "other.9.rrd"):
        (tmp_path / name).write_bytes(b"")
    assert next_segment(tmp_path / "run.rrd").name == "run.8.rrd"
    assert next_segment(tmp_path / "run.5.rrd").name == "run.8.rrd"
    # A name with a dotted number of its own and no family head is its own family.
    assert next_segment(tmp_path / "data.2024.rrd").name == "data.2024.rrd"


def test_a_fleet_over_its_budget_rotates_and_keeps_the_whole_curve(tmp_path):
    """A tiny budget on a real fleet: the first file and the newest segments stay, each a
    valid recording; the removed stretch of the learning curve is in the newest segment."""
    # One segment kept beside the first file: the second rotation already removes one.
    keep = 1
    run = record_fleet(
        tmp_path,
        record_args=("--max-mb", "0.3", "--keep-segments", str(keep)),
        episodes=2_500_000,
    )
    log = (run / "recorder.log").read_text()
    said = [line for line in log.splitlines() if "reached half its 0.3 MB budget" in line]
    assert len(said) == 1, log
    files = sorted(
        run.glob("run*.rrd"),
        key=lambda p: int(p.name.split(".")[1] if p.name.count(".") == 2 else 0),
    )
    assert files[0].name == "run.rrd" and 2 <= len(files) <= 1 + keep, files
    last = int(files[-1].name.split(".")[1])
    assert last > keep, ("too few rotations to remove any", files)  # some removed
    for f in files:
        v = subprocess.run(
            [sys.executable, "-m", "rerun", "rrd", "verify", str(f)],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert v.returncode == 0, (f, v.stdout + v.stderr)
    ents = [read_rrd(f) for f in files]
    head_curve = [
        e for e, _ in rows(ents[0]["/metrics/episode_length"], "Scalars:scalars", "episode")
    ]
    tails = ents[1:]
    # Each segment has the static entities (series styles, the run description).
    for t in tails:
        assert "/run" in t and "/metrics/episode_length/earlier" in t, sorted(t)
    # The removed stretch: from the end of the first file to the first kept segment.
    kept_curve = sorted(
        e
        for t in tails
        for e, _ in rows(t.get("/metrics/episode_length", []), "Scalars:scalars", "episode")
    )
    earlier = sorted(
        e
        for e, _ in rows(tails[-1]["/metrics/episode_length/earlier"], "Scalars:scalars", "episode")
    )
    assert earlier, "the newest segment carries no removed stretch"
    # (The first file may have rotated before any curve reached it: then the removed
    # stretch starts at the first episode.)
    assert all(e <= min(earlier) for e in head_curve) and max(earlier) < min(kept_curve)
    # The end of the run is in the newest segment, not rotated away after it.
    assert "learner finished" in " ".join(
        t[0] for _, t in rows(tails[-1]["/events/fleet"], "TextLog:text", "episode")
    )
    # The whole curve without holes wider than the coarse buckets at that point.
    whole = sorted(set(head_curve) | set(earlier) | set(kept_curve))
    for a, b in zip(whole, whole[1:], strict=False):
        assert b - a <= 2 * Buckets(128).width(b), (a, b)
    learner = json.loads((run / "learner.json").read_text())
    assert min(whole) < 64 and max(whole) > 0.9 * learner["episodes"]
    # Detail goes on in the newest segments (before rotation it stopped at the budget).
    late = [
        e
        for t in tails
        for e, _ in rows(t.get("/test/mean_length/learned", []), "Scalars:scalars", "episode")
    ]
    assert late and min(late) >= max(head_curve, default=0) - 1, late
    assert "old segments removed to keep the budget" in log


def test_the_removed_stretch_keeps_the_first_episodes_one_by_one():
    """When the first file rotates before any curve reached it (its preamble alone filled
    its share: seen under load), the removed stretch starts at episode 0. Its coarse curve
    must then hold the first EARLIER_RAW episodes too: without them the files held the
    curve from episode 129 on (the fleet test below, in one CI run and here under load)."""
    import rerun as rr
    import zenoh

    from operator_console.recorder import EARLIER_RAW, Recorder, Sink

    rr.init("gpp-earlier", spawn=False)
    rr.memory_recording()
    rec = Recorder("earlier", zenoh.Config(), Sink(), quiet=True)
    lengths = np.arange(1000, dtype=np.float64)
    rec.add_episodes(lengths, -lengths)
    for name in ("episode_length", "return"):
        idx, mean = np.concatenate(rec.earlier[name], axis=1)
        first = np.sort(idx[idx < EARLIER_RAW]).astype(np.int64)
        assert first.tolist() == list(range(EARLIER_RAW)), name
        sign = 1.0 if name == "episode_length" else -1.0
        np.testing.assert_array_equal(mean[idx < EARLIER_RAW], sign * idx[idx < EARLIER_RAW])
        assert idx.max() > EARLIER_RAW  # and the buckets after them
