"""Record a live run to Rerun: a Zenoh observer that never slows the fleet down.

``Recorder`` is a Zenoh client whose subscriptions never block Zenoh (inbox.py): an
observer must never back-pressure the router, and through it the actors and the learner.
Batches arrive in a ring channel; the loop does each one's accounting (the learning
curve, TD error) at every turn, and while the loop is busy logging (a flush, a policy
test) a thread of the inbox's takes over. The rest (stats, snapshots, operator input,
liveliness) goes by callbacks into bounded queues for the loop, which does all the
logging.
Drops are counted and logged: batches from their sequence numbers
(recorder/dropped_batches, at the episode where the gap was seen), the rest by
subscription (recorder/dropped/<name>).

Everything is on the "episode" timeline (finished episodes: the recorder's count for what
it makes, the learner's for its stats) and on "wall"; learner stats also on
"learner_step" (policy version) and the watched episode on "episode_step". What it logs:

  metrics/episode_length, metrics/return  the learning curve and utility: every episode of
                        the first 2,048, then the mean per bucket, with .../min and .../max
  metrics/td_error      mean |TD error| under the newest snapshot, per logging interval
  fleet/transitions_per_s, fleet/version, fleet/episodes, fleet/lag/<actor>,
  fleet/lag/warning, fleet/live_actors, fleet/rejected, test/gap_to_greedy  learner stats
                                          (the gap to its test_baseline, named on the line)
  fleet/members         liveliness count; events/fleet joins, leaves, lag warnings (TextLog)
  human/value, events/human   every human/** sample (scalar of 'value' + TextLog)
  events/control        every control/** sample (TextLog)
  test/lengths, test/mean_length/<policy>  policy test of the newest snapshot vs greedy
                        (and optimal for the problems with value iteration)
  world/..., cost/...   a watched episode replayed with the newest greedy policy, one
                        decision per frame, paced over the time until the next one
  maze/...              value function and greedy policy of a grid world

Bounded whatever the run length (series.py): per-episode series in geometric buckets,
stats, TD error, policy tests and watched episodes at intervals that grow with the run;
and a disk budget (``max_bytes``, default 64 MB) kept by rotation (series.Segments): the
first file holds the run's start up to half the budget and stays; then the recording goes
on in segments run.N.rrd of an eighth each, and the oldest beyond the four newest is
removed. Each segment starts with the static entities and, under metrics/<series>/earlier,
the learning curve of the stretch already removed (coarser buckets, so it stays small),
so the files on disk together always show the whole curve; the layout is in the first.
"""

from __future__ import annotations

import copy
import dataclasses
import datetime
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
import zenoh

from fleet_wire.protocol import (
    ACTOR_ID_LIMIT,
    Feedback,
    Keys,
    PairFeedback,
    Stats,
    WireError,
    decode_control,
    decode_human,
    decode_snapshot,
    decode_stats,
    decode_transitions,
)
from fleet_wire.signals import StopFlag
from fleet_wire.snapshots import SnapshotAssembler
from fleet_wire.zsession import undeclare_all
from gpp.learning.metrics import td_errors
from gpp.transitions import Transitions
from operator_console import rerun_world as rw
from operator_console.inbox import Inbox
from operator_console.series import Buckets, Interval, Segments

APP_ID = "gpp-fleet"
# (first interval s, intervals per elapsed time): a watched episode every 2 s at first,
# then every elapsed/30; about 30 (1 + ln(T / 60 s)) replays in a run of T seconds.
WATCH_EVERY = (2.0, 30.0)
TEST_EVERY = (5.0, 20.0)  # policy test of the newest snapshot
STATS_EVERY = (0.2, 200.0)  # the learner's figures (it sends 2 a second)
ACTOR_STATS_EVERY = (5.0, 50.0)  # each actor's dozen counters: diagnostics, seldom
TD_EVERY = (0.5, 400.0)
# Every chunk in an .rrd costs about 1.2 KB of header beside its rows (33 B a scalar row),
# and the file sink keeps each chunk's metadata in memory until the file is closed. Rerun's
# batcher cuts a chunk per entity every 200 ms; the recorder flushes by itself instead, every
# 2 s at first, then every elapsed/20, at most once a minute, so chunks hold many rows.
FLUSH_EVERY = (2.0, 20.0, 60.0)
RAW_EPISODES = 2048  # every episode of these is kept, then buckets (series.Buckets)
# The removed stretch of the learning curve, logged again at the start of every segment:
# buckets with fixed edges of 64 episodes per octave (Buckets(128)), so every segment
# carries the same points for the same episodes, whichever segments a reader opens, and a
# run of 1e12 episodes costs about 1,900 points per series.
EARLIER_RAW = 128
MAX_MB = 64.0
KEEP_SEGMENTS = 4  # tail segments on disk beside the first file (gpp record --keep-segments)
# A learner gone this long without its final stats reaching the recorder has ended (a
# learner `gpp up` restarts after a crash is back within a few seconds of back-off).
LEARNER_GONE_S = 30.0
WATCH_MAX_DECISIONS = 300  # long (MDP-view) episodes are cut short in the view
WATCH_SEED = 4242
# What the recorder holds while it is behind is its memory: batches (a ring, oldest dropped
# and counted) and policy deltas (a queue: a lost delta costs a full-table resync). When
# the loop itself drained the batches, with 4,096 and 256 its RSS grew 412 -> 616 MB in
# 20 s of vrp; with 512 and 256, 441 -> 615 MB in 180 s; with 64 and 16, 435 -> 467 MB in
# 120 s (2026-12-15, load 13-20). The inbox's thread now handles each batch as it comes,
# so the ring fills only while the whole process is starved of CPU.
TRANSITIONS_RING = 256
POLICY_QUEUE = 32
# The launcher's LagWatch floor (fleet/launcher.py): above it a fleet no longer keeps up.
# The recorder cannot import the launcher (roles meet only on fleet_wire); a test keeps
# the two equal.
LAG_WARN = 128


