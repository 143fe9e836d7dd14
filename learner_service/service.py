"""The central learner: transitions in over a FIFO channel, snapshots out, in one loop.

All work happens in ``LearnerService.run``'s loop, never in a Zenoh callback: transition
samples, queries, control messages and liveliness changes all arrive through pull
channels and are handled between batches. FIFO for transitions matters: when the learner
falls behind, the full channel blocks Zenoh's delivery, which (with the actors' BLOCK
congestion control) slows the actors down instead of dropping data. The subscriber is
Zenoh's advanced subscriber: it receives the actors' cached batches as history when it
(re)joins, recovers batches it missed from their caches, and reports what it could not
recover to a miss listener that the loop polls (``zenoh_missed`` in the stats, per actor).

Per batch: decode and validate (rejections are counted by reason, the table is untouched),
de-duplicate by (actor, epoch, seq) (history and recovery can repeat a batch), apply
``Learner.update``, count episodes. Snapshots are broadcast every ``snapshot_every``
updates or ``snapshot_ms`` milliseconds (at once after a synchronous actor's batch), stats
every ``stats_ms``, checkpoints every ``checkpoint_s``; the run ends after
``config.episodes`` episodes, on control/stop, or on SIGTERM, with a final snapshot
(``final``: actors stop) and a final checkpoint.
"""

from __future__ import annotations

import dataclasses
import secrets
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from fleet_wire.protocol import (
    Keys,
    WireError,
    decode_transitions,
    encode_snapshot,
    encode_stats,
    finite_or_none,
)
from fleet_wire.signals import StopFlag
from fleet_wire.snapshots import SnapshotDiffer
from fleet_wire.zsession import (
    advanced_subscriber,
    reliable_publisher,
    source_label,
    undeclare_all,
)
from gpp import evaluation as ev
from gpp.learning.learners import Learner
from gpp.problems.base import Problem
from gpp.train import TrainConfig
from learner_service import checkpoints
from learner_service.dedup import DUPLICATE, NEW, SequenceTracker
from learner_service.guards import GuardedTable, check_batch
from learner_service.history import EpisodeHistory, decimate
from learner_service.human import OperatorInput

FIFO_DEPTH = 256  # transition batches buffered before Zenoh delivery blocks
MISS_DEPTH = 1024  # miss notifications buffered (dropped beyond: they are only counted)


