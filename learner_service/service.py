"""The central learner: transitions in over a FIFO channel, snapshots out, in one loop.

All work happens in ``LearnerService.run``'s loop, never in a Zenoh callback: transition
samples, queries, control messages and liveliness changes all arrive through pull
channels and are handled between batches. FIFO for transitions matters: when the learner
falls behind, the full channel blocks Zenoh's delivery, which (with the actors' BLOCK
congestion control) slows the actors down instead of dropping data. The subscriber is
Zenoh's advanced subscriber: it receives the actors' cached batches as history when it
(re)joins, and reports sequence gaps it sees to a miss listener that the loop polls
(``zenoh_missed`` in the stats, per actor); the actors re-send what is missing.

Nothing here waits on one peer: snapshots, stats and query replies go out with congestion
control DROP (each supersedes the last; a stopped actor or a subscriber that never reads
loses messages instead of stalling the loop; replies from a thread of their own,
learner_service/replies.py), and queries are answered before each drain,
so a restarted learner serves snapshots while its backlog of history and re-sends drains.
Snapshots carry, besides the live ``acks``, the ``durable`` acks of the newest checkpoint
written: what survives a crash of this process; actors keep and re-send what lies above.

Per batch: decode and validate (rejections are counted by reason, the table is untouched),
de-duplicate by (actor, epoch, seq) (history and recovery can repeat a batch), apply
``Learner.update``, count episodes. Snapshots are broadcast every ``snapshot_every``
updates or ``snapshot_ms`` milliseconds (at once after a synchronous actor's batch), stats
every ``stats_ms``, checkpoints every ``checkpoint_s`` or sooner, when a batch says its
actor's re-send buffer is half full (``pressure``); the run ends after
``config.episodes`` episodes, on control/stop, or on SIGTERM, with a final snapshot
(``final``: actors stop) and a final checkpoint.

A stop is prompt at any problem size: policy tests run under the stop flag
(``gpp.evaluation.stop_hook``) and are cut short the moment it is set (counted in
``tests_cut_short``, never reported as a result), and a stopped run skips the final policy
test, so the final snapshot and checkpoint follow the stop request within about a second
(docs/faults.md, "Stopping").
"""

from __future__ import annotations

import dataclasses
import math
import secrets
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from fleet_wire.protocol import (
    DEFAULT_HUMAN_BOUND,
    Keys,
    Stats,
    encode_snapshot,
    encode_stats,
    finite_or_none,
)
from fleet_wire.signals import StopFlag
from fleet_wire.snapshots import SnapshotBudget, SnapshotDiffer
from fleet_wire.zsession import (
    LATEST_PRIORITY,
    advanced_subscriber,
    latest_wins_publisher,
    undeclare_all,
    undeclare_draining,
)
from gpp import evaluation as ev
from gpp.learning.learners import Learner
from gpp.learning.sparse import is_sparse_table
from gpp.problems.base import Problem
from gpp.train import TrainConfig
from learner_service import checkpoints
from learner_service.history import EpisodeHistory, decimate
from learner_service.ingest import Ingest
from learner_service.loop_watch import LoopWatch
from learner_service.operator import OperatorInput
from learner_service.policy_tests import Outcome as PolicyOutcome
from learner_service.policy_tests import PolicyTests
from learner_service.replies import Replier
from learner_service.test_table import TestTable

FIFO_DEPTH = 256  # transition batches buffered before Zenoh delivery blocks
MISS_DEPTH = 1024  # miss notifications buffered (dropped beyond: they are only counted)
PRESSURE_AT = 0.5  # an actor's re-send buffer this full brings the next checkpoint forward
PRESSURE_GRACE_S = 0.5  # after a checkpoint, pressure counts again this late (or later)

# After the run: how long the final stats and snapshot are repeated, and how often.
FINAL_STATS_S = 1.0
FINAL_STATS_EVERY_S = 0.25


