"""A rollout actor: ``gpp.loop.RolloutLoop`` with a Zenoh sink and a Zenoh policy source.

Start-up: ask the learner's queryable (``policy/latest``) for the run config and the
newest snapshot, so that actor and learner build the same problem and behaviour policy,
and learn this actor id's last epoch (a restarted actor takes the next one, so its batch
numbers and episode ids cannot collide with its previous life).

Loop: adopt the newest snapshot from a latest-wins channel (RingChannel), make one
vectorised decision in B episodes, and every ``update_every`` steps publish the batch,
tagged (actor, epoch, seq), reliably with BLOCK congestion control, through Zenoh's
advanced publisher: it keeps the last ``cache`` batches (16 by default), so a learner that
(re)joins while this actor runs receives them as history; the learner de-duplicates by the
tag. What matters more is the actor's own re-send buffer below.

Exactly-once through a learner crash: a batch is safe only once a checkpoint holds it, so
the actor keeps every batch above the ``durable`` watermark that snapshots carry (the
acks of the learner's newest checkpoint written), at most ``unacked_mb`` of them. Each
batch says how full that buffer is (``pressure``), and the learner checkpoints early when
one is half full, so a checkpoint period longer than the buffer lasts does not drop; beyond
the bound the oldest is dropped on purpose, counted (``dropped_unacked``) and announced in every
later batch's ``floor``, so the learner writes it off as dropped rather than a gap. When
the learner comes back (its liveliness token returns, or a snapshot from another learner
process appears) the actor asks its queryable where it stands and re-sends every kept
batch above that learner's ack: batches applied after its last checkpoint died with it and
are applied again; ones it already holds are recognised as duplicates. In ``sync`` mode the
actor then waits until a snapshot acknowledges that batch, so it acts exactly as the
single-process trainer's rollout does (see docs/protocol.md, "Synchronous mode").

Exploration schedules (pi_3, linear) are indexed by the learning episode e. In a fleet
every actor sees only its own episodes, so the actor shifts its episode index by the
episodes the others have contributed (``ScheduleShift``); with one actor the shift is 0.

Operator control (``control/**``, re-validated here): ``pause`` makes the actor publish
what it holds and then idle (still adopting snapshots and reporting stats) until
``resume``; ``explore`` replaces the behaviour policy's greedy probability (the thesis's
epsilon; a schedule becomes that constant) and/or pi_3's eta; ``stop`` ends the actor as
SIGTERM does. The current settings are in the actor's stats (paused, greedy_prob, eta).

With ``spool`` (``--spool DIR``) the kept batches are also files in ``DIR/actor<id>/``
(actors/spool.py): an actor restarted with the same id takes an epoch above the spooled
ones and re-sends them under their own tags above the learner's ack, so a SIGKILL of the
actor no longer loses what only it held.

On SIGTERM the actor finishes its step, publishes what it holds, waits (briefly) for the
learner to acknowledge it, and exits 0.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from actors import DEFAULT_MAX_INFLIGHT, DEFAULT_UNACKED_MB
from actors.samples import Reservoir
from actors.spool import Spool
from fleet_wire.adapters import fetch_latest
from fleet_wire.protocol import (
    Explore,
    Keys,
    Pause,
    Resume,
    SnapshotMessage,
    Stats,
    Stop,
    TransitionBatch,
    WireError,
    decode_control,
    decode_snapshot,
    decode_transitions,
    encode_stats,
    encode_transitions,
)
from fleet_wire.signals import StopFlag
from fleet_wire.snapshots import SnapshotAssembler
from fleet_wire.zsession import (
    DEFAULT_CACHE,
    DEFAULT_HEARTBEAT_S,
    advanced_publisher,
    reliable_publisher,
    undeclare_all,
)
from gpp.evaluation import CutShort, stop_hook
from gpp.learning.learners import PolicySnapshot
from gpp.loop import RolloutLoop
from gpp.rollout import FinishedEpisodes
from gpp.train import TrainConfig, build_policy, build_rollout, make_config, make_problem
from gpp.transitions import Transitions

# Rows each of the actor's per-event samples keeps (actors/samples.py).
SAMPLE_ROWS = 4096

# A query returns at the first reply (or at once when no learner is there); the timeout
# only bounds a learner that is slow to answer. A keyframe of a 10M-entry sparse table
# (114 MiB) took over 1 s to build and send on a loaded machine: with a 1 s timeout the
# actor asked again and again and never received one.
REPLY_TIMEOUT_S = 30.0
EPISODE_EPOCH_SHIFT = 28  # episode ids of epoch e start at e << 28 (below the 2**40 key limit)
DRAIN_ROUNDS = 4  # an exiting actor waits for acknowledgements at most this many flush_s
REFILL_S = 2.0  # an ack stuck this long below what we sent, while snapshots come: a hole
# An ack that has not moved for this long does not hold the window shut (``_window_full``).
ACK_STALL_S = 1.0
WINDOW_POLL_S = 0.0005  # the wait of one loop turn while the window is full
REFILL_MAX_S = 30.0  # the wait doubles after each refill the ack did not follow, up to this
REFILL_BURST = 512  # batches re-sent per refill


class ActorError(RuntimeError):
    """The actor cannot run (no learner, config mismatch); one line, exit 1."""


@dataclass
class ActorSettings:
    run: str = "fleet"
    actor_id: int = 0
    batch: int | None = None  # None: the run config's batch
    seed: int | None = None  # None: the run config's seed + actor id
    sync: bool = False
    max_batches: int | None = None  # stop after this many batches (tests, benchmarks)
    wait_s: float = 30.0  # how long to wait for the learner at start and after it left
    stats_ms: float = 500.0
    flush_s: float = 2.0  # on exit, wait this long for the learner's acknowledgement
    sync_timeout_s: float = 2.0  # in sync mode, re-query the learner after this long
    cache: int = DEFAULT_CACHE  # batches the advanced publisher keeps for the learner
    heartbeat_s: float = DEFAULT_HEARTBEAT_S  # its miss-detection heartbeat period
    unacked_mb: float = DEFAULT_UNACKED_MB  # batches kept until a checkpoint holds them
    # Batches sent and not yet applied (per the learner's acks) before the actor waits,
    # still adopting snapshots, instead of blocking in a put on a full learner; 0: no
    # window. See ``_window_full``.
    max_inflight: int = DEFAULT_MAX_INFLIGHT
    spool: str | None = None  # a folder for them that outlives the process (actors/spool.py)
    spool_sync: bool = False  # fsync every spooled batch before it is sent (survives the host)


class ScheduleShift:
    """The behaviour policy with its episode index moved to the fleet's episode count."""

    def __init__(self, inner, episode_offset: int):
        self.inner, self.offset, self.shift = inner, int(episode_offset), 0

    def _e(self, episode: np.ndarray) -> np.ndarray:
        return episode - self.offset + self.shift

    def act(self, q, s, state, episode, rng):
        return self.inner.act(q, s, state, self._e(episode), rng)

    def greedy_prob(self, episode):
        return self.inner.greedy_prob(self._e(np.asarray(episode)))