@dataclass
class LearnerSettings:
    """How the service runs (the learning itself is the TrainConfig)."""

    run: str = "fleet"
    snapshot_every: int = 4  # broadcast after this many updates ...
    snapshot_ms: float = 50.0  # ... or this long after a change, whichever is first
    stats_ms: float = 500.0
    checkpoint_dir: Path | None = None  # None: no checkpoints
    checkpoint_s: float = 30.0
    test_episodes: int = 100  # policy test in the stats (vs greedy) and at the end
    test_seed: int = 12345
    test_every_s: float = 5.0
    drain_s: float = 0.5  # on a stop request, keep applying what still arrives this long
    linger_s: float = 2.0  # after the final snapshot, wait this long for actors to leave
    human_bound: float = 10.0  # largest |value| of operator feedback accepted
    potential_bound: float = 1e6  # largest |Phi| of operator advice accepted
    alpha_h: float = 1.0  # step size of operator feedback: Q += alpha_h * w * value * ...
    autonomy: float | None = None  # initial w (Eq. 5.3); None: the run config's w
    max_actors: int = 256  # actor ids tracked at once (forged ids beyond it are refused)
    reward_bound: float = 1e6  # largest |r| of a transition accepted (see guards.py)
    q_bound: float = 1e12  # no Q entry leaves [-q_bound, q_bound] (clipped, counted)
    quiet: bool = False  # no periodic progress lines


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
        self.differ = SnapshotDiffer((self.S, self.A))
        # In every snapshot: actors adopt only this process's tables and final (new per
        # start, so a stale or forged sender is told apart from the learner they set up with).
        self.learner_id = secrets.randbits(63)
        self._finished = False  # query replies say final once the final broadcast went out
        self.tracker = SequenceTracker(max_actors=settings.max_actors)
        self.rejected: Counter[str] = Counter()
        # Every write into the table is checked (NaN or overflow would poison every
        # snapshot); what the guard had to fix is counted in the stats as "guarded".
        self.guarded: Counter[str] = Counter()
        if not isinstance(learner.table, GuardedTable):
            learner.table = GuardedTable(learner.table, settings.q_bound, self.guarded)
        # Samples Zenoh reported missing and could not recover, per source (the actor id
        # once a sample from that publisher has been seen, else its 'zid/eid').
        self.zenoh_missed: Counter[str] = Counter()
        self._sources: dict[str, str] = {}  # publisher 'zid/eid' -> actor id
        self.actors: dict[str, dict[str, Any]] = {}  # str(actor id) -> counters
        self.live: set[str] = set()
        self.episodes = 0
        self.transitions = 0
        self.batches = 0
        # Recent episodes plus whole-run totals: memory and checkpoints stay flat.
        self.history = EpisodeHistory.restore(
            lengths, returns, (service_state or {}).get("history")
        )
        self.episodes = self.history.count
        self.checkpoint_counts: Counter[str] = Counter()  # written, failed, withheld
        self._checkpoint_said: set[str] = set()
        self.last_checkpoint: str | None = None  # path of the last write, None if it failed
        self._writer: threading.Thread | None = None  # the background checkpoint write
        if service_state:
            self._load_state(service_state)
        self._transitions0 = self.transitions  # rates count this process's work only
        self._first_apply: float | None = None
        self._last_apply = 0.0
        self.wall0 = time.monotonic()
        self.learn_time = 0.0
        self.snap_seq = 0
        self.last_broadcast_version = -1
        self.stats_seq = 0
        self.test_gap: float | None = None
        self.finish_reason = ""
        self.log: dict[str, list[float]] = {"episode": [], "version": [], "transitions": []}
        self._start = ev.start_states(problem, settings.test_episodes, settings.test_seed)
        self._greedy = ev.run_policy(
            problem, ev.greedy_policy, self._start, name="greedy", seed=settings.test_seed
        )
        self.operator = OperatorInput(
            problem,
            learner,
            self._actor_index,
            w=config.w if settings.autonomy is None else settings.autonomy,
            value_bound=settings.human_bound,
            potential_bound=settings.potential_bound,
            alpha_h=settings.alpha_h,
            policy_test=self._operator_test,
            stop=self.stop.set,
        )
        self._operator_news = False
        self._learned_length: float | None = None

    def _actor_index(self, actor: int) -> int | None:
        info = self.actors.get(str(int(actor)))
        return None if info is None else int(info["index"])

    # -- state carried in checkpoints ---------------------------------------------------------
    def service_state(self) -> dict[str, Any]:
        return {
            "run": self.settings.run,
            "episodes": self.episodes,
            "transitions": self.transitions,
            "batches": self.batches,
            "rejected": dict(self.rejected),
            "dedup": self.tracker.state_dict(),
            "actors": self.actors,
            "history": self.history.totals(),
        }

    def _load_state(self, st: dict[str, Any]) -> None:
        self.transitions = int(st.get("transitions", 0))
        self.batches = int(st.get("batches", 0))
        self.rejected.update(st.get("rejected", {}))
        self.tracker.load_state_dict(st.get("dedup", []))
        self.actors = {str(k): dict(v) for k, v in st.get("actors", {}).items()}

    # -- declarations -------------------------------------------------------------------------
    def _declare(self) -> None:
        s, k = self.session, self.keys
        # Advanced subscriber: history from actors already publishing (or that appear
        # later), recovery of missed batches from their caches; the tracker de-duplicates.
        self.sub = advanced_subscriber(s, k.transitions_all, zenoh.handlers.FifoChannel(FIFO_DEPTH))
        self.miss = self.sub.sample_miss_listener(zenoh.handlers.FifoChannel(MISS_DEPTH))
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
        self.pub = reliable_publisher(s, k.policy)
        self.stats_pub = reliable_publisher(s, k.stats("learner", 0))
        self.token = s.liveliness().declare_token(k.alive("learner", 0))

    def _undeclare(self) -> None:
        undeclare_all(
            self,
            (
                "token",
                "alive_sub",
                "control",
                "human_sub",
                "queryable",
                "miss",  # before its advanced subscriber, both before the session closes
                "sub",
                "pub",
                "stats_pub",
            ),
        )

    # -- the loop -----------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        self._checkpoint_preflight()
        self._declare()
        st = self.settings
        now = time.monotonic()
        next_stats = now
        next_ckpt = now + st.checkpoint_s
        next_test = now
        next_progress = now + 10.0
        updates_since = 0
        changed_at: float | None = None
        try:
            self._broadcast()  # version 0 (or the resumed one) for actors already waiting
            while True:
                if self.episodes >= self.config.episodes:
                    self.finish_reason = f"{self.config.episodes:,} episodes done"
                    break
                if self.stop:
                    self.finish_reason = f"stopped ({self.stop.reason})"
                    self._drain_after_stop()
                    break
                applied, sync = self._drain(32)
                if applied:
                    updates_since += applied
                    changed_at = changed_at or time.monotonic()
                self._serve_queries()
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
                if now >= next_test:
                    self._policy_test()
                    next_test = now + st.test_every_s
                if now >= next_stats or self._operator_news:
                    self._publish_stats()
                    next_stats = now + st.stats_ms / 1000
                if now >= next_progress and not st.quiet:
                    self._progress()
                    next_progress = now + 10.0
                if st.checkpoint_dir is not None and now >= next_ckpt:
                    self.save_checkpoint(wait=False)  # written off the loop
                    next_ckpt = now + st.checkpoint_s
                if not applied:
                    time.sleep(0.0005)
            self._finished = True
            self._broadcast(final=True)
            self._policy_test()
            self._poll_misses()
            self._publish_stats(done=True)
            if st.checkpoint_dir is not None:
                self.save_checkpoint()
            self._linger()
        finally:
            self._undeclare()
        return self.summary()

    def _drain(self, limit: int) -> tuple[int, bool]:
        """Apply up to ``limit`` waiting batches; returns (applied, any synchronous)."""
        applied, sync = 0, False
        for _ in range(limit):
            sample = self.sub.try_recv()
            if sample is None:
                break
            self._note_source(sample)
            ok, is_sync = self._apply(str(sample.key_expr), sample.payload.to_bytes())
            applied += ok
            sync |= is_sync and ok
            if self.episodes >= self.config.episodes:
                break
        return applied, sync

    def _note_source(self, sample: zenoh.Sample) -> None:
        """Remember which actor a publisher belongs to (miss reports name publishers)."""
        info = sample.source_info
        if info is None:
            return
        label = source_label(info.source_id)
        if label not in self._sources:
            actor = self.keys.actor_of(str(sample.key_expr))
            if actor is not None:
                self._sources[label] = str(actor)

    def _poll_misses(self) -> None:
        """Count Zenoh's miss reports (samples its recovery could not get back)."""
        while (miss := self.miss.try_recv()) is not None:
            label = source_label(miss.source)
            who = self._sources.get(label, label)
            self.zenoh_missed[who] += int(miss.nb)
            if sum(self.zenoh_missed.values()) <= 10 * int(miss.nb):  # do not flood the log
                print(
                    f"learner: zenoh reports {miss.nb} batches from {who} missed for good",
                    file=sys.stderr,
                )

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
        # At the id cap a new id is refused before decoding: decoding costs about 250 us,
        # which let 20,000 forged ids stall the loop.
        kid = self.keys.actor_of(key)
        if kid is not None and self.tracker.full and not self.tracker.knows(kid):
            self._reject(WireError("header", f"actor_cap: actor {kid}"), key, "actor_cap")
            return False, False
        try:
            msg = decode_transitions(payload, self.S, self.A)
            if self.keys.actor_of(key) != msg.actor:
                raise WireError("key_mismatch", f"key {key} carries actor {msg.actor}")
        except WireError as exc:
            self._reject(exc, key)
            return False, False
        why = check_batch(msg, self.settings.reward_bound)
        if why is not None:
            bound = self.settings.reward_bound
            self._reject(WireError("value_range", f"{why}: a reward beyond ±{bound:g}"), key, why)
            return False, False
        # The tracker decides before an actor entry exists: refused ids leave no trace.
        verdict = self.tracker.admit(msg.actor, msg.epoch, msg.seq)
        aid = str(msg.actor)
        if verdict == DUPLICATE:
            if aid in self.actors:
                self.actors[aid]["duplicates"] += 1
            return False, False
        if verdict != NEW:
            self._reject(
                WireError(
                    "header", f"{verdict}: actor {msg.actor} epoch {msg.epoch} seq {msg.seq}"
                ),
                key,
                verdict,
            )
            return False, False
        info = self.actors.get(aid)
        if info is None:
            info = self.actors[aid] = {
                "index": len(self.actors),
                "batches": 0,
                "transitions": 0,
                "episodes": 0,
                "duplicates": 0,
            }
        lag = self.learner.version - msg.version
        t0 = time.perf_counter()
        try:
            self.learner.update(msg.batch, actor=int(info["index"]))
        except Exception as exc:  # never let one batch take the learner down
            self._reject(WireError("apply_error", f"{type(exc).__name__}: {exc}"), key)
            return False, False
        self.learn_time += time.perf_counter() - t0
        if self._first_apply is None:  # rates start at the first batch, not at start-up
            self._first_apply = time.monotonic() - (time.perf_counter() - t0)
        self._last_apply = time.monotonic()
        n = len(msg.batch)
        self.batches += 1
        self.transitions += n
        self.episodes += msg.episodes
        if msg.episodes:
            self.history.add(msg.lengths, msg.returns)
        info["batches"] += 1
        info["transitions"] += n
        info["episodes"] += msg.episodes
        info.update(epoch=msg.epoch, seq=msg.seq, version=msg.version, lag=lag)
        info["newest"] = msg.newest
        return True, msg.sync

    def _reject(self, exc: WireError, key: str, reason: str | None = None) -> None:
        # ``reason`` names refusals of learner_service (dedup, guards) that are not in
        # fleet_wire's REJECT_REASONS; the counter and the log line use it.
        reason = reason or exc.reason
        self.rejected[reason] += 1
        total = sum(self.rejected.values())
        if total <= 10 or total % 1000 == 0:  # say so, without flooding the log
            detail = str(exc) if reason == exc.reason else str(exc).split(": ", 1)[1]
            print(f"learner: rejected a batch on {key}: {detail} ({total} so far)", file=sys.stderr)

    # -- snapshots ----------------------------------------------------------------------------
    def _meta(self) -> dict[str, Any]:
        return {
            "episodes": self.episodes,
            "updates": self.learner.total_updates,
            "acks": self.tracker.acks(),
            "learner_id": self.learner_id,
        }

    def _broadcast(self, final: bool = False) -> None:
        q = self.learner.table.view()
        msg = self.differ.broadcast(q, self.learner.version, **self._meta())
        msg.final, msg.seq = final, self.snap_seq
        self.snap_seq += 1
        self.pub.put(encode_snapshot(msg))
        self.last_broadcast_version = self.learner.version

    def _serve_queries(self) -> None:
        while (query := self.queryable.try_recv()) is not None:
            try:
                msg = self.differ.reply(
                    self.learner.table.view(), self.learner.version, **self._meta()
                )
                msg.config, msg.seq = config_dict(self.config), self.snap_seq
                msg.final = self._finished
                query.reply(self.keys.policy_latest, encode_snapshot(msg))
            except zenoh.ZError as exc:
                print(f"learner: query reply failed: {exc}", file=sys.stderr)
            finally:
                query.drop()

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

    def _operator_test(self) -> dict[str, Any]:
        """A policy test on request: learned vs greedy on the fixed test episodes."""
        self._policy_test()
        return {
            "version": self.learner.version,
            "episodes": self.settings.test_episodes,
            "gap_to_greedy": finite_or_none(self.test_gap) if self.test_gap is not None else None,
            "learned_length": self._learned_length,
            "greedy_length": float(self._greedy.length[self._greedy.completed].mean())
            if self._greedy.completed.any()
            else None,
            "t": time.time(),
        }

    def _poll_liveliness(self) -> None:
        while (sample := self.alive_sub.try_recv()) is not None:
            ident = str(sample.key_expr).rsplit("/", 1)[-1]
            if sample.kind == zenoh.SampleKind.PUT:
                if ident not in self.live:
                    self.live.add(ident)
                    print(f"learner: actor {ident} joined ({len(self.live)} live)", flush=True)
            elif ident in self.live:
                self.live.discard(ident)
                print(f"learner: actor {ident} left ({len(self.live)} live)", flush=True)

    def _linger(self) -> None:
        """Give actors that got the final snapshot time to leave while the router is up."""
        deadline = time.monotonic() + self.settings.linger_s
        while self.live and time.monotonic() < deadline:
            self._serve_queries()
            self._poll_liveliness()
            time.sleep(0.01)

    # -- stats, tests, checkpoints ------------------------------------------------------------
    def _policy_test(self) -> None:
        learned = ev.run_policy(
            self.problem,
            ev.table_policy(self.learner.table.view()),
            self._start,
            name="learned",
            seed=self.settings.test_seed,
        )
        both = learned.completed & self._greedy.completed
        self._learned_length = (
            float(learned.length[learned.completed].mean()) if learned.completed.any() else None
        )
        if both.any():
            self.test_gap = float(
                learned.length[both].mean() / self._greedy.length[both].mean() - 1.0
            )

    def rates(self) -> dict[str, float]:
        wall = max(time.monotonic() - self.wall0, 1e-9)
        if self._first_apply is None:
            busy = 1e-9
        else:  # first to last applied batch: start-up and the final linger do not count
            busy = max(self._last_apply - self._first_apply, 1e-9)
        return {
            "wall_time": wall,
            "transitions_per_s": self.transitions_new / busy,
            "updates_per_s": self.transitions_new / self.learn_time if self.learn_time else 0.0,
        }

    @property
    def transitions_new(self) -> int:
        return self.transitions - self._transitions0

    def _delivery(self) -> dict[str, Any]:
        """Per-actor counts and delivery figures shared by the stats and the summary."""
        return {
            "actors": {
                k: {**v, "gaps": self.tracker.gaps_of(int(k))} for k, v in self.actors.items()
            },
            "rejected": dict(self.rejected),
            "guarded": dict(self.guarded),
            "duplicates": self.tracker.duplicates,
            "gaps": self.tracker.gaps,
            "zenoh_missed": dict(self.zenoh_missed),
            "checkpoints": dict(self.checkpoint_counts),
            "last_checkpoint": self.last_checkpoint,
            "snapshots_full": self.differ.full_sent,
            "snapshots_delta": self.differ.delta_sent,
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
            "operator": self.operator.stats(),
        }
        self._operator_news = False
        self.stats_pub.put(encode_stats("learner", 0, self.stats_seq, values))
        self.stats_seq += 1
        self.log["episode"].append(float(self.episodes))
        self.log["version"].append(float(self.learner.version))
        self.log["transitions"].append(float(self.transitions))
        decimate(self.log)

    def _progress(self) -> None:
        gap = "-" if self.test_gap is None else f"{100 * self.test_gap:+.1f}%"
        print(
            f"learner: episode {self.episodes:,}/{self.config.episodes:,}  version "
            f"{self.learner.version:,}  {self.rates()['transitions_per_s']:,.0f} transitions/s  "
            f"actors {len(self.live)}  vs greedy {gap}",
            flush=True,
        )

    def lengths(self) -> tuple[np.ndarray, np.ndarray]:
        """The newest episodes' lengths and returns (at most history.CAPACITY)."""
        return self.history.recent()

    def _checkpoint_note(self, key: str, line: str) -> None:
        """One line per kind of checkpoint trouble, then every 10th occurrence."""
        n = self.checkpoint_counts[key]
        if key not in self._checkpoint_said or n % 10 == 0:
            self._checkpoint_said.add(key)
            print(f"learner: {line} ({key} {n}); learning continues", file=sys.stderr, flush=True)

    def _checkpoint_preflight(self) -> None:
        """Say at start-up what will go wrong with checkpoints (the run starts anyway)."""
        d = self.settings.checkpoint_dir
        if d is None:
            return
        need = self.learner.nbytes + 16 * self.history.capacity
        for line in checkpoints.preflight(d, need, self.episodes):
            print(f"learner: {line}", file=sys.stderr, flush=True)

    def save_checkpoint(self, wait: bool = True) -> Path | None:
        """Write a checkpoint; a failure (disk full, read-only, a more-trained checkpoint
        in the way) is reported and counted, never raised: the run is worth more than
        one checkpoint, and the next attempt may succeed.

        The state is copied here, on the loop's thread; ``wait=False`` compresses and
        writes it on a background thread (the loop goes on; one write at a time, a period
        that finds the previous write still running is skipped and counted as ``busy``)."""
        writer = self._writer
        if writer is not None and writer.is_alive():
            if not wait:
                self.checkpoint_counts["busy"] += 1
                return None
            writer.join()
        lengths, returns = self.lengths()
        r = self.rates()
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
        if wait:
            return self._write_checkpoint(result, self.episodes)
        self._writer = threading.Thread(
            target=self._write_checkpoint, args=(result, self.episodes), daemon=True
        )
        self._writer.start()
        return None

    def _write_checkpoint(self, result, episodes: int) -> Path | None:
        path = checkpoints.checkpoint_path(self.settings.checkpoint_dir)
        try:
            checkpoints.write(path, result, episodes)
        except checkpoints.CheckpointError as exc:
            self.last_checkpoint = None
            self.checkpoint_counts["withheld"] += 1
            self._checkpoint_note("withheld", str(exc))
            return None
        except OSError as exc:
            self.last_checkpoint = None
            self.checkpoint_counts["failed"] += 1
            self._checkpoint_note(
                "failed", f"checkpoint not written to '{path}': {exc.strerror or exc}"
            )
            return None
        self.checkpoint_counts["written"] += 1
        self.last_checkpoint = str(path)
        return path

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
            "operator": self.operator.stats(),
        }