@dataclass
class LearnerSettings:
    """How the service runs (the learning itself is the TrainConfig)."""

    run: str = "fleet"
    snapshot_every: int = 4  # broadcast after this many updates ...
    snapshot_ms: float = 50.0  # ... or this long after a change, whichever is first
    stats_ms: float = 500.0
    checkpoint_dir: Path | None = None  # None: no checkpoints
    checkpoint_s: float = 30.0
    checkpoint_slow_s: float = checkpoints.SLOW_S  # a write running longer is said, counted
    checkpoint_stop_s: float = checkpoints.STOP_S  # at a stop, wait this long for the write
    test_episodes: int = 100  # policy test in the stats (vs greedy) and at the end
    test_seed: int = 12345
    test_every_s: float = 5.0
    drain_s: float = 0.5  # on a stop request, keep applying what still arrives this long
    linger_s: float = 2.0  # after the final snapshot, wait this long for actors to leave
    human_bound: float = DEFAULT_HUMAN_BOUND  # largest |value| of operator feedback accepted
    potential_bound: float = 1e6  # largest |Phi| of operator advice accepted
    alpha_h: float = 1.0  # step size of operator feedback: Q += alpha_h * w * value * ...
    operator_rate: float = 10.0  # operator messages/s per sender (0: unlimited); rate_limit.py
    operator_burst: float = 20.0  # ... in bursts of this many
    autonomy: float | None = None  # initial w (Eq. 5.3); None: the config's (resumed: saved)
    max_actors: int = 256  # actor ids tracked at once (forged ids beyond it are refused)
    reward_bound: float = 1e6  # largest |r| of a transition accepted (see guards.py)
    q_bound: float = 1e12  # no Q entry leaves [-q_bound, q_bound] (clipped, counted)
    quiet: bool = False  # no periodic progress lines
    # A snapshot message above this many MiB is reported (stats, progress): every actor
    # stalls while it decodes and adopts it. vrp 2x3's dense keyframe is 31 MiB.
    snapshot_budget_mib: float = 64.0


def config_dict(config: TrainConfig) -> dict[str, Any]:
    d = dataclasses.asdict(config)
    d["overrides"] = dict(config.overrides or {})
    return d


