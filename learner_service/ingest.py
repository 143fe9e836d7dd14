"""Transition batches in: decode, validate, de-duplicate, apply, and count.

Per batch, in order, each step refusing with a counted reason and leaving the table
untouched: a new actor id at the tracker's cap is refused before decoding (decoding costs
about 250 us, which let 20,000 forged ids stall the loop); the payload is decoded against
the table's shape and its key; rewards beyond the bound are refused (guards.py); the
(actor, epoch, seq) tracker de-duplicates (history and recovery can repeat a batch) and
refuses sequence numbers outside its window; then ``Learner.update`` applies it.

The counters here (per actor, per reason, episodes with their bounded history) are what
the learner's stats, summary and checkpoints report.
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from typing import Any

import zenoh

from fleet_wire.protocol import Keys, WireError, decode_transitions
from fleet_wire.zsession import source_label
from gpp.learning.learners import Learner
from learner_service.dedup import DUPLICATE, NEW, SequenceTracker
from learner_service.guards import GuardedTable, check_batch
from learner_service.history import EpisodeHistory

# Publishers remembered (their 'zid/eid' -> actor id, for naming Zenoh's miss reports),
# per tracked actor id: every actor restart is a new publisher, and a hostile identity can
# declare publishers without end. Beyond the cap the oldest is forgotten (its later misses,
# if any, are reported under its 'zid/eid'), and counted.
SOURCES_PER_ACTOR = 4
# Names under which Zenoh misses are counted, beyond which they go under OTHER (counted
# still, so nothing missed goes unreported): unknown publishers must not grow the stats.
OTHER = "other"


class Ingest:
    """Everything the learner does with one transition sample, and what it counted."""

    def __init__(
        self,
        keys: Keys,
        learner: Learner,
        *,
        reward_bound: float,
        q_bound: float,
        max_actors: int,
        history: EpisodeHistory,
    ):
        self.keys, self.learner = keys, learner
        self.S, self.A = learner.n_states, learner.n_actions
        self.reward_bound = reward_bound
        self.tracker = SequenceTracker(max_actors=max_actors)
        self.rejected: Counter[str] = Counter()
        # The fullest re-send buffer a batch reported (TransitionBatch.pressure) since
        # ``watch_pressure``; batches applied before ``_pressure_from`` are not counted.
        self.pressure = 0.0
        self._pressure_from = 0.0
        # Every write into the table is checked (NaN or overflow would poison every
        # snapshot); what the guard had to fix is counted in the stats as "guarded".
        self.guarded: Counter[str] = Counter()
        if not isinstance(learner.table, GuardedTable):
            learner.table = GuardedTable(learner.table, q_bound, self.guarded)
        # Samples Zenoh reported missing and could not recover, per source (the actor id
        # once a sample from that publisher has been seen, else its 'zid/eid').
        self.zenoh_missed: Counter[str] = Counter()
        self._sources: dict[str, str] = {}  # publisher 'zid/eid' -> actor id, oldest first
        self.max_sources = SOURCES_PER_ACTOR * max_actors
        self.max_missed_names = max_actors + 1
        # What the caps above refused or forgot (the stats report it as "capped").
        self.capped: Counter[str] = Counter()
        self.actors: dict[str, dict[str, Any]] = {}  # str(actor id) -> counters
        self.history = history  # recent episodes plus whole-run totals: memory stays flat
        self.episodes = history.count
        self.transitions = 0
        self.batches = 0
        self.after_end = 0  # batches that arrived after the end (not applied)
        self.learn_time = 0.0
        self.first_apply: float | None = None
        self.last_apply = 0.0

    # -- state carried in checkpoints ---------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "episodes": self.episodes,
            "transitions": self.transitions,
            "batches": self.batches,
            "rejected": dict(self.rejected),
            "dedup": self.tracker.state_dict(),
            "actors": self.actors,
            "history": self.history.totals(),
            # Whole-run figures too, so a resumed learner's stats continue, not restart.
            "guarded": dict(self.guarded),
            "zenoh_missed": dict(self.zenoh_missed),
            "capped": dict(self.capped),
            "after_end": self.after_end,
        }

    def load_state(self, st: dict[str, Any]) -> None:
        self.transitions = int(st.get("transitions", 0))
        self.batches = int(st.get("batches", 0))
        self.rejected.update(st.get("rejected", {}))
        self.tracker.load_state_dict(st.get("dedup", []))
        self.actors = {str(k): dict(v) for k, v in st.get("actors", {}).items()}
        for name in ("guarded", "zenoh_missed", "capped"):  # absent in older checkpoints
            getattr(self, name).update({str(k): int(v) for k, v in st.get(name, {}).items()})
        self.after_end = int(st.get("after_end", 0))

    def actor_index(self, actor: int) -> int | None:
        info = self.actors.get(str(int(actor)))
        return None if info is None else int(info["index"])

    # -- one sample ---------------------------------------------------------------------------
    def apply(self, key: str, payload: bytes) -> tuple[bool, bool]:
        """Learn from one batch if it passes every check; returns (applied, synchronous)."""
        kid = self.keys.actor_of(key)
        if kid is not None and self.tracker.full and not self.tracker.knows(kid):
            self.reject(WireError("header", f"actor_cap: actor {kid}"), key, "actor_cap")
            return False, False
        try:
            msg = decode_transitions(payload, self.S, self.A)
            if kid != msg.actor:
                raise WireError("key_mismatch", f"key {key} carries actor {msg.actor}")
        except WireError as exc:
            self.reject(exc, key)
            return False, False
        why = check_batch(msg, self.reward_bound)
        if why is not None:
            bound = self.reward_bound
            self.reject(WireError("value_range", f"{why}: a reward beyond ±{bound:g}"), key, why)
            return False, False
        # The tracker decides before an actor entry exists: refused ids leave no trace.
        verdict = self.tracker.admit(msg.actor, msg.epoch, msg.seq, msg.floor)
        aid = str(msg.actor)
        if verdict == DUPLICATE:
            if aid in self.actors:
                self.actors[aid]["duplicates"] += 1
            return False, False
        if verdict != NEW:
            detail = f"{verdict}: actor {msg.actor} epoch {msg.epoch} seq {msg.seq}"
            self.reject(WireError("header", detail), key, verdict)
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
            self.reject(WireError("apply_error", f"{type(exc).__name__}: {exc}"), key)
            return False, False
        self.learn_time += time.perf_counter() - t0
        if self.first_apply is None:  # rates start at the first batch, not at start-up
            self.first_apply = time.monotonic() - (time.perf_counter() - t0)
        self.last_apply = time.monotonic()
        if msg.pressure > self.pressure and self.last_apply >= self._pressure_from:
            self.pressure = msg.pressure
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

    def watch_pressure(self, start: float) -> None:
        """Forget the pressure reported so far and count it again from ``start``
        (``time.monotonic()``; inf: not at all): batches sent before a sender learned of
        the newest checkpoint still report the buffer it has since emptied."""
        self.pressure, self._pressure_from = 0.0, start

    def reject(self, exc: WireError, key: str, reason: str | None = None) -> None:
        # ``reason`` names refusals of learner_service (dedup, guards) that are not in
        # fleet_wire's REJECT_REASONS; the counter and the log line use it.
        reason = reason or exc.reason
        self.rejected[reason] += 1
        total = sum(self.rejected.values())
        if total <= 10 or total % 1000 == 0:  # say so, without flooding the log
            detail = str(exc) if reason == exc.reason else str(exc).split(": ", 1)[1]
            print(f"learner: rejected a batch on {key}: {detail} ({total} so far)", file=sys.stderr)

    # -- where samples come from ----------------------------------------------------------------
    def note_source(self, sample: zenoh.Sample) -> None:
        """Remember which actor a publisher belongs to (miss reports name publishers)."""
        info = sample.source_info
        if info is None:
            return
        label = source_label(info.source_id)
        if label not in self._sources:
            actor = self.keys.actor_of(str(sample.key_expr))
            if actor is not None:
                while len(self._sources) >= self.max_sources:
                    del self._sources[next(iter(self._sources))]
                    self.capped["sources_forgotten"] += 1
                self._sources[label] = str(actor)

    def count_miss(self, miss) -> None:
        """One of Zenoh's miss reports (samples its recovery could not get back)."""
        label = source_label(miss.source)
        who = self._sources.get(label, label)
        if who not in self.zenoh_missed and len(self.zenoh_missed) >= self.max_missed_names:
            who = OTHER
            self.capped["missed_names"] += 1
        self.zenoh_missed[who] += int(miss.nb)
        if sum(self.zenoh_missed.values()) <= 10 * int(miss.nb):  # do not flood the log
            print(
                f"learner: zenoh reports {miss.nb} batches from {who} missed for good",
                file=sys.stderr,
            )

    def delivery(self) -> dict[str, Any]:
        """Per-actor counts and delivery figures (the stats and the summary share them)."""
        return {
            "actors": {
                k: {
                    **v,
                    "gaps": self.tracker.gaps_of(int(k)),
                    "sender_dropped": self.tracker.dropped_of(int(k)),
                }
                for k, v in self.actors.items()
            },
            "sender_dropped": self.tracker.dropped,
            "rejected": dict(self.rejected),
            "guarded": dict(self.guarded),
            "duplicates": self.tracker.duplicates,
            "gaps": self.tracker.gaps,
            "zenoh_missed": dict(self.zenoh_missed),
            "after_end": self.after_end,
            "capped": dict(self.capped),
        }