@dataclass
class Sink:
    """Where the recording goes. ``rrd`` is always written when given; ``viewer`` adds one
    of: 'spawn' (a local viewer), 'web' (web viewer served on 127.0.0.1) or 'connect'
    (a running viewer at ``url``)."""

    rrd: Path | None = None
    viewer: str = "none"
    url: str | None = None
    web_port: int = 9090
    grpc_port: int = 9876


def web_url(web_port: int, grpc_port: int, host: str = "127.0.0.1") -> str:
    """The web viewer's address with the recording's gRPC proxy filled in."""
    return f"http://{host}:{web_port}/?url=rerun%2Bhttp%3A%2F%2F{host}%3A{grpc_port}%2Fproxy"


def _series(origin: str, name: str) -> rrb.TimeSeriesView:
    """A time series over the whole run: without a view range the viewer shows a window of
    about a thousand episodes around the time cursor."""
    whole = rrb.TimeRange(
        start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite()
    )
    return rrb.TimeSeriesView(
        origin=origin, name=name, axis_x=rrb.archetypes.TimeAxis(view_range=whole)
    )


def blueprint(world_kind: str | None = "plane") -> rrb.Blueprint:
    """The fixed layout on the "episode" timeline: the watched episode and J on the left,
    the curves in the middle, lag, policy tests and logs on the right. ``world_kind`` is
    the problem's ``capabilities(name).world``: "grid" (cells, values and greedy policy),
    "plane" (agents and tasks, cost matrix J) or None (no world: the watched episode's
    length instead)."""
    if world_kind == "grid":
        left = rrb.Vertical(
            rrb.Spatial2DView(origin="maze", name="grid: values and greedy policy"),
            _series("watch/length", "watched episode length"),
            row_shares=[3, 2],
        )
    elif world_kind == "plane":
        left = rrb.Vertical(
            rrb.Spatial2DView(origin="world", name="watched episode"),
            rrb.Spatial2DView(
                origin="cost",
                contents=["+ $origin/**", "- $origin/levels"],  # drawn as cost/colours
                name="cost matrix J",
            ),
            rrb.TextDocumentView(origin="cost/legend", name="J legend"),
            row_shares=[5, 3, 2],
        )
    else:
        left = rrb.Vertical(
            _series("watch/length", "watched episode length"),
            rrb.BarChartView(origin="test/lengths", name="policy test (bars)"),
        )
    return rrb.Blueprint(
        rrb.Horizontal(
            left,
            rrb.Vertical(
                _series("metrics/episode_length", "learning curve"),
                _series("metrics/return", "utility (return)"),
                _series("metrics/td_error", "TD / Bellman error"),
                _series("fleet/transitions_per_s", "transitions/s"),
            ),
            rrb.Vertical(
                _series("fleet/lag", "policy lag per actor"),
                _series("test/mean_length", "policy test"),
                rrb.Tabs(
                    rrb.TextLogView(origin="events/fleet", name="fleet"),
                    _series("fleet/version", "policy version"),
                    _series("test/gap_to_greedy", "vs baseline"),
                    rrb.BarChartView(origin="test/lengths", name="policy test (bars)"),
                    _series("human", "human reward"),
                    rrb.TextLogView(origin="events/human", name="human"),
                    rrb.TextLogView(origin="events/control", name="control"),
                ),
                row_shares=[2, 2, 3],
            ),
            column_shares=[3, 3, 3],
        ),
        # The whole run on one axis: every entity carries "episode" (wall time squeezed
        # each watched episode into a few milliseconds and showed only its last frame).
        rrb.TimePanel(timeline="episode", play_state="following"),
        collapse_panels=True,
    )


def _sinks(sink: Sink, rrd: Path | None) -> list[Any]:
    """The Rerun sinks for ``sink`` with the file at ``rrd`` (a viewer already running)."""
    sinks: list[Any] = []
    if rrd is not None:
        rrd.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(rrd)))
    if sink.viewer in ("spawn", "web"):
        sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{sink.grpc_port}/proxy"))
    elif sink.viewer == "connect":
        sinks.append(rr.GrpcSink(sink.url))
    return sinks


def start_sinks(sink: Sink, world_kind: str | None = "plane") -> subprocess.Popen | None:
    """Point the current recording at ``sink``; returns the web-viewer process if started."""
    proc = None
    if sink.viewer == "spawn":
        rr.spawn(port=sink.grpc_port, connect=False)
    elif sink.viewer == "web":
        # A separate `rerun --serve-web` bound to loopback: rr.serve_grpc would listen on
        # every interface, and the viewer outlives the recorder for a look afterwards.
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "rerun",
                "--serve-web",
                "--bind",
                "127.0.0.1",
                "--port",
                str(sink.grpc_port),
                "--web-viewer-port",
                str(sink.web_port),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            # Its own process group: the recorder ends it with its native child, and a
            # terminal's Ctrl-C reaches the recorder, which decides when it ends.
            start_new_session=True,
        )
        time.sleep(1.0)  # let it bind before the gRPC sink connects
        print(f"recorder: web viewer at {web_url(sink.web_port, sink.grpc_port)}", flush=True)
    sinks = _sinks(sink, sink.rrd)
    if not sinks:
        raise ValueError("the recorder needs at least one sink (an .rrd path or a viewer)")
    rr.set_sinks(*sinks)
    rr.send_blueprint(blueprint(world_kind), make_active=True, make_default=True)
    return proc