class LearnerService:
    """One learner for one run; ``run()`` returns the summary dict."""

    def __init__(
        self,
        config: TrainConfig,
        problem: Problem,
        learner: Learner,
        settings: LearnerSettings,
        session: zenoh.Session,
        *,
        service_state: dict[str, Any] | None = None,
        lengths: np.ndarray | None = None,
        returns: np.ndarray | None = None,
        stop: StopFlag | None = None,
    ):
        self.config, self.problem, self.learner = config, problem, learner
        self.settings, self.session = settings, session
        self.keys = Keys(settings.run)
        self.stop = stop if stop is not None else StopFlag(install=False)
        self.S, self.A = problem.n_states, problem.n_actions
        self.differ = SnapshotDiffer((self.S, self.A), init=config.init)
        self.snapshot_budget = SnapshotBudget(settings.snapshot_budget_mib * 2**20)
        # In every snapshot: actors adopt only this process's tables and final (new per
        # start, so a stale or forged sender is told apart from the learner they set up with).
        self.learner_id = secrets.randbits(63)
        self._finished = False  # query replies say final once the final broadcast went out
        self.ingest = Ingest(
            self.keys,
            learner,
            reward_bound=settings.reward_bound,
            q_bound=settings.q_bound,
            max_actors=settings.max_actors,
            history=EpisodeHistory.restore(lengths, returns, (service_state or {}).get("history")),
        )
        self.live: set[str] = set()
        self.checkpoints = (
            None
            if settings.checkpoint_dir is None
            else checkpoints.CheckpointWriter(settings.checkpoint_dir, settings.checkpoint_slow_s)
        )
        if service_state:
            self.ingest.load_state(service_state)
        # Watermarks a checkpoint holds (resumed: the loaded ones are); see _meta.
        self.durable: list[tuple[int, int, int]] = self.tracker.acks()
        self._pending_durable: tuple[int, list[tuple[int, int, int]], float] | None = None
        self._transitions0 = self.transitions  # rates count this process's work only
        self.wall0 = time.monotonic()
        self.idle_s = 0.0  # seconds the loop slept with nothing to apply
        self.snap_seq = 0
        self.last_broadcast_version = -1
        self.stats_seq = 0
        self.test_gap: float | None = None
        self.finish_reason = ""
        self.log: dict[str, list[float]] = {"episode": [], "version": [], "transitions": []}
        self._start = ev.start_states(problem, settings.test_episodes, settings.test_seed)
        # In slices between the loop's other work (greedy's baseline with the first test,
        # under the stop flag: 2,000 test episodes at vrp-agent 10x30 take seconds).
        self.tests = PolicyTests(problem, self._start, settings.test_seed, lambda: bool(self.stop))
        # A sparse table is tested on a replica kept at the broadcasts (test_table.py): its
        # snapshot() sorts every entry and held the loop for 0.5 s at 10M.
        self.test_table = TestTable() if is_sparse_table(learner.table) else None
        self._next_test = 0.0  # monotonic time of the next periodic test
        self._operator_ask: tuple[str, int] | None = None  # the newest request not started
        self._asked: tuple[str, int] | None = None  # the request the running test answers
        # The longest time between two turns of the loop: since the last stats, and run-wide.
        self.loop_gap_s = 0.0
        self.loop_gap_max_s = 0.0
        self._watch: LoopWatch | None = None  # reports a turn held over HELD_S, and where
        self.tests_cut_short = 0  # policy tests given up on a stop request
        self.tests_done = 0  # policy tests that gave figures (periodic, operator's, final)
        self.stopped_at: float | None = None  # when the loop saw the stop request
        # The periodic test's baseline is greedy_policy on this problem: on an interruptible
        # view the heuristic re-applied at every option end, on taxi's reference=route the
        # route plan; every "vs" says which it was.
        self.test_baseline = ev.baseline_name(problem)
        if settings.autonomy is not None:
            w = settings.autonomy
        elif service_state:  # resumed: the w in effect when the checkpoint was written
            w = learner.shaper.w
        else:
            w = config.w
        self.operator = OperatorInput(
            problem,
            learner,
            self.ingest.actor_index,
            w=w,
            value_bound=settings.human_bound,
            potential_bound=settings.potential_bound,
            alpha_h=settings.alpha_h,
            policy_test=self._ask_test,
            stop=self.stop.set,
            rate=settings.operator_rate,
            burst=settings.operator_burst,
            explores=config.policy != "lookahead",
        )
        if service_state:  # the operator's whole-run counts continue too
            self.operator.load_counts(service_state.get("operator", {}))
        self._operator_news = False
        self._learned_length: float | None = None
        self._test_s = 0.0  # seconds the last policy test took
        self._test_version = -1  # the version it tested

    # What the loop reads of the ingest's counters (tests and the summary read them too).
    episodes = property(lambda self: self.ingest.episodes)
    transitions = property(lambda self: self.ingest.transitions)
    batches = property(lambda self: self.ingest.batches)
    actors = property(lambda self: self.ingest.actors)
    tracker = property(lambda self: self.ingest.tracker)
    rejected = property(lambda self: self.ingest.rejected)
    guarded = property(lambda self: self.ingest.guarded)
    history = property(lambda self: self.ingest.history)

    # -- state carried in checkpoints ---------------------------------------------------------
    def service_state(self) -> dict[str, Any]:
        return {
            "run": self.settings.run,
            **self.ingest.state_dict(),
            "operator": self.operator.counts(),
        }

    # -- declarations -------------------------------------------------------------------------
    def _declare(self) -> None:
        s, k = self.session, self.keys
        # Advanced subscriber: history from actors already publishing (or that appear
        # later), recovery of missed batches from their caches; the tracker de-duplicates.
        self.sub = advanced_subscriber(s, k.transitions_all, zenoh.handlers.FifoChannel(FIFO_DEPTH))
        self.miss = self.sub.sample_miss_listener(zenoh.handlers.FifoChannel(MISS_DEPTH))
        self.replier = Replier(LATEST_PRIORITY)  # sends the replies off the loop
        self.queryable = s.declare_queryable(k.policy_latest, zenoh.handlers.FifoChannel(64))
        self.control = s.declare_subscriber(k.control_all, zenoh.handlers.FifoChannel(256))
        self.human_sub = s.declare_subscriber(k.human_all, zenoh.handlers.FifoChannel(256))
        self.alive_sub = s.liveliness().declare_subscriber(
            k.alive(
                "actor",
                "*",
            ),
            zenoh.handlers.FifoChannel(256),
            history=True,
        )
        self.pub = latest_wins_publisher(s, k.policy)
        self.stats_pub = latest_wins_publisher(s, k.stats("learner", 0))
        self.token = s.liveliness().declare_token(k.alive("learner", 0))

    def _undeclare(self) -> None:
        undeclare_all(self, ("token", "alive_sub", "control", "human_sub", "queryable"))
        self.replier.close()
        # The miss listener before its advanced subscriber, both before the session
        # closes; the subscriber's channel may be full of batches that came too late.
        undeclare_draining(self, ("miss", "sub"), drain="sub")
        undeclare_all(self, ("pub", "stats_pub"))

    # -- the loop -----------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        self._checkpoint_preflight()
        self._declare()
        st = self.settings
        now = time.monotonic()
        next_stats = now
        next_ckpt = now + st.checkpoint_s
        self._next_test = now
        next_progress = now + 10.0
        updates_since = 0
        changed_at: float | None = None
        try:
            self._broadcast()  # version 0 (or the resumed one) for actors already waiting
            self._serve_queries()  # actors rejoining a restarted learner ask first
            turn = time.monotonic()
            self._watch = LoopWatch()
            while True:
                t = time.monotonic()
                self.loop_gap_s = max(self.loop_gap_s, t - turn)
                turn = t
                self._watch.turn(t)
                if self.episodes >= self.config.episodes:
                    self.finish_reason = f"{self.config.episodes:,} episodes done"
                    break
                if self.stop:
                    self.stopped_at = time.monotonic()
                    self.finish_reason = f"stopped ({self.stop.reason})"
                    self._drain_after_stop()
                    break
                self._serve_queries()  # before the backlog: a query waits for one drain at most
                applied, sync = self._drain(32)
                if applied:
                    updates_since += applied
                    changed_at = changed_at or time.monotonic()
                self._poll_control()
                self._poll_liveliness()
                self._poll_misses()
                now = time.monotonic()
                if changed_at is not None and (
                    sync
                    or updates_since >= st.snapshot_every
                    or (now - changed_at) * 1000 >= st.snapshot_ms
                ):
                    self._broadcast()
                    updates_since, changed_at = 0, None
                self._tests(now)
                if now >= next_stats or self._operator_news:
                    self._publish_stats()
                    next_stats = now + st.stats_ms / 1000
                if now >= next_progress and not st.quiet:
                    self._progress()
                    next_progress = now + 10.0
                if st.checkpoint_dir is not None and (now >= next_ckpt or self._pressed()):
                    if now < next_ckpt:
                        self.checkpoints.counts["pressure"] += 1
                    self.save_checkpoint(wait=False)  # written off the loop
                    next_ckpt = now + st.checkpoint_s
                self._note_durable()
                if self.checkpoints is not None:
                    self.checkpoints.poll()
                if not applied:
                    t_idle = time.monotonic()
                    time.sleep(0.0005)
                    self.idle_s += time.monotonic() - t_idle
            self._watch.close()  # what follows is the end, not a turn
            # A stop cuts the test under way short; a finished run's final test supersedes it.
            if (out := self.tests.abandon(stopped=bool(self.stop))) is not None:
                if self.test_table is not None:
                    self.test_table.release()
                self._finish_test(out)
            self._finished = True
            self._broadcast(final=True)
            if self.stop:  # a stop is prompt: the last periodic test stands
                print(
                    f"learner: final policy test skipped ({self.finish_reason}); "
                    f"{self._last_test_line()}",
                    flush=True,
                )
            else:
                self._policy_test()
            self._poll_misses()
            self._publish_stats(done=True)
            if st.checkpoint_dir is not None:
                self._final_checkpoint()
            self._linger()
        finally:
            if self._watch is not None:
                self._watch.close()
            self._undeclare()
        return self.summary()

    def _drain(self, limit: int) -> tuple[int, bool]:
        """Apply up to ``limit`` waiting batches; returns (applied, any synchronous)."""
        applied, sync = 0, False
        for _ in range(limit):
            sample = self.sub.try_recv()
            if sample is None:
                break
            self.ingest.note_source(sample)
            ok, is_sync = self.ingest.apply(str(sample.key_expr), sample.payload.to_bytes())
            applied += ok
            sync |= is_sync and ok
            if self.episodes >= self.config.episodes:
                break
        return applied, sync

    def _poll_misses(self) -> None:
        while (miss := self.miss.try_recv()) is not None:
            self.ingest.count_miss(miss)

    def _drain_after_stop(self) -> None:
        """Actors flushing on the same stop request still get their batches applied."""
        deadline = time.monotonic() + self.settings.drain_s
        quiet_since = time.monotonic()
        while time.monotonic() < deadline and self.episodes < self.config.episodes:
            applied, _ = self._drain(64)
            self._serve_queries()
            if applied:
                quiet_since = time.monotonic()
            elif time.monotonic() - quiet_since > 0.2:
                break
            else:
                time.sleep(0.002)

    def _apply(self, key: str, payload: bytes) -> tuple[bool, bool]:
        return self.ingest.apply(key, payload)

    # -- snapshots ----------------------------------------------------------------------------
    def _meta(self) -> dict[str, Any]:
        acks = self.tracker.acks()
        return {
            "episodes": self.episodes,
            "updates": self.learner.total_updates,
            "acks": acks,
            # Without checkpoints nothing survives a crash anyway: actors need keep nothing.
            "durable": acks if self.checkpoints is None else self.durable,
            "learner_id": self.learner_id,
        }

    def _broadcast(self, final: bool = False) -> None:
        q = self.learner.table.view()
        touched = getattr(self.learner.table, "touched", None)
        msg = self.differ.broadcast(
            q, self.learner.version, touched() if touched else None, **self._meta()
        )
        msg.final, msg.seq = final, self.snap_seq
        if self.test_table is not None:
            self.test_table.note(self.differ.changes, msg.version)
        self.snap_seq += 1
        payload = encode_snapshot(msg)
        if (warning := self.snapshot_budget.note(len(payload), msg)) is not None:
            print(warning, file=sys.stderr, flush=True)
        self.pub.put(payload)
        self.last_broadcast_version = self.learner.version

    def _serve_queries(self) -> None:
        while (query := self.queryable.try_recv()) is not None:
            try:
                if self.learner.version != self.last_broadcast_version:
                    # The reply must be the chain's head, or the next link would not apply
                    # to it and the asker would ask again.
                    self._broadcast(final=self._finished)
                op, meta = self.operator.state.wire(), self._meta()
                # The acks are in the key: a restarted actor re-sends from the reply's.
                key = (self.learner.version, self._finished, repr(op), repr(meta))
                if getattr(self, "_reply", (None,))[0] != key:
                    # Queries that arrive together get one encoding (a keyframe of a large
                    # table takes seconds to build).
                    msg = self.differ.reply(self.learner.table.view(), self.learner.version, **meta)
                    msg.config, msg.seq = config_dict(self.config), self.snap_seq
                    msg.final, msg.operator = self._finished, op
                    self._reply = (key, encode_snapshot(msg))
            except zenoh.ZError as exc:
                print(f"learner: query reply failed: {exc}", file=sys.stderr)
                query.drop()
                continue
            except BaseException:
                query.drop()
                raise
            self.replier.send(query, self.keys.policy_latest, self._reply[1])

    # -- control, liveliness --------------------------------------------------------------------
    def _poll_control(self) -> None:
        """Operator messages (control/** and human/**), handled between batches."""
        version = self.learner.version
        for channel, kind in ((self.control, "control"), (self.human_sub, None)):
            while (sample := channel.try_recv()) is not None:
                key = str(sample.key_expr)
                what = kind or key.rsplit("/", 1)[-1]  # human/<kind>; unknown: rejected
                self.operator.handle(key, sample.payload.to_bytes(), what)
                self._operator_news = True  # stats at once: the console waits for its ack
        if self.learner.version != version:
            self._broadcast()  # human input changed the table: actors and consoles see it

    def _ask_test(self, sender: str, seq: int) -> None:
        """An operator's request: tested next, in slices; the result is in the stats
        (operator.policy_test, with the request's sender and seq) when it is done."""
        self._operator_ask = (sender, seq)

    def _tests(self, now: float) -> None:
        """One slice of the test under way; else start the operator's, or the periodic one
        when due."""
        if not self.tests.busy:
            if self._operator_ask is not None:
                self._asked, self._operator_ask = self._operator_ask, None
                tag = "operator"
            elif now >= self._next_test:
                tag = None
            else:
                return
            if self.test_table is not None:
                q, version = self.test_table.take(self.learner.table, self.learner.version)
            else:
                q, version = self.learner.table.snapshot(), self.learner.version
            self.tests.start(q, version, tag)
        out = self.tests.advance()
        if out is not None:
            if self.test_table is not None:
                self.test_table.release()
            self._finish_test(out)

    def _finish_test(self, out: PolicyOutcome) -> None:
        self._take_test(out)
        if out.tag is None:
            # In slices the test still takes the loop's time from ingest: at most a tenth
            # of it (the MDP view's took 87% at a 5 s period when it ran whole).
            self._next_test = time.monotonic() + max(self.settings.test_every_s, 9 * out.seconds)
        elif self._asked is not None:
            sender, seq = self._asked
            self._asked = None
            done = out.learned is not None
            self.operator.last_test = {
                "version": out.version,
                "episodes": self.settings.test_episodes,
                "gap_to_greedy": finite_or_none(out.gap) if done else None,
                "learned_length": out.learned_length if done else None,
                "greedy_length": out.greedy_length if done else None,
                "t": time.time(),
                "sender": sender,
                "seq": seq,
            }
            self._operator_news = True

    def _poll_liveliness(self) -> None:
        while (sample := self.alive_sub.try_recv()) is not None:
            ident = str(sample.key_expr).rsplit("/", 1)[-1]
            if sample.kind == zenoh.SampleKind.PUT:
                if ident not in self.live and len(self.live) >= self.settings.max_actors:
                    # Any fleet identity may declare tokens: forged ones must not grow the
                    # set (nor the stats' live_actors); refused ones are counted.
                    self.ingest.capped["live_refused"] += 1
                elif ident not in self.live:
                    self.live.add(ident)
                    print(f"learner: actor {ident} joined ({len(self.live)} live)", flush=True)
            elif ident in self.live:
                self.live.discard(ident)
                print(f"learner: actor {ident} left ({len(self.live)} live)", flush=True)

    def _linger(self) -> None:
        """Give actors that got the final snapshot time to leave while the router is up;
        the final snapshot and stats are repeated (they go out with DROP: one copy may have
        met a full queue). For FINAL_STATS_S at least, even once every actor has left: the
        recorder and the console hold no token here, and a recorder busy when the one copy
        went out never learnt that the run had finished."""
        now = time.monotonic()
        deadline = now + self.settings.linger_s
        at_least = now + min(FINAL_STATS_S, self.settings.linger_s)
        again = now + FINAL_STATS_EVERY_S
        while (self.live or now < at_least) and now < deadline:
            self._discard_late()
            self._serve_queries()
            self._poll_liveliness()
            if now >= again:
                self._broadcast(final=True)
                self._publish_stats(done=True)
                again = now + FINAL_STATS_EVERY_S
            time.sleep(0.01)
            now = time.monotonic()
        self._discard_late()

    def _discard_late(self) -> None:
        """Take batches that arrive after the end without applying them: an actor whose
        put is blocked on the learner's full channel cannot see the final snapshot."""
        while self.sub.try_recv() is not None:
            self.ingest.after_end += 1

    # -- stats, tests, checkpoints ------------------------------------------------------------
    def _policy_test(self) -> bool:
        """The final test, whole; False (no figures changed) when a stop request
        cut it short."""
        out = self.tests.run(self.learner.table.snapshot(), self.learner.version)
        return self._take_test(out)

    def _take_test(self, out: PolicyOutcome) -> bool:
        if out.learned is None:
            if out.stopped:
                self.tests_cut_short += 1
                print(
                    f"learner: policy test cut short after {out.seconds:.1f} s "
                    f"({self.stop.reason or 'stop requested'}): no result",
                    flush=True,
                )
            return False
        self.tests_done += 1
        self._learned_length = out.learned_length
        if out.gap is not None:
            self.test_gap = out.gap
        self._test_s = out.seconds
        self._test_version = out.version
        return True

    def _last_test_line(self) -> str:
        if self.test_gap is None:
            return "no policy test had finished"
        return (
            f"the last periodic test (version {self._test_version:,}): vs "
            f"{self.test_baseline} {100 * self.test_gap:+.1f}%"
        )

    def rates(self) -> dict[str, float]:
        wall = max(time.monotonic() - self.wall0, 1e-9)
        ing = self.ingest
        if ing.first_apply is None:
            busy = 1e-9
        else:  # first to last applied batch: start-up and the final linger do not count
            busy = max(ing.last_apply - ing.first_apply, 1e-9)
        return {
            "wall_time": wall,
            "transitions_per_s": self.transitions_new / busy,
            "updates_per_s": self.transitions_new / ing.learn_time if ing.learn_time else 0.0,
            # Time spent waiting with nothing to apply: near 0, the learner is the limit.
            "idle_share": min(1.0, self.idle_s / wall),
        }

    @property
    def transitions_new(self) -> int:
        return self.transitions - self._transitions0

    def _delivery(self) -> dict[str, Any]:
        """Per-actor counts and delivery figures shared by the stats and the summary."""
        ck = self.checkpoints
        return {
            **self.ingest.delivery(),
            "checkpoints": {} if ck is None else dict(ck.counts),
            "last_checkpoint": None if ck is None else ck.last,
            "checkpoint_writing_s": None if ck is None else ck.writing_s(),
            "snapshots_full": self.differ.full_sent,
            "snapshots_delta": self.differ.delta_sent,
            **self.snapshot_budget.stats(),
        }

    def _publish_stats(self, done: bool = False) -> None:
        now = time.monotonic()
        last_t, last_n = getattr(self, "_last_rate", (self.wall0, self.transitions))
        window = max(now - last_t, 1e-9)
        self._last_rate = (now, self.transitions)
        lags = [int(v.get("lag", 0)) for k, v in self.actors.items() if k in self.live]
        rates = self.rates()
        values = {
            "run": self.settings.run,
            "done": done,
            "reason": self.finish_reason,
            "version": self.learner.version,
            "episodes": self.episodes,
            "episodes_target": self.config.episodes,
            "transitions": self.transitions,
            "batches": self.batches,
            "updates": self.learner.total_updates,
            "transitions_per_s": (self.transitions - last_n) / window,
            **{k: v for k, v in rates.items() if k != "transitions_per_s"},
            "mean_transitions_per_s": rates["transitions_per_s"],
            "worst_lag": max(lags) if lags else 0,
            "live_actors": sorted(self.live),
            **self._delivery(),
            "test_gap_to_greedy": finite_or_none(self.test_gap) if self.test_gap else None,
            "test_baseline": self.test_baseline,
            "tests_cut_short": self.tests_cut_short,
            # The loop's longest turn since the last stats (policy tests run beside it).
            "loop_gap_s": self.loop_gap_s,
            "operator": self.operator.stats(),
        }
        self.loop_gap_max_s = max(self.loop_gap_max_s, self.loop_gap_s)
        self.loop_gap_s = 0.0
        self._operator_news = False
        self.stats_pub.put(encode_stats(Stats("learner", 0, self.stats_seq, values)))
        self.stats_seq += 1
        self.log["episode"].append(float(self.episodes))
        self.log["version"].append(float(self.learner.version))
        self.log["transitions"].append(float(self.transitions))
        decimate(self.log)

    def _progress(self) -> None:
        gap = "-" if self.test_gap is None else f"{100 * self.test_gap:+.1f}%"
        ck = self.checkpoints
        writing = None if ck is None else ck.writing_s()
        slow = (
            f"  checkpoint writing {writing:.0f} s (slow {ck.counts['slow']})"
            if writing is not None and writing > ck.slow_s
            else ""
        )
        print(
            f"learner: episode {self.episodes:,}/{self.config.episodes:,}  version "
            f"{self.learner.version:,}  {self.rates()['transitions_per_s']:,.0f} transitions/s  "
            f"actors {len(self.live)}  vs {self.test_baseline} {gap}{slow}",
            flush=True,
        )

    def lengths(self) -> tuple[np.ndarray, np.ndarray]:
        """The newest episodes' lengths and returns (at most history.CAPACITY)."""
        return self.history.recent()

    def _checkpoint_preflight(self) -> None:
        if self.checkpoints is not None:
            need = self.learner.nbytes + 16 * self.history.capacity
            self.checkpoints.preflight(need, self.episodes)

    def _final_checkpoint(self) -> None:
        """The end's checkpoint, bounded by ``checkpoint_stop_s`` (a periodic write still
        under way included): saved, or abandoned with the previous checkpoint intact."""
        t0 = time.monotonic()
        bound = self.settings.checkpoint_stop_s
        why = f" at the end (bound --checkpoint-stop-s {bound:g} s)"
        path = self.save_checkpoint(deadline=t0 + bound, why=why)
        if path is not None:
            print(f"learner: final checkpoint saved in {time.monotonic() - t0:.2f} s", flush=True)

    def save_checkpoint(
        self, wait: bool = True, deadline: float | None = None, why: str = ""
    ) -> Path | None:
        """Freeze the state here, on the loop's thread, and write it (``wait=False``: on a
        background thread); failures are reported and counted by the writer. ``wait``
        waits for a write under way first; ``deadline`` bounds both waits (see
        ``CheckpointWriter``)."""
        ck = self.checkpoints
        if ck is None:
            return None
        if ck.running():
            if not wait:
                ck.counts["busy"] += 1
                return None
            ok = ck.wait_idle(deadline, why)
            self._note_durable()
            if not ok:
                return None
        # A write that ended since the loop last looked is noted before the next one
        # replaces it as pending: else its watermarks never reach the actors.
        self._note_durable()
        lengths, returns = self.lengths()
        r = self.rates()
        acks = self.tracker.acks()  # the watermarks this checkpoint will hold
        self._pending_durable = (self._ended_writes(), acks, time.monotonic())
        result = checkpoints.freeze(
            self.config,
            self.learner,
            self.service_state(),
            lengths,
            returns,
            log={k: np.asarray(v) for k, v in self.log.items()},
            wall_time=r["wall_time"],
            updates_per_second=r["updates_per_s"],
        )
        path = ck.save(result, self.episodes, wait, deadline, why)
        self._note_durable()
        return path

    def _pressed(self) -> bool:
        """An actor's re-send buffer is half full: checkpoint now rather than let it drop
        batches a crash would then lose (the period can outlast the buffer, measured:
        128 MB at 258 batches/s of B=1024 lasts about 8 s)."""
        return self.ingest.pressure >= PRESSURE_AT and not self.checkpoints.running()

    def _ended_writes(self) -> int:
        c = self.checkpoints.counts
        return c["written"] + c["failed"] + c["withheld"] + c["abandoned"]

    def _note_durable(self) -> None:
        """Once the pending checkpoint write has ended: if it was written, its watermarks
        are what actors may forget (a failed write leaves the older ones in force)."""
        if self._pending_durable is None:
            return
        ended_before, acks, started = self._pending_durable
        if self._ended_writes() == ended_before:
            return  # still being written
        self._pending_durable = None
        now = time.monotonic()
        if self.checkpoints.last is not None:  # this write succeeded
            self.durable = acks
            # Snapshots take the new durable acks to the actors within a few hundred ms;
            # waiting at least as long as the write took also keeps the disk half idle.
            self.ingest.watch_pressure(now + max(PRESSURE_GRACE_S, now - started))
        else:  # a failing disk is retried by the period alone, not on every batch
            self.ingest.watch_pressure(math.inf)

    def summary(self) -> dict[str, Any]:
        return {
            "run": self.settings.run,
            "reason": self.finish_reason,
            "version": self.learner.version,
            "episodes": self.episodes,
            "transitions": self.transitions,
            "batches": self.batches,
            "updates": self.learner.total_updates,
            **self.rates(),
            **self._delivery(),
            "test_gap_to_greedy": self.test_gap,
            "test_baseline": self.test_baseline,
            "tests_cut_short": self.tests_cut_short,
            "tests_done": self.tests_done,
            # Sparse tables: how often the test replica was copied whole (test_table.py).
            "test_table_copies": None if self.test_table is None else self.test_table.copies,
            "loop_gap_max_s": max(self.loop_gap_max_s, self.loop_gap_s),
            "operator": self.operator.stats(),
        }