class Actor:
    """One actor process's work; ``run()`` returns its summary."""

    def __init__(
        self,
        settings: ActorSettings,
        session: zenoh.Session,
        stop: StopFlag | None = None,
        check_config: Callable[[TrainConfig], None] | None = None,
    ):
        self.settings, self.session = settings, session
        self.keys = Keys(settings.run)
        self.id = int(settings.actor_id)
        self.stop = stop if stop is not None else StopFlag(install=False)
        self.check_config = check_config
        self.assembler = SnapshotAssembler(in_place=True)
        self.seq = 0
        self.sent_batches = self.sent_transitions = self.sent_bytes = 0
        self.acked = -1
        self.newest = -1
        self.final = False
        self.learner_present = True
        self.bad_snapshots = 0
        self.adopted = 0
        self.resyncs = 0
        self.exit_reason = ""
        # Per adoption: snapshot publish -> adoption (s), the seconds since the channel was
        # last polled, and 1 if it was a link (a delta), 0 for a keyframe: a keyframe of a
        # large table costs its decode once, at a join or a resync; links are the steady
        # state. A fourth column is 1 for a link published before the actor had finished
        # adopting the keyframe it fetched (a join or a resync): such a link waited for
        # that decode, not for the wire or the loop. A bounded sample (actors/samples.py),
        # so days of adoptions stay flat.
        self.adoptions = Reservoir(SAMPLE_ROWS, width=4)
        self._synced_at = 0.0  # wall clock (the clock of msg.sent) of the last resync
        self.recent_latency: deque[float] = deque(maxlen=1000)  # for the stats' p50
        self.keyframe_adoption_max: float | None = None  # exact: keyframes are few
        self.put_s = Reservoir(SAMPLE_ROWS)  # seconds each batch's put took
        self.window_waits = 0  # loop turns spent waiting for the in-flight window
        self.window_wait_s = 0.0
        self.window_stalled = 0  # steps taken with a full window because the ack stalled
        self.inflight_max = 0  # most batches sent and unapplied, right after a put
        self._share_mark: tuple[float, float] | None = None  # (time, wait) at the last stats
        self.paused = False
        self.control_rejected = 0
        self.explore_source = "config"
        # Sent batches no checkpoint holds yet: (seq, payload, sent at), oldest first.
        self.unacked: deque[tuple[int, bytes, float]] = deque()
        self.unacked_bytes = 0
        self.durable = -1  # last seq of this epoch the learner's newest checkpoint holds
        self.floor = 0  # oldest seq still re-sendable (what was below it was dropped)
        self.dropped_unacked = 0  # batches dropped from the full buffer before a checkpoint
        self.resent = 0  # batches re-sent to a learner that came back
        self.rejoins = 0  # times a (re)started learner was found and caught up
        self._rejoin = False  # the learner came back: find out where it stands, re-send
        self._next_rejoin = 0.0
        self._suspect_at = 0.0  # when snapshots of another learner process were last probed
        self._ack_moved = self._adopted_at = 0.0  # when the ack last rose; a snapshot came
        self.refills = 0  # times a hole below the learner's ack was re-sent
        self._refill_wait = REFILL_S  # doubles while refills do not move the ack
        self.spool: Spool | None = None  # opened by run()
        # Earlier lives' kept batches (epoch -> [(seq, payload)]): re-sent, then forgotten
        # once a checkpoint holds them.
        self.spooled: dict[int, list[tuple[int, bytes]]] = {}
        self.spool_resent = 0

    # -- start-up -----------------------------------------------------------------------------
    def _wait_for_learner(self) -> SnapshotMessage:
        deadline = time.monotonic() + self.settings.wait_s
        said = False
        while True:
            msg = fetch_latest(
                self.session, self.keys, timeout=REPLY_TIMEOUT_S, who=f"actor {self.id}"
            )
            if msg is not None and msg.config is not None:
                return msg
            if self.stop:
                raise _Stopped
            if time.monotonic() > deadline:
                raise ActorError(
                    f"no learner answered on {self.keys.policy_latest} within "
                    f"{self.settings.wait_s:g} s"
                )
            if not said:
                print(f"actor {self.id}: waiting for the learner of run '{self.keys.run}'")
                said = True
            time.sleep(0.2)

    def _setup(self, reply: SnapshotMessage) -> None:
        config = make_config(reply.config, where=" in the learner's run config")
        if self.check_config is not None:
            self.check_config(config)
        self.config = config
        st = self.settings
        # Above the spool's epochs too: a learner resumed from an older checkpoint may not
        # know the last life, whose batches are re-sent under their own epoch.
        epochs = [e for a, e, _ in reply.acks if a == self.id] + list(self.spooled)
        self.epoch = max(epochs) + 1 if epochs else 0
        self.problem = make_problem(config.problem, config.overrides)
        if reply.shape != (self.problem.n_states, self.problem.n_actions):
            raise ActorError(f"learner's table is {reply.shape}, problem has another size")
        offset = self.epoch << EPISODE_EPOCH_SHIFT
        self.policy = ScheduleShift(build_policy(config, self.problem), offset)
        self.batch_size = st.batch or config.batch
        self.seed = config.seed + self.id if st.seed is None else st.seed
        q = self.assembler.apply(reply)
        self._synced_at = time.time()
        self.rollout = build_rollout(
            config,
            self.problem,
            self.policy,
            batch=self.batch_size,
            seed=self.seed,
            snapshot=PolicySnapshot(reply.version, q, {}),
            episode_offset=offset,
        )
        self.newest = reply.version
        self._note(reply)
        # A new epoch has nothing in flight: its ack (-1) is current, not stalled, so the
        # in-flight window holds from the first batch on.
        self._ack_moved = time.monotonic()
        self._adopt_operator(reply)

    # -- snapshots ----------------------------------------------------------------------------
    def _note(self, msg: SnapshotMessage) -> None:
        """Bookkeeping every snapshot message carries: acks, the fleet's episode count."""
        for a, e, s in msg.acks:
            if a == self.id and e == self.epoch and s > self.acked:
                self.acked, self._ack_moved = s, time.monotonic()
                self._refill_wait = REFILL_S
        for a, e, s in msg.durable:
            if a == self.id and e == self.epoch and s > self.durable:
                self.durable = s
                self._trim()
        if self.spooled:
            self._forget_spooled(msg.durable)
        self.policy.shift = max(0, msg.episodes - self.rollout.episodes_finished)
        self.final |= msg.final

    def latest(self) -> PolicySnapshot | None:
        """The policy source: drain the latest-wins channel, applying messages in order
        (keyframes matter); the newest complete snapshot, or None."""
        newest = None
        now = time.monotonic()
        # Time since the last look at the channel: the part of an adoption's latency that
        # is the actor's own loop (a step, a put blocked on a busy learner), not the wire.
        gap, self._polled = now - getattr(self, "_polled", now), now
        while (sample := self.snap_sub.try_recv()) is not None:
            try:
                msg = decode_snapshot(sample.payload.to_bytes(), self.rollout.snapshot.q.shape)
            except WireError as exc:
                self.bad_snapshots += 1
                print(f"actor {self.id}: ignored a snapshot: {exc}", file=sys.stderr)
                continue
            # A final is checked before anything of it is adopted: a denied one is dropped.
            if msg.final and self.assembler.vet(msg) is None and not self._final_confirmed():
                continue
            q = self.assembler.apply(msg)
            if self.assembler.last_rejected == "foreign_learner":
                self._probe_learner()
            if self.assembler.last_rejected is not None:  # counted by the assembler
                self.bad_snapshots += 1
                if self.bad_snapshots <= 10:
                    print(
                        f"actor {self.id}: ignored a snapshot: {self.assembler.last_rejected} "
                        f"(version {msg.version:,}, adopted {self.assembler.version:,})",
                        file=sys.stderr,
                    )
                continue
            self.newest = max(self.newest, msg.version)
            if q is not None:
                newest = PolicySnapshot(msg.version, q, {})
                self.adopted += 1
                self._adopted_at = time.monotonic()
                if msg.sent:
                    latency = max(0.0, time.time() - msg.sent)
                    behind = float(msg.is_delta and msg.sent < self._synced_at)
                    self.adoptions.add(latency, gap, float(msg.is_delta), behind)
                    self.recent_latency.append(latency)
                    if not msg.is_delta:
                        top = self.keyframe_adoption_max
                        self.keyframe_adoption_max = latency if top is None else max(top, latency)
            self._note(msg)
        if self.assembler.needs_resync:
            self._resync()
        return newest

    def _adopt(self) -> None:
        snapshot = self.latest()
        if snapshot is not None:
            self.rollout.set_snapshot(snapshot)

    def _final_confirmed(self) -> bool:
        """A ``final`` broadcast ends the actor only if the learner's queryable agrees (its
        replies say final once it has finished) or no longer answers; a learner that
        answers "not final" shows the broadcast was not its own (counted, ignored)."""
        reply = fetch_latest(
            self.session, self.keys, 1.0, self.assembler.learner_id, who=f"actor {self.id}"
        )
        if reply is None or reply.final:
            return True
        self.assembler.rejected["unconfirmed_final"] += 1
        self.bad_snapshots += 1
        print(f"actor {self.id}: ignored a final snapshot the learner denies", file=sys.stderr)
        return False

    def _resync(self, reset: bool = False) -> SnapshotMessage | None:
        """Fetch the newest snapshot by query (missed keyframe, or a restarted learner)."""
        pinned = None if reset else self.assembler.learner_id
        who = f"actor {self.id}"
        msg = fetch_latest(self.session, self.keys, REPLY_TIMEOUT_S, pinned, who=who)
        if msg is None:
            return None
        self.resyncs += 1
        if reset:  # a resumed learner may be at a lower version than we have seen
            rejected = self.assembler.rejected
            self.assembler = SnapshotAssembler(in_place=True)
            self.assembler.rejected = rejected
        q = self.assembler.apply(msg, trusted=True)
        if self.assembler.last_rejected is not None:
            return None
        if q is not None:
            self._synced_at = time.time()
            snap = PolicySnapshot(msg.version, q, {})
            if reset:
                self.rollout.snapshot = snap
            else:
                self.rollout.set_snapshot(snap)
        self.newest = msg.version if reset else max(self.newest, msg.version)
        if reset:  # this learner's acks, not its predecessor's (it may have lost some)
            self.acked = max([s for a, e, s in msg.acks if (a, e) == (self.id, self.epoch)] + [-1])
        self._note(msg)
        self._adopt_operator(msg)
        return msg

    def _poll_liveliness(self) -> None:
        while (sample := self.alive_sub.try_recv()) is not None:
            present = sample.kind == zenoh.SampleKind.PUT
            if present and not self.learner_present:
                print(f"actor {self.id}: learner is back; resynchronising", flush=True)
                self._rejoin, self._next_rejoin = True, 0.0
            elif not present and self.learner_present:
                print(f"actor {self.id}: learner left; pausing", flush=True)
            self.learner_present = present
        if self._rejoin and self.learner_present and time.monotonic() >= self._next_rejoin:
            self._rejoin_learner()

    def _probe_learner(self) -> None:
        """Snapshots from another learner process: if the queryable names a new learner
        (one restarted faster than its liveliness token was missed), rejoin it; a forged
        id changes nothing (the queryable still answers with the real one)."""
        now = time.monotonic()
        if self._rejoin or now < self._suspect_at + 1.0:
            return
        self._suspect_at = now
        reply = fetch_latest(self.session, self.keys, 1.0, who=f"actor {self.id}")
        if reply is not None and reply.learner_id != self.assembler.learner_id:
            print(f"actor {self.id}: a new learner process answers; resynchronising", flush=True)
            self._rejoin, self._next_rejoin = True, 0.0

    def _rejoin_learner(self) -> None:
        """Adopt the (re)started learner's table, then re-send every kept batch above its
        ack: what it applied after its last checkpoint was lost with its predecessor."""
        msg = self._resync(reset=True)
        if msg is None:  # not answering yet: ask again shortly
            self._next_rejoin = time.monotonic() + 0.5
            return
        self._rejoin = False
        self.rejoins += 1
        ack = self.acked
        self._ack_moved = time.monotonic()
        todo = [(seq, p) for seq, p, _ in self.unacked if seq > ack]
        for _, payload in todo:
            self.pub.put(payload)
        self.resent += len(todo)
        self._resend_spooled(msg.acks, msg.durable)
        if todo:
            print(
                f"actor {self.id}: re-sent {len(todo):,} batches above the learner's ack "
                f"{ack:,} (seq {todo[0][0]:,}..{todo[-1][0]:,})",
                flush=True,
            )

    def _forget_spooled(self, durable) -> None:
        """Earlier lives' batches that the learner's newest checkpoint holds."""
        for epoch, kept in list(self.spooled.items()):
            done = max([s for a, e, s in durable if (a, e) == (self.id, epoch)] + [-1])
            for seq, _ in (x for x in kept if x[0] <= done):
                self.spool.remove(epoch, seq)
            self.spooled[epoch] = [x for x in kept if x[0] > done]
            if not self.spooled[epoch]:
                del self.spooled[epoch]

    def _resend_spooled(self, acks, durable) -> None:
        """Re-send earlier lives' batches above this learner's ack of their epoch."""
        self._forget_spooled(durable)
        for epoch, kept in self.spooled.items():
            ack = max([s for a, e, s in acks if (a, e) == (self.id, epoch)] + [-1])
            todo = [self._floored(payload, kept[0][0]) for seq, payload in kept if seq > ack]
            todo = [p for p in todo if p is not None]
            for payload in todo:
                self.pub.put(payload)
            self.spool_resent += len(todo)
            if todo:
                print(
                    f"actor {self.id}: re-sent {len(todo):,} spooled batches of epoch {epoch} "
                    f"above the learner's ack {ack:,}",
                    flush=True,
                )

    def _floored(self, payload: bytes, floor: int) -> bytes | None:
        """An earlier life's batch announcing ``floor``: below the oldest one kept, its
        batches were dropped on purpose or a checkpoint holds them, and no later batch of
        that life will say so (each says the floor of its own time). None: unreadable."""
        try:
            batch = decode_transitions(payload, self.problem.n_states, self.problem.n_actions)
        except WireError:
            self.spool.counts["unreadable"] += 1
            return None
        if batch.floor >= floor:
            return payload
        return encode_transitions(dataclasses.replace(batch, floor=floor))

    def _await_learner(self) -> None:
        """Do not publish into the void: wait (bounded) for a learner to come back."""
        deadline = time.monotonic() + self.settings.wait_s
        next_stats = time.monotonic()
        while (not self.learner_present or self._rejoin) and not self.stop:
            if time.monotonic() > deadline:
                raise ActorError(f"the learner has been gone for {self.settings.wait_s:g} s")
            if time.monotonic() >= next_stats:  # alive, waiting: not stalled
                self._publish_stats()
                next_stats = time.monotonic() + self.settings.stats_ms / 1000
            time.sleep(0.05)
            self._poll_liveliness()

    # -- operator control ---------------------------------------------------------------------
    def _poll_control(self) -> None:
        while (sample := self.control_sub.try_recv()) is not None:
            try:
                msg = decode_control(sample.payload.to_bytes(), str(sample.key_expr))
            except WireError as exc:
                self.control_rejected += 1
                print(f"actor {self.id}: ignored a control message: {exc}", file=sys.stderr)
                continue
            if isinstance(msg, Pause) and not self.paused:
                self.paused = True
                print(f"actor {self.id}: paused by {msg.sender}", flush=True)
            elif isinstance(msg, Resume) and self.paused:
                self.paused = False
                print(f"actor {self.id}: resumed by {msg.sender}", flush=True)
            elif isinstance(msg, Explore):
                self._explore(msg.greedy_prob, msg.eta)
            elif isinstance(msg, Stop):
                self.stop.set("control/stop")

    def _adopt_operator(self, reply: SnapshotMessage) -> None:
        """Pause and exploration as the learner, their owner, has them (a query reply):
        an actor that starts or resynchronises during a pause stays paused."""
        op = reply.operator
        if op is None:
            return
        if op["paused"] != self.paused:
            self.paused = op["paused"]
            state = "paused" if self.paused else "running"
            print(f"actor {self.id}: {state}, as the learner's operator state says", flush=True)
        if op["greedy_prob"] is not None or op["eta"] is not None:
            self._explore(op["greedy_prob"], op["eta"])

    def _explore(self, greedy_prob: float | None, eta: float | None) -> None:
        """Change the behaviour policy in place (the next decision uses it)."""
        if not self.policy.inner.steer(greedy_prob, eta):
            return
        self.explore_source = "console"

    def _settings(self) -> dict[str, Any]:
        e = np.asarray([self.rollout.episodes_finished + self.policy.shift])
        return {
            "paused": self.paused,
            "greedy_prob": float(self.policy.inner.greedy_prob(e)[0]),
            "eta": getattr(self.policy.inner, "eta", None),
            "policy": self.config.policy,
            "explore_source": self.explore_source,
            "control_rejected": self.control_rejected,
        }

    # -- publishing ---------------------------------------------------------------------------
    def write(self, batch: Transitions, finished: FinishedEpisodes) -> None:
        """The transition sink: publish one group, tagged (actor, epoch, seq); in sync mode
        wait until a snapshot acknowledges it, as the in-process learner would have."""
        payload = encode_transitions(
            TransitionBatch(
                actor=self.id,
                epoch=self.epoch,
                seq=self.seq,
                batch=batch,
                version=self.rollout.snapshot.version,
                newest=self.newest,
                lengths=finished.length,
                returns=finished.ret,
                sync=self.settings.sync,
                floor=self.floor,
                pressure=self._pressure(),
            )
        )
        if self.spool is not None:  # before the put: what was sent is always on disk
            self.spool.add(self.epoch, self.seq, payload)
        t_put = time.monotonic()
        self.pub.put(payload)
        self.put_s.add(time.monotonic() - t_put)  # blocked while the learner is full
        self.unacked.append((self.seq, payload, time.monotonic()))
        self.unacked_bytes += len(payload)
        self._trim()
        self.seq += 1
        self.inflight_max = max(self.inflight_max, self.inflight)
        self.sent_batches += 1
        self.sent_transitions += len(batch)
        self.sent_bytes += len(payload)
        if self.settings.sync:
            while not self._wait_ack(self.seq - 1, 3600.0, self.settings.sync_timeout_s):
                if self.stop or self.final:
                    break

    def _refill(self, force: bool = False) -> None:
        """Re-send a hole the learner is stuck at while it lives on: a link that stopped
        forwarding can make Zenoh drop queued batches (the transport is closed and
        reopened) without the learner's liveliness ever changing here, and later batches
        then pile up above the hole. Signs: our next batch was sent ``REFILL_S`` ago, the
        ack has not moved since, and snapshots of this learner still arrive (a learner
        that is only slow moves the ack; one that is gone sends no snapshots). Re-sends
        at most ``REFILL_BURST`` batches, then waits twice as long before the next refill
        while the ack stays put (a learner far behind would otherwise drown in
        duplicates: at load 15-20 refills every 2 s kept one from catching up for 90 s).
        ``force``: now (an exit, or a synchronous actor whose batch got no ack)."""
        q, now = self.unacked, time.monotonic()
        if not q or self.acked >= self.seq - 1 or not self.learner_present:
            return
        wait = self._refill_wait
        if not force and (now - self._ack_moved < wait or now - self._adopted_at > REFILL_S):
            return
        first = next((i for i, (seq, _, _) in enumerate(q) if seq > self.acked), None)
        if first is None or (now - q[first][2] < REFILL_S and not force):
            return
        todo = [q[i] for i in range(first, min(first + REFILL_BURST, len(q)))]
        for _, payload, _ in todo:
            self.pub.put(payload)
        self.resent += len(todo)
        self.refills += 1
        self._ack_moved = now  # wait before the next burst, longer each time
        self._refill_wait = min(2 * wait, REFILL_MAX_S)
        if self.refills <= 10 or self.refills % 100 == 0:
            print(
                f"actor {self.id}: the learner's ack is stuck at {self.acked:,}; re-sent "
                f"{len(todo)} batches (seq {todo[0][0]:,}..{todo[-1][0]:,})",
                flush=True,
            )

    def _pressure(self) -> float:
        """How full the re-send buffer is, for the learner (0 without one: an actor that
        keeps nothing gains nothing from an early checkpoint)."""
        cap = self.settings.unacked_mb * 1e6
        return min(1.0, self.unacked_bytes / cap) if cap > 0 else 0.0

    def _trim(self) -> None:
        """Forget what a checkpoint holds; beyond the bound, drop the oldest (counted)."""
        q, cap = self.unacked, self.settings.unacked_mb * 1e6
        while q and q[0][0] <= self.durable:
            seq, payload, _ = q.popleft()
            self.unacked_bytes -= len(payload)
            if self.spool is not None:
                self.spool.remove(self.epoch, seq)
        while len(q) > 1 and self.unacked_bytes > cap:
            seq, payload, _ = q.popleft()
            self.unacked_bytes -= len(payload)
            if self.spool is not None:
                self.spool.remove(self.epoch, seq)
            self.floor = seq + 1
            self.dropped_unacked += 1
            if self.dropped_unacked in (1, 10, 100) or self.dropped_unacked % 1000 == 0:
                print(
                    f"actor {self.id}: unacknowledged buffer full ({cap / 1e6:g} MB): "
                    f"dropped batch {seq:,}, {self.dropped_unacked:,} so far (a learner crash "
                    "before its next checkpoint would lose them; raise --unacked-mb or "
                    "checkpoint more often)",
                    file=sys.stderr,
                    flush=True,
                )

    def _wait_ack(self, seq: int, timeout: float, requery_s: float | None = None) -> bool:
        """Adopt snapshots until one acknowledges ``seq`` (or final, stop, timeout)."""
        t0 = last = time.monotonic()
        while self.acked < seq and not self.final:
            if time.monotonic() - t0 > timeout or (self.stop and requery_s is not None):
                return False
            self._adopt()
            self._poll_liveliness()
            if requery_s is not None and time.monotonic() - last > requery_s:
                self._resync()
                if self.acked < seq and not self.final:
                    self._refill(force=True)  # the batch itself may be lost: it is deduplicated
                last = time.monotonic()
            if self.acked < seq:
                time.sleep(0.0002)
        return self.acked >= seq

    def _wait_share(self) -> float:
        """Share of the wall time since the last stats spent waiting for the window."""
        now, waited = time.monotonic(), self.window_wait_s
        t, w = self._share_mark or (self.t0, 0.0)
        self._share_mark = (now, waited)
        return min(1.0, (waited - w) / (now - t)) if now > t else 0.0

    def _publish_stats(self) -> None:
        version = self.rollout.snapshot.version
        lat = np.asarray(self.recent_latency) if self.recent_latency else None
        self.stats_pub.put(
            encode_stats(
                Stats(
                    "actor",
                    self.id,
                    self.sent_batches,
                    {
                        "epoch": self.epoch,
                        "sent_batches": self.sent_batches,
                        "sent_transitions": self.sent_transitions,
                        "sent_bytes": self.sent_bytes,
                        "acked": self.acked,
                        "durable": self.durable,
                        "unacked": len(self.unacked),
                        "unacked_bytes": self.unacked_bytes,
                        "dropped_unacked": self.dropped_unacked,
                        "resent": self.resent,
                        "window_wait_s": self.window_wait_s,
                        # Read by gpp up: a fleet that mostly waits has outrun its learner.
                        "window_wait_share": self._wait_share(),
                        "episodes": self.rollout.episodes_finished,
                        "version": version,
                        "newest": self.newest,
                        "lag": max(0, self.newest - version),
                        "sync": self.settings.sync,
                        "adoption_ms_p50": None if lat is None else float(np.median(lat) * 1e3),
                        "transitions_per_s": self.sent_transitions
                        / max(time.monotonic() - self.t0, 1e-9),
                        **self._settings(),
                    },
                )
            )
        )

    # -- the loop -----------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        k, s = self.keys, self.session
        if self.settings.spool is not None:
            try:
                self.spool = Spool(self.settings.spool, self.id, self.settings.spool_sync)
            except OSError as exc:
                raise ActorError(
                    f"spool '{self.settings.spool}' cannot be used ({exc.strerror or exc})"
                ) from None
            self.spooled = self.spool.load()
        self.token = s.liveliness().declare_token(k.alive("actor", self.id))
        try:
            # Control first: what the learner's reply does not include yet arrives here.
            self.control_sub = s.declare_subscriber(k.control_all, zenoh.handlers.FifoChannel(64))
            # Links chain (each applies to the previous one): subscribed before asking, so
            # the links that follow the reply are not lost (older ones are ignored), in a
            # ring deep enough that a descheduled actor rarely loses one (a keyframe query).
            self.snap_sub = s.declare_subscriber(k.policy, zenoh.handlers.RingChannel(256))
            try:
                reply = self._wait_for_learner()
            except _Stopped:
                self.exit_reason = "stopped before the learner answered"
                return self.summary()
            self.alive_sub = s.liveliness().declare_subscriber(
                k.alive("learner", "*"), zenoh.handlers.FifoChannel(64), history=True
            )
            self._setup(reply)
            self.pub = advanced_publisher(
                s,
                k.transitions(self.id),
                cache=self.settings.cache,
                heartbeat_s=self.settings.heartbeat_s,
            )
            self.stats_pub = reliable_publisher(s, k.stats("actor", self.id))
            self._resend_spooled(reply.acks, reply.durable)
            self._loop()
        finally:
            undeclare_all(
                self, ("control_sub", "alive_sub", "snap_sub", "pub", "stats_pub", "token")
            )
        return self.summary()

    def _loop(self) -> None:
        st = self.settings
        # In sync mode the episode budget ends the last group, as in gpp.train.train.
        loop = RolloutLoop(
            self.rollout,
            self,
            self,
            update_every=self.config.update_every,
            budget=self.config.episodes if st.sync else None,
        )
        self.t0 = time.monotonic()
        next_stats = self.t0
        while True:
            if self.final:
                self.exit_reason = "learner finished"
                break
            if self.stop:
                self.exit_reason = f"stopped ({self.stop.reason})"
                break
            if st.max_batches is not None and self.sent_batches >= st.max_batches:
                self.exit_reason = f"sent {st.max_batches} batches"
                break
            loop.adopt()
            self._poll_liveliness()
            self._refill()
            self._poll_control()
            if self.paused:
                loop.flush()  # first, so "paused" in the stats means "all sent"
            # On schedule whether the actor steps, is paused or waits for its window (a
            # silent actor looks stalled to gpp up, and the wait share is news).
            now = time.monotonic()
            if now >= next_stats:
                self._publish_stats()
                next_stats = now + st.stats_ms / 1000
            if self.paused:
                time.sleep(0.01)
                continue
            self._await_learner()
            if self._window_full():
                t_wait = time.monotonic()
                time.sleep(WINDOW_POLL_S)
                self.window_waits += 1
                self.window_wait_s += time.monotonic() - t_wait
                continue  # the loop's top adopts, and so reads the acks
            try:
                # A lookahead decision (seconds at vrp-agent 10x30 under load) gives up on
                # SIGTERM; it took no step, so nothing of it needs sending.
                with stop_hook(lambda: bool(self.stop)):
                    loop.step()
            except CutShort:
                continue  # the loop's top sees the stop
        loop.flush()  # what we hold
        if self.sent_batches and not self.final:
            self._drain_acks(st.flush_s)
        self._publish_stats()

    @property
    def inflight(self) -> int:
        """Batches sent and not yet acknowledged as applied."""
        return self.seq - 1 - self.acked

    def _window_full(self) -> bool:
        """Whether ``max_inflight`` batches are sent and unapplied: then the actor waits.

        Why: a learner that cannot keep up (a 10M-entry table) leaves its subscriber queue
        full, and each put then blocks inside Zenoh for as long as the learner takes to
        free a slot; the actor polls no snapshot meanwhile, so its adoptions wait with it
        (docs/benchmarks/adoption_large.md). Waiting here instead, a turn of the loop at a
        time, keeps the snapshot channel read: credit-based flow control, the actor's
        own queue bounded, as Sample Factory and SEED RL bound theirs. The learner's acks
        arrive on its snapshots, so the window must cover a broadcast's round trip.

        Not enforced while the learner is away, in sync mode (every batch waits anyway),
        or while the ack has not moved for ``ACK_STALL_S`` (a hole the refill re-sends, a
        learner rejecting what it gets): then the put paces the actor, as without a
        window.
        """
        st = self.settings
        if st.max_inflight <= 0 or st.sync or not self.learner_present:
            return False
        if self.inflight < st.max_inflight:
            return False
        if time.monotonic() - self._ack_moved < ACK_STALL_S:
            return True
        self.window_stalled += 1
        return False

    def _drain_acks(self, flush_s: float) -> None:
        """On the way out: wait for the learner to acknowledge everything sent, re-sending
        the hole it is stuck at. A busy learner behind a loaded machine can take longer
        than one ``flush_s`` to take a re-sent hole (a fault test lost 82 batches to a
        single round once, under a full test run), so rounds go on while each moves the
        acknowledgement, within ``DRAIN_ROUNDS`` flush periods in all (8 s by default,
        inside the 10 s that `gpp up` gives its actors); whatever is left is reported as
        "last batches unacknowledged"."""
        deadline = time.monotonic() + DRAIN_ROUNDS * flush_s
        if not self._wait_ack(self.seq - 1, flush_s):
            self._resync()
        while self.acked < self.seq - 1 and self.learner_present and not self.final:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            before = self.acked
            self._refill(force=True)  # a hole below what we sent: once more, and wait
            self._wait_ack(self.seq - 1, min(flush_s, left))
            if self.acked == before:
                break  # the learner took nothing of it: it is not coming

    def summary(self) -> dict[str, Any]:
        rows = self.adoptions.array()
        lat, gaps, link = rows[:, 0], rows[:, 1], rows[:, 2] > 0.5
        settled = link & (rows[:, 3] < 0.5)
        puts = self.put_s.array()[:, 0]
        top = self.keyframe_adoption_max
        ro = getattr(self, "rollout", None)
        return {
            "actor": self.id,
            "epoch": getattr(self, "epoch", None),
            "reason": self.exit_reason,
            "sent_batches": self.sent_batches,
            "sent_transitions": self.sent_transitions,
            "sent_bytes": self.sent_bytes,
            "acked": self.acked,
            "all_acked": self.acked == self.seq - 1,
            "durable": self.durable,
            "unacked": len(self.unacked),
            "dropped_unacked": self.dropped_unacked,
            "resent": self.resent,
            "rejoins": self.rejoins,
            "refills": self.refills,
            "spool": None
            if self.spool is None
            else {
                **self.spool.counts,
                "resent": self.spool_resent,
                "kept_from_earlier": sum(len(v) for v in self.spooled.values()),
            },
            "learner_finished": self.final,
            "episodes": ro.episodes_finished if ro else 0,
            "version": ro.snapshot.version if ro else -1,
            "newest": self.newest,
            "adopted": self.adopted,
            "resyncs": self.resyncs,
            "bad_snapshots": self.bad_snapshots,
            "snapshot_rejected": dict(self.assembler.rejected),
            "missed_links": self.assembler.missed_links,
            "adoption_ms_p50": _ms(lat, 50),
            "adoption_ms_p99": _ms(lat, 99),
            "link_adoption_ms_p50": _ms(lat[link], 50),
            "link_adoption_ms_p99": _ms(lat[link], 99),
            # Links published after the actor held a table (not queued behind the decode
            # of the keyframe it joined or resynchronised with), and how many were behind.
            "settled_link_adoption_ms_p50": _ms(lat[settled], 50),
            "settled_link_adoption_ms_p99": _ms(lat[settled], 99),
            "links_behind_keyframe": int((link & ~settled).sum()),
            "keyframe_adoption_ms_max": None if top is None else top * 1e3,
            # Percentiles over the whole run, from a uniform sample of at most SAMPLE_ROWS
            # adoptions (and puts): how many there were, and how many the sample kept.
            "adoptions_timed": self.adoptions.seen,
            "adoptions_sampled": len(self.adoptions),
            "put_ms_p99": _ms(puts, 99),
            "max_inflight": self.settings.max_inflight,
            "inflight_max": self.inflight_max,
            "window_waits": self.window_waits,
            "window_wait_s": self.window_wait_s,
            "window_stalled": self.window_stalled,
            # Of the slowest 1% of adoptions, how long the actor had not looked at its
            # channel (its own loop: a step, or a put blocked on a busy learner).
            "poll_gap_ms_slowest": float(np.median(gaps[lat >= np.percentile(lat, 99)]) * 1e3)
            if lat.size
            else None,
        }


def _ms(seconds: np.ndarray, q: float) -> float | None:
    """The q-th percentile in ms, None for no samples."""
    return float(np.percentile(seconds, q) * 1e3) if seconds.size else None


class _Stopped(Exception):
    pass