def _describe(msg: Any) -> str:
    """An operator message as ``name=value`` pairs (arrays by their length)."""
    parts = []
    for f in dataclasses.fields(msg):
        v = getattr(msg, f.name)
        parts.append(f"{f.name}={len(v)} values" if isinstance(v, np.ndarray) else f"{f.name}={v}")
    return ", ".join(parts)


def _copy_state(state: Any) -> Any:
    """A snapshot of a problem's batched state (a Batch of numpy arrays, or a dict)."""
    arrays = getattr(state, "arrays", None)
    if isinstance(arrays, dict):
        return type(state)({k: np.array(v, copy=True) for k, v in arrays.items()})
    return copy.deepcopy(state)


def stop_viewer(proc: subprocess.Popen | None, timeout_s: float = 5.0) -> None:
    """End the web viewer ``start_sinks`` started, and its native child (its own group)."""
    if proc is None or proc.poll() is not None:
        return
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=timeout_s)
            return
        except subprocess.TimeoutExpired:
            continue


def _flush_and_close() -> None:
    """Flush every sink (the .rrd file is complete afterwards) and detach them."""
    rec = rr.get_global_data_recording()
    if rec is not None:
        try:
            rec.flush(blocking=True)
        except TypeError:  # older signature without ``blocking``
            rec.flush()
    rr.disconnect()


class Recorder:
    """Observe run ``run`` through a Zenoh client session and log everything to Rerun."""

    def __init__(
        self,
        run: str,
        zenoh_config: zenoh.Config | None,
        sink: Sink,
        *,
        quiet: bool = False,
        episode_offset: int = 0,
        max_bytes: int = int(MAX_MB * 2**20),
        keep_segments: int = KEEP_SEGMENTS,
    ):
        self.run_name, self.conf, self.sink, self.quiet = run, zenoh_config, sink, quiet
        self.keys = Keys(run)
        self.assembler = SnapshotAssembler()
        self.problem = None
        self._optimal_q: np.ndarray | None = None
        self.config: dict[str, Any] | None = None
        self.q: np.ndarray | None = None
        self.version = 0
        # Finished episodes seen (arrival order), counted on from ``episode_offset``: a
        # resumed run's segment continues the first one's episode timeline.
        self.start_episode = self.episode = int(episode_offset)
        self.learner_episodes = int(episode_offset)
        self.curves = {
            name: Buckets(RAW_EPISODES, start=self.episode) for name in ("episode_length", "return")
        }
        # The same curve, coarser, kept for the stretch that rotation removes (EARLIER_RAW).
        self.coarse = {name: Buckets(EARLIER_RAW, start=self.episode) for name in self.curves}
        self.earlier: dict[str, list[np.ndarray]] = {name: [] for name in self.curves}
        self.head_end: int | None = None  # first episode not in the first file
        self.tail_starts: dict[Path, int] = {}  # first episode of each tail segment
        self.members: set[str] = set()
        self.last_seq: dict[tuple[int, int], int] = {}
        self.dropped = 0
        self.drop_marks: list[tuple[int, int]] = []  # (episode, dropped so far) to log
        self.logged_drops: dict[str, int] = {}  # inbox drops logged, by subscription
        self.inbox = Inbox()  # what the subscriptions deliver into (_declare)
        self.watch_step = 0
        self.watched = 0
        self.frames: list[Any] = []  # the watched episode's states still to be logged
        self.frame_at = 0.0
        self.frame_every = 0.05
        self.frame_episode = -1
        self.trail = rw.PathTrail()
        self.td_sum, self.td_n = 0.0, 0
        self.pending: dict[str, list] = {}  # learning-curve points not sent yet, by entity
        self.last_stats: Stats | None = None
        self.rejected: dict[str, int] = {}  # messages that did not decode, by reason
        self.final_seen = False
        self.finished = False  # finish() ran: the files are as they will stay
        self.learner_left_at: float | None = None  # its liveliness token went, not back yet
        self.counts = {"stats": 0, "snapshots": 0, "batches": 0, "human": 0, "control": 0}
        self.lag_warned_at = 0
        self.lag_actors: set[str] = set()  # actors whose lag has been logged at least once
        from gpp.runs import next_segment

        # A stat() every quarter second: the file grows only at flushes (2 s to 60 s apart).
        self.segments = Segments(
            sink.rrd, max_bytes, next_segment, keep=keep_segments, every_s=0.25
        )
        self._timers_from(time.monotonic())
        self._viewer: subprocess.Popen | None = None

    def _timers_from(self, t0: float) -> None:
        self.watch_timer = Interval(*WATCH_EVERY, t0=t0)
        self.test_timer = Interval(*TEST_EVERY, t0=t0)
        self.stats_timer = Interval(*STATS_EVERY, t0=t0)
        self.td_timer = Interval(*TD_EVERY, t0=t0)
        self.flush_timer = Interval(*FLUSH_EVERY[:2], t0=t0, cap_s=FLUSH_EVERY[2])
        self.actor_timers: dict[tuple[str, str], Interval] = {}

    # -- set-up -------------------------------------------------------------------------------
    def _declare(self) -> None:
        s, k, inbox = self.session, self.keys, self.inbox
        self.stats_sub = s.declare_subscriber(k.stats_all, inbox.keep("stats", 1024))
        self.policy_sub = s.declare_subscriber(k.policy, inbox.keep("policy", POLICY_QUEUE))
        self.human_sub = s.declare_subscriber(k.human_all, inbox.keep("human", 4096))
        self.control_sub = s.declare_subscriber(k.control_all, inbox.keep("control", 4096))
        # A lost leave or join would mislead the view until the next one: a long queue.
        self.alive_sub = s.liveliness().declare_subscriber(
            k.alive_all, inbox.keep("alive", 4096), history=True
        )
        ring = zenoh.handlers.RingChannel(TRANSITIONS_RING)  # never blocks Zenoh
        self.trans_sub = s.declare_subscriber(k.transitions_all, ring)
        # Every batch's accounting as it arrives, by this loop or, while it is busy logging,
        # by the inbox's thread: the curve is exact through flushes and policy tests.
        inbox.handle("transitions", self.trans_sub, self._guarded(self._on_transitions))
        self.handlers = {  # what the loop handles, in this order
            name: self._guarded(handle)
            for name, handle in (
                ("alive", self._on_alive),
                ("stats", self._on_stats),
                ("policy", self._on_policy),
                ("human", self._on_human),
                ("control", self._on_control),
            )
        }
        inbox.start()  # batches before the config are not counted: the loop waits for it

    def _undeclare(self) -> None:
        self.inbox.stop(drain=False)
        undeclare_all(
            self,
            ("alive_sub", "trans_sub", "control_sub", "human_sub", "policy_sub", "stats_sub"),
        )

    def _caps(self):
        """What the problem declares (gpp.problems registry): the recorder never tells
        problems apart by name, so a new problem records as soon as it is registered."""
        from gpp.problems import capabilities

        return capabilities(self.problem.name)

    def _fetch_config(self, timeout: float = 1.0) -> bool:
        """Ask the learner for the run config and the newest table (False: no answer)."""
        for reply in self.session.get(self.keys.policy_latest, timeout=timeout):
            if reply.ok is None:
                continue
            try:
                msg = decode_snapshot(reply.ok.payload.to_bytes())
            except WireError as exc:
                print(f"recorder: bad reply from the learner: {exc}", file=sys.stderr)
                continue
            if msg.config is None:
                continue
            self.set_config(msg.config)
            self._apply_snapshot(msg)
            return True
        return False

    def set_config(self, config: dict[str, Any]) -> None:
        from gpp.train import make_problem

        self.config = config
        self.problem = make_problem(config["problem"], config.get("overrides"))

    # -- the loop -----------------------------------------------------------------------------
    def run(
        self,
        stop: StopFlag,
        *,
        exit_when_done: bool = True,
        linger_s: float = 1.0,
        learner_gone_s: float = LEARNER_GONE_S,
    ) -> dict:
        """Record until ``stop`` or, with ``exit_when_done``, the learner's final stats, or
        ``learner_gone_s`` after the learner left without them reaching this recorder (its
        final stats go out with DROP; a killed learner sends none)."""
        from fleet_wire.zsession import open_session

        # The recorder's own batching (FLUSH_EVERY): Rerun's timer only as a backstop.
        rr.RecordingStream(
            APP_ID,
            recording_id=f"gpp-{self.run_name}",
            make_default=True,
            batcher_config=rr.ChunkBatcherConfig(
                flush_tick=datetime.timedelta(seconds=2 * FLUSH_EVERY[2]), flush_num_bytes=2 << 20
            ),
        )
        self.session = open_session(self.conf, "recorder", retry_s=30.0, should_stop=lambda: stop)
        try:
            try:
                self._record(stop, exit_when_done, linger_s, learner_gone_s)
            finally:
                self._undeclare()
                self.session.close()
                _flush_and_close()
            if self._viewer is not None and self.final_seen:
                # The file is complete; the served viewer holds its own copy for a look
                # afterwards, until the operator says so (nothing outlives the command).
                if not self.quiet:  # `gpp up` says it itself
                    print(
                        f"recorder: the run is over; the web viewer keeps serving at "
                        f"{web_url(self.sink.web_port, self.sink.grpc_port)} until Ctrl-C",
                        flush=True,
                    )
                while not stop and self._viewer.poll() is None:
                    stop.wait(0.5)
        finally:
            stop_viewer(self._viewer)
        return {
            "dropped_batches": self.dropped,
            "dropped": dict(self.inbox.dropped),  # kept messages the loop never reached
            "episodes": self.episode - self.start_episode,
            "rejected": dict(self.rejected),
            "segments": [str(f) for f in self.segments.files()],
            "segments_removed": self.segments.removed,
            **self.counts,
        }

    def _record(
        self, stop: StopFlag, exit_when_done: bool, linger_s: float, learner_gone_s: float
    ) -> None:
        self._declare()
        while not stop and not self._fetch_config():
            stop.wait(0.2)
        self._viewer = start_sinks(self.sink, self._caps().world if self.problem else None)
        self._log_static()
        self._started()
        self._timers_from(time.monotonic())
        if not self.quiet:
            print(f"recorder: recording run {self.run_name}", flush=True)
        done_at: float | None = None
        while not stop:
            busy = self._poll()
            now = time.monotonic()
            self.tick(now)
            gone = self.learner_left_at
            if exit_when_done and done_at is None and gone is not None and not self.final_seen:
                if now - gone > learner_gone_s:
                    print(
                        f"recorder: the learner left {now - gone:.0f} s ago and did not come "
                        "back, and its final stats never reached this recorder: the "
                        "recording ends here",
                        file=sys.stderr,
                        flush=True,
                    )
                    self.final_seen = True
            if exit_when_done and self.final_seen and done_at is None:
                done_at = now
                self.finish()
            if done_at is not None and now - done_at > linger_s:
                break
            if not busy:
                stop.wait(0.01)
        self.inbox.stop()  # and what arrived while stopping
        self._poll()
        if done_at is None:
            self.finish()

    def tick(self, now: float) -> None:
        """Everything the loop does besides draining the subscriptions."""
        # Not once the run has ended: a rotation in the linger would remove the final
        # policy test and watched episode, and leave a file of preamble only.
        if not self.finished and self.segments.check(now):
            self._rotate()
        if self.flush_timer.due(now):
            self._log_curves()
            self._flush()
        if self.frames and now >= self.frame_at:
            self._log_frame()
            self.frame_at = now + self.frame_every
        if self.q is not None and not self.frames and self.watch_timer.due(now):
            self._watch(self.watch_timer.period(now))
        if self.q is not None and self.test_timer.due(now):
            self._policy_test()
        if self.td_n and self.td_timer.due(now):
            with self.inbox.lock:
                td, self.td_sum, self.td_n = self.td_sum / self.td_n, 0.0, 0
            self._time(episode=self.episode, learner_step=self.version)
            rr.log("metrics/td_error", rr.Scalars(td))

    def finish(self) -> None:
        """The end of the run: the last partial buckets, the final policy's watched
        episode (all its frames at once) and policy test, whatever the intervals say."""
        self.finished = True
        with self.inbox.lock:
            for name, b in self.curves.items():
                pts = b.flush()
                for entity, vals in (
                    (f"metrics/{name}", pts.mean),
                    (f"metrics/{name}/min", pts.lo),
                    (f"metrics/{name}/max", pts.hi),
                ):
                    if len(pts.index):
                        self.pending.setdefault(entity, []).append((pts.index, vals))
        self._log_curves()
        while self.frames:
            self._log_frame()
        if self.q is not None:
            self._watch(0.0)
            while self.frames:
                self._log_frame()
            self._policy_test()

    @staticmethod
    def _flush() -> None:
        """What the batcher holds, to the sinks (the file grows here)."""
        rec = rr.get_global_data_recording()
        if rec is not None:
            rec.flush(timeout_sec=5.0)

    def _started(self) -> None:
        """The current file's preamble is on disk: its share of the budget starts here."""
        self._flush()
        f = self.segments.current
        try:
            self.segments.started(f.stat().st_size if f is not None else 0)
        except OSError:
            self.segments.started(0)

    def _rotate(self) -> None:
        """The current file is full: go on in the next segment and remove the oldest one
        beyond KEEP_SEGMENTS. The new file starts with the static entities and the removed
        stretch of the curve."""
        # What is pending belongs to the file that is ending, and the episodes after it
        # (counted on by the inbox's thread meanwhile) to the next.
        episode = self._log_curves()
        self._flush()
        first = self.head_end is None
        if first:
            self.head_end = episode
        new, gone = self.segments.rotate()
        self.tail_starts[new] = episode
        rr.set_sinks(*_sinks(self.sink, new))
        # No layout in a segment: the first file, never removed, has it, and the viewer
        # applies it to every file of the recording opened with it (one application id).
        # Sending it again leaked about 1.5 MB of the recorder's memory per segment in
        # Rerun 0.41 (each send builds an in-memory blueprint recording that is never
        # freed): 63 segments took a soak's recorder from 356 to 406 MB.
        self._log_static()
        # Of the removed stretch, what the files still on disk do not hold: from the end of
        # the first file to the start of the oldest segment kept.
        kept = self.segments.tails
        upto = self.tail_starts[kept[0]]
        with self.inbox.lock:
            earlier = {name: list(parts) for name, parts in self.earlier.items()}
        for name, parts in earlier.items():
            if not parts:
                continue
            idx, mean = np.concatenate(parts, axis=1)
            keep = (idx >= self.head_end) & (idx < upto)
            if keep.any():
                rr.reset_time()
                rr.send_columns(
                    f"metrics/{name}/earlier",
                    indexes=[rr.TimeColumn("episode", sequence=idx[keep].astype(np.int64))],
                    columns=rr.Scalars.columns(scalars=mean[keep]),
                )
        mb = self.segments.max_bytes / 2**20
        text = (
            f"recording goes on in {new.name} (episode {self.episode:,}): the first file keeps "
            f"the run up to episode {self.head_end:,}, and the {self.segments.keep} newest "
            "segments of "
            f"{self.segments.tail_bytes / 2**20:.3g} MB are kept within the {mb:.3g} MB budget"
            + (f"; removed {', '.join(p.name for p in gone)}" if gone else "")
            + " (gpp record --max-mb)"
        )
        self._time(episode=self.episode, learner_step=self.version)
        rr.log("events/fleet", rr.TextLog(text, level="INFO"))
        self._started()
        for p in gone:
            p.unlink(missing_ok=True)
            self.tail_starts.pop(p, None)
        if first:
            print(
                f"recorder: {self.sink.rrd} reached half its {mb:.3g} MB budget; the recording "
                f"goes on in rotating segments beside it ({new.name}, ...; the "
                f"{self.segments.keep} newest of {self.segments.tail_bytes / 2**20:.3g} MB "
                "kept); open them "
                f"together: rerun {new.parent}/*.rrd",
                file=sys.stderr,
                flush=True,
            )

    def _guarded(self, handle: Callable[[zenoh.Sample], None]) -> Callable[[zenoh.Sample], None]:
        """``handle``, with what does not decode counted and said (not raised)."""

        def guarded(sample: zenoh.Sample) -> None:
            try:
                handle(sample)
            except WireError as exc:
                self.rejected[exc.reason] = self.rejected.get(exc.reason, 0) + 1
                total = sum(self.rejected.values())
                if total <= 10 or total % 1000 == 0:  # say so, without flooding the log
                    print(f"recorder: ignored {sample.key_expr}: {exc} ({total} so far)",
                          file=sys.stderr)  # fmt: skip

        return guarded

    def _poll(self) -> bool:
        """Handle what arrived: the batches (the inbox's thread does it while this loop is
        busy elsewhere), then what the inbox kept."""
        busy = self.inbox.poll(limit=256)
        for name, handle in self.handlers.items():
            for sample in self.inbox.take(name):
                busy = True
                handle(sample)
        self._log_drops()
        return busy

    def _log_drops(self) -> None:
        """What the inbox dropped: batches at the episode where the gap was seen (the
        curve is exact before it), the rest by subscription."""
        with self.inbox.lock:
            marks, self.drop_marks = self.drop_marks, []
        for episode, total in marks:
            self._time(episode=episode, learner_step=self.version)
            rr.log("recorder/dropped_batches", rr.Scalars(float(total)))
        for name, n in self.inbox.dropped.items():
            if n > self.logged_drops.get(name, 0):
                self.logged_drops[name] = n
                self._time(episode=self.episode, learner_step=self.version)
                rr.log(f"recorder/dropped/{name}", rr.Scalars(float(n)))

    # -- time ---------------------------------------------------------------------------------
    def _time(self, **seqs: int) -> None:
        rr.reset_time()
        rr.set_time("wall", timestamp=time.time())
        for name, value in seqs.items():
            rr.set_time(name, sequence=int(value))

    def _log_static(self) -> None:
        grey = (150, 150, 150, 255)
        for name, label in (("episode_length", "episode length"), ("return", "return")):
            rr.log(
                f"metrics/{name}",
                rr.SeriesLines(names=f"{label} (mean per bucket)", widths=2.0),
                static=True,
            )
            for part in ("min", "max"):
                rr.log(
                    f"metrics/{name}/{part}",
                    rr.SeriesLines(names=f"{part} per bucket", colors=grey, widths=0.5),
                    static=True,
                )
            rr.log(
                f"metrics/{name}/earlier",
                rr.SeriesLines(
                    names=f"{label} (removed segments, coarser buckets)",
                    colors=(240, 160, 40, 255),
                    widths=2.0,
                ),
                static=True,
            )
        rr.log("metrics/td_error", rr.SeriesLines(names="mean |TD error|"), static=True)
        rr.log("fleet/transitions_per_s", rr.SeriesLines(names="transitions/s"), static=True)
        rr.log("fleet/version", rr.SeriesLines(names="policy version"), static=True)
        # The learner's test_gap_to_greedy is against what greedy_policy runs on the problem
        # (greedy_interrupt on an interruptible view, taxi's route plan): the line says which.
        from gpp import evaluation as ev

        base = ev.baseline_name(self.problem) if self.problem is not None else "greedy"
        rr.log("test/gap_to_greedy", rr.SeriesLines(names=f"gap to {base}"), static=True)
        rr.log(
            "fleet/lag/warning",
            rr.SeriesLines(
                names=f"warning: {LAG_WARN} versions", colors=(230, 40, 40, 255), widths=1.5
            ),
            static=True,
        )
        for policy, colour in rw.POLICY_COLOURS.items():
            rr.log(
                f"test/mean_length/{policy}",
                rr.SeriesLines(names=policy, colors=colour, widths=2.0),
                static=True,
            )
        if self.problem is not None and self._caps().world == "plane":
            rw.log_bounds(self.problem)
            rw.log_cost_legend(self.problem)
        desc = json.dumps(
            {k: self.config.get(k) for k in ("problem", "overrides", "learner", "episodes")}
            if self.config
            else {},
            default=str,
        )
        rr.log("run", rr.TextDocument(f"run {self.run_name}: {desc}"), static=True)

    # -- handlers -----------------------------------------------------------------------------
    def _on_alive(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        who = key.split("/alive/", 1)[-1]
        joined = sample.kind == zenoh.SampleKind.PUT
        if joined == (who in self.members):
            return
        (self.members.add if joined else self.members.discard)(who)
        if who == "learner/0":
            self.learner_left_at = None if joined else time.monotonic()
        self._time(episode=self.episode, learner_step=self.version)
        rr.log(
            "events/fleet",
            rr.TextLog(
                f"{who} {'joined' if joined else 'left'} ({len(self.members)} live)",
                level="INFO" if joined else "WARN",
            ),
        )
        rr.log("fleet/members", rr.Scalars(float(len(self.members))))

    def _on_stats(self, sample: zenoh.Sample) -> None:
        st = decode_stats(sample.payload.to_bytes())
        self.counts["stats"] += 1
        if st.role != "learner":
            self.log_actor_stats(st, time.monotonic())
        else:
            self.log_learner_stats(st, time.monotonic())

    def log_actor_stats(self, st: Stats, now: float) -> None:
        timer = self.actor_timers.get((st.role, st.ident))
        if timer is None:
            timer = self.actor_timers[(st.role, st.ident)] = Interval(*ACTOR_STATS_EVERY, t0=now)
        if not timer.due(now):
            return
        self._time(episode=self.learner_episodes, learner_step=self.version)
        for name, v in st.values.items():
            if (
                isinstance(v, int | float)
                and not isinstance(v, bool)
                and name not in ("seq", "t", "schema")
            ):
                rr.log(f"stats/{st.role}/{st.ident}/{name}", rr.Scalars(float(v)))

    def log_learner_stats(self, st: Stats, now: float) -> None:
        """The learner's figures on its own episode count; lag warnings are never thinned."""
        self.last_stats = st
        if isinstance(st.get("episodes"), int | float):
            self.learner_episodes = max(self.learner_episodes, int(st["episodes"]))
        lags = {
            str(aid): float(info["lag"])
            for aid, info in (st.get("actors") or {}).items()
            if isinstance(info, dict) and isinstance(info.get("lag"), int | float)
        }
        done = bool(st.get("done"))
        self._time(episode=self.learner_episodes, learner_step=st.get("version") or 0)
        self._warn_lag(lags)
        # An actor's first lag is logged at once, not at the next thinned tick: on an idle
        # machine a short run is over in a few ticks, and its lag curve started mid-run.
        joined = not set(lags) <= self.lag_actors
        self.lag_actors.update(lags)
        if not (done or joined or self.stats_timer.due(now)):
            return
        for name in ("transitions_per_s", "version", "episodes", "worst_lag", "updates"):
            if isinstance(st.get(name), int | float):
                rr.log(f"fleet/{name}", rr.Scalars(float(st[name])))
        rr.log("fleet/live_actors", rr.Scalars(float(len(st.get("live_actors") or []))))
        # Only the numbers: the schema says 'rejected' is a map, not what is in it (a None
        # there raised TypeError out of the recorder's loop).
        counts = (st.get("rejected") or {}).values()
        total = sum(float(v) for v in counts if isinstance(v, int | float))
        rr.log("fleet/rejected", rr.Scalars(total))
        for aid, lag in lags.items():
            rr.log(f"fleet/lag/actor{aid}", rr.Scalars(lag))
        rr.log("fleet/lag/warning", rr.Scalars(float(LAG_WARN)))  # the threshold as a line
        gap = st.get("test_gap_to_greedy")
        if isinstance(gap, int | float):
            rr.log("test/gap_to_greedy", rr.Scalars(float(gap)))
        if done:
            rr.log("events/fleet", rr.TextLog(f"learner finished: {st.get('reason', '')}"))
            self.final_seen = True

    def _warn_lag(self, lags: dict[str, float]) -> None:
        """WARN once the worst lag passes LAG_WARN, then again each time it doubles."""
        if not lags:
            return
        aid, worst = max(lags.items(), key=lambda kv: kv[1])
        if worst <= max(LAG_WARN, 2 * self.lag_warned_at):
            return
        self.lag_warned_at = int(worst)
        rr.log(
            "events/fleet",
            rr.TextLog(
                f"policy lag of actor {aid} is {worst:,.0f} versions (warning above "
                f"{LAG_WARN}): the actors outrun the learner; fewer actors or a larger batch",
                level="WARN",
            ),
        )

    def _apply_snapshot(self, msg) -> None:
        q = self.assembler.apply(msg)
        if q is not None:
            self.q, self.version = q, msg.version

    def _on_policy(self, sample: zenoh.Sample) -> None:
        shape = None if self.problem is None else (self.problem.n_states, self.problem.n_actions)
        msg = decode_snapshot(sample.payload.to_bytes(), shape)
        self.counts["snapshots"] += 1
        self._apply_snapshot(msg)
        if self.assembler.needs_resync:
            self._fetch_config(timeout=0.5)

    def _on_human(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        # An observer has no bounds of its own: the learner decides what it accepts.
        S, A = (
            (self.problem.n_states, self.problem.n_actions)
            if self.problem is not None
            else (ACTOR_ID_LIMIT, ACTOR_ID_LIMIT)
        )
        msg = decode_human(
            key.rsplit("/", 1)[-1],
            sample.payload.to_bytes(),
            n_states=S,
            n_actions=A,
            value_bound=math.inf,
            potential_bound=math.inf,
        )
        self._log_operator(key, "human", msg)
        if isinstance(msg, Feedback | PairFeedback):
            rr.log("human/value", rr.Scalars(float(msg.value)))

    def _on_control(self, sample: zenoh.Sample) -> None:
        msg = decode_control(sample.payload.to_bytes(), str(sample.key_expr))
        self._log_operator(str(sample.key_expr), "control", msg)

    def _log_operator(self, key: str, kind: str, msg: Any) -> None:
        """Log one operator message, and count it."""
        self.counts[kind] += 1
        self._time(episode=self.episode, learner_step=self.version)
        short = key.split(f"/{kind}/", 1)[-1]
        rr.log(f"events/{kind}", rr.TextLog(f"{short}: {_describe(msg)}"[:500]))

    def _on_transitions(self, sample: zenoh.Sample) -> None:
        if self.problem is None:
            return
        msg = decode_transitions(
            sample.payload.to_bytes(), self.problem.n_states, self.problem.n_actions
        )
        self.counts["batches"] += 1
        tag = (msg.actor, msg.epoch)
        last = self.last_seq.get(tag)
        if last is not None and msg.seq > last + 1:
            self.dropped += msg.seq - last - 1  # the ring channel overflowed
            self.drop_marks.append((self.episode, self.dropped))  # logged by the loop
        self.last_seq[tag] = max(msg.seq, last if last is not None else -1)
        if msg.episodes:
            self.episode += msg.episodes
            self.add_episodes(msg.lengths, msg.returns)
        if self.q is not None and len(msg.batch):
            self._add_td(msg.batch)

    def _add_td(self, b: Transitions) -> None:
        """|TD error| of a batch under the newest snapshot (dense or sparse), into the
        interval's sums."""
        td = td_errors(self.q, b, float((self.config or {}).get("gamma", 0.99)))
        self.td_sum += float(np.abs(td).sum())
        self.td_n += len(td)

    def add_episodes(self, lengths: np.ndarray, returns: np.ndarray) -> None:
        """Finished episodes, in arrival order, into the learning-curve buckets; the points
        are sent in one chunk per entity at each flush (FLUSH_EVERY; a chunk per batch
        cost more in chunk headers than the points themselves)."""
        for name, values in (("episode_length", lengths), ("return", returns)):
            coarse = self.coarse[name].add(values)
            # Its raw part too (the first EARLIER_RAW episodes, one point each): when the
            # first file rotates before any curve reached it, the removed stretch starts
            # at the first episode (without these, the files held the curve from 129 on).
            for idx, vals in ((coarse.raw_index, coarse.raw), (coarse.index, coarse.mean)):
                if len(idx):
                    self.earlier[name].append(np.stack([idx, vals]))
            pts = self.curves[name].add(values)
            for entity, idx, vals in (
                (f"metrics/{name}", pts.raw_index, pts.raw),
                (f"metrics/{name}", pts.index, pts.mean),
                (f"metrics/{name}/min", pts.index, pts.lo),
                (f"metrics/{name}/max", pts.index, pts.hi),
            ):
                if len(idx):
                    self.pending.setdefault(entity, []).append((idx, vals))

    def _log_curves(self) -> int:
        """Send the pending learning-curve points, one chunk per entity (send_columns
        makes its chunk at once, beside the batcher). Returns the episode count they go
        up to."""
        with self.inbox.lock:
            pending, self.pending, episode = self.pending, {}, self.episode
        rr.reset_time()
        for entity, parts in pending.items():
            idx = np.concatenate([i for i, _ in parts])
            vals = np.concatenate([v for _, v in parts])
            rr.send_columns(
                entity,
                indexes=[
                    rr.TimeColumn("episode", sequence=idx),
                    rr.TimeColumn("wall", timestamp=np.full(len(idx), time.time())),
                ],
                columns=rr.Scalars.columns(scalars=np.asarray(vals, np.float64)),
            )
        return episode

    # -- watched episodes and policy tests ----------------------------------------------------
    def _watch(self, period_s: float) -> None:
        """Play one seeded episode with the newest greedy policy and queue its states: the
        loop logs one decision per frame, paced over ``period_s`` (the time until the next
        replay), each at the episode count of that moment, so the replay runs along the
        same timeline as the learning curve."""
        from gpp import evaluation as ev

        p, q = self.problem, self.q
        if p is None or q is None:
            return
        policy = ev.table_policy(q)
        rng = np.random.default_rng([WATCH_SEED, 1])
        state = p.reset(np.random.default_rng([WATCH_SEED, 0]), 1)
        self.watched += 1
        self._time(episode=self.episode, learner_step=self.version)
        rr.log(
            "events/fleet",
            rr.TextLog(
                f"watching episode {self.watched} (policy version {self.version})", level="DEBUG"
            ),
        )
        if self._caps().world == "grid":
            rw.log_maze(p, q)
        frames = []
        for _ in range(WATCH_MAX_DECISIONS):
            over = bool(p.done(state)[0] or state["t"][0] >= p.t_max)
            frames.append((_copy_state(state), over))
            if over:
                break
            budget = np.maximum(p.t_max - state["t"], 0)
            p.decide(state, policy(p, state, p.observe(state)), rng, budget=budget)
        rr.log("watch/length", rr.Scalars(float(state["t"][0])))
        self.frames = frames
        self.trail.clear()
        self.frame_every = min(0.5, max(0.02, 0.8 * period_s / len(frames)))
        self.frame_at = 0.0

    def _log_frame(self) -> None:
        """The next state of the watched episode: the world, and J at each decision (the
        final state has no decision, and every task done would show J as one colour)."""
        state, over = self.frames.pop(0)
        p = self.problem
        # One distinct episode index per frame, or the viewer would show only the last.
        self.frame_episode = max(self.episode, self.frame_episode + 1)
        self._time(
            episode=self.frame_episode, episode_step=self.watch_step, learner_step=self.version
        )
        self.watch_step += 1
        world = self._caps().world
        if world == "grid":
            rr.log(
                "maze/agent",
                rr.Points2D(state["pos"][:, ::-1] + 0.5, radii=0.3, colors=rw.AGENT_COLOURS[0]),
            )
        elif world == "plane":
            rw.log_world(p, state, 0, trail=self.trail)
            if hasattr(p, "cost_matrix") and not over:
                rw.log_cost_matrix(p, state, 0)

    def _policy_test(self) -> None:
        """Mean episode length of the newest greedy policy vs greedy (and optimal where the
        problem has exact value iteration), as bars and as one series per policy."""
        from gpp import evaluation as ev

        p, q = self.problem, self.q
        if p is None or q is None:
            return
        cfg = self.config or {}
        n = int(min(cfg.get("test_episodes", 50) or 50, 50))
        start = ev.start_states(p, n, int(cfg.get("test_seed", 12345) or 12345))
        tests = [
            ev.run_policy(p, ev.table_policy(q), start, name="learned"),
            ev.run_policy(p, ev.greedy_policy, start, name=ev.baseline_name(p)),
        ]
        if self._caps().value_iteration:
            if self._optimal_q is None:  # the model does not change during a run
                vi = p.value_iteration()  # maze: a result with .Q; chain: Q itself
                self._optimal_q = np.asarray(getattr(vi, "Q", vi))
            tests.append(ev.run_policy(p, ev.table_policy(self._optimal_q), start, name="optimal"))
        means = [t.summary("length")["mean"] for t in tests]
        self._time(episode=self.episode, learner_step=self.version)
        rr.log("test/lengths", rr.BarChart(np.nan_to_num(np.array(means), nan=0.0)))
        for t, m in zip(tests, means, strict=True):
            if math.isfinite(m):
                rr.log(f"test/mean_length/{t.policy}", rr.Scalars(float(m)))
        rr.log(
            "events/fleet",
            rr.TextLog(
                "policy test: "
                + ", ".join(f"{t.policy} {m:.3f}" for t, m in zip(tests, means, strict=True)),
                level="DEBUG",
            ),
        )
