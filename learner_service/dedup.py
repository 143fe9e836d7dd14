"""De-duplication and gap accounting of (actor, epoch, seq)-tagged batches.

Each actor incarnation (``epoch``) numbers its batches 0, 1, 2, ...; Zenoh's reliable
channel delivers them in order, but a router restart with recovery, a resent batch or a
misbehaving sender can repeat or skip some. Per stream the tracker keeps ``next`` (every
seq below it has been applied) and the set of seqs applied above it, so a repeat is
recognised wherever it falls and a gap is the count of seqs below the highest one seen
that never arrived. ``ack`` (``next - 1``) is what synchronous and flushing actors wait for.

Nothing a sender writes may move the tracker arbitrarily far: a seq is only admitted
inside a window ahead of ``next``, a new epoch only a bounded step above the actor's
newest, and only ``max_actors`` ids are tracked. Before these bounds one forged batch with
seq 2**62 sat in the ``ahead`` set for ever (gaps read 4.6e18), and forged seqs far ahead
could push ``next`` past the real stream, which was then dropped as duplicates; thousands
of forged ids made every stats message and ack list grow without bound. Whatever breaks a
bound is refused and named by one of ``REJECT_REASONS`` (the learner counts them).
"""

from __future__ import annotations

from dataclasses import dataclass, field

# Seqs kept above a gap before the gap is written off as lost (bounds memory).
MAX_AHEAD = 4096
# How far ahead of `next` a seq may be. A legitimate jump is what a crashed learner's
# checkpoint missed minus what the actors' caches (1024 batches) replay: at most
# checkpoint_s (30 s) of one actor's batches, i.e. 2,184 batches/s for 2**16; actors pause
# publishing while the learner is gone, so the jump does not grow with the outage.
WINDOW = 1 << 16
# A stream that has admitted nothing in this process (new, or loaded from a checkpoint)
# re-anchors at a far seq after this many consecutive ones: a learner started without
# --resume, or resumed from an old checkpoint, while actors kept their epoch and seqs
# (PROMOTE - 1 batches are refused on the way, counted). A stream that admitted anything
# here never moves this way, so forged far seqs cannot displace a live stream.
PROMOTE = 8
# Actor ids tracked at once; `gpp up` starts at most 256 actors.
MAX_ACTORS = 256
# Epochs (incarnations) remembered per actor id: a restart takes newest + 1.
EPOCHS_KEPT = 4
# A new epoch may be at most this far above the actor's newest (restarts, not 2**62);
# the first epoch of an id must lie below it.
EPOCH_WINDOW = 1024

REJECT_REASONS = (
    "seq_window",  # seq at or beyond next + window of its stream
    "epoch_window",  # epoch too far above the actor's newest (or too large for a new id)
    "stale_epoch",  # epoch older than the oldest one still tracked for the actor
    "actor_cap",  # a new actor id while max_actors ids are tracked
)

NEW, DUPLICATE = "new", "duplicate"


@dataclass
class _Stream:
    next: int = 0
    ahead: set[int] = field(default_factory=set)
    lost: int = 0  # seqs written off
    dropped: int = 0  # seqs the sender said it dropped on purpose (below its floor)
    live: bool = False  # admitted a batch in this process
    probe: tuple[int, int] = (-1, 0)  # (next expected, run length) of refused far seqs

    def reanchor(self, seq: int) -> None:
        """Write off everything below ``seq`` that never arrived; ``seq`` is next."""
        below = sum(1 for x in self.ahead if x < seq)
        self.lost += max(0, seq - self.next - below)
        self.ahead = {x for x in self.ahead if x > seq}
        self.next = seq

    def raise_floor(self, floor: int) -> None:
        """The sender can no longer re-send anything below ``floor``: what is missing
        there is written off as dropped by the sender, not as a gap."""
        if floor <= self.next:
            return
        below = sum(1 for x in self.ahead if x < floor)
        self.dropped += floor - self.next - below
        self.ahead = {x for x in self.ahead if x >= floor}
        self.next = floor
        while self.next in self.ahead:
            self.ahead.discard(self.next)
            self.next += 1

    @property
    def missing(self) -> int:
        if not self.ahead:
            return self.lost
        return self.lost + (max(self.ahead) + 1 - self.next) - len(self.ahead)


class SequenceTracker:
    """``admit`` says whether a batch is new, a duplicate or refused; counts both."""

    def __init__(
        self,
        *,
        window: int = WINDOW,
        max_actors: int = MAX_ACTORS,
        epochs_kept: int = EPOCHS_KEPT,
        epoch_window: int = EPOCH_WINDOW,
    ):
        self.window, self.max_actors = int(window), int(max_actors)
        self.epochs_kept, self.epoch_window = int(epochs_kept), int(epoch_window)
        self._actors: dict[int, dict[int, _Stream]] = {}
        self._evicted_lost: dict[int, int] = {}  # gaps of epochs no longer tracked
        self.duplicates = 0

    def _stream(self, actor: int, epoch: int) -> _Stream | str:
        epochs = self._actors.get(actor)
        if epochs is None:
            if len(self._actors) >= self.max_actors:
                return "actor_cap"
            if not 0 <= epoch < self.epoch_window:
                return "epoch_window"
            st = _Stream()
            self._actors[actor] = {epoch: st}
            return st
        st = epochs.get(epoch)
        if st is not None:
            return st
        if epoch > max(epochs) + self.epoch_window:
            return "epoch_window"
        if len(epochs) >= self.epochs_kept and epoch < min(epochs):
            return "stale_epoch"
        st = epochs[epoch] = _Stream()
        while len(epochs) > self.epochs_kept:
            old = min(epochs)
            self._evicted_lost[actor] = self._evicted_lost.get(actor, 0) + epochs.pop(old).missing
        return st

    def admit(self, actor: int, epoch: int, seq: int, floor: int = 0) -> str:
        """``"new"`` (recorded as applied), ``"duplicate"``, or a ``REJECT_REASONS`` word.

        ``floor`` (at most ``seq``; the codec checks it) is the oldest seq the sender can
        still re-send: seqs below it that never arrived are written off at once (counted as
        ``dropped``), so the contiguous watermark, and with it the acks, keep moving."""
        st = self._stream(int(actor), int(epoch))
        if isinstance(st, str):
            return st
        if st.next < floor <= seq < st.next + self.window:
            st.raise_floor(int(floor))
        if seq < st.next or seq in st.ahead:
            self.duplicates += 1
            return DUPLICATE
        if seq >= st.next + self.window:
            if st.live:
                return "seq_window"
            want, run = st.probe
            run = run + 1 if seq == want else 1
            st.probe = (seq + 1, run)
            if run < PROMOTE:
                return "seq_window"
            st.reanchor(seq)
        st.live = True
        if seq == st.next:
            st.next += 1
            while st.next in st.ahead:
                st.ahead.discard(st.next)
                st.next += 1
        else:
            st.ahead.add(seq)
            if len(st.ahead) > MAX_AHEAD:  # give up on the oldest gap
                low = min(st.ahead)
                st.lost += low - st.next
                st.next = low
                while st.next in st.ahead:
                    st.ahead.discard(st.next)
                    st.next += 1
        return NEW

    def observe(self, actor: int, epoch: int, seq: int) -> bool:
        """True if the batch is new (and now recorded); False if repeated or refused."""
        return self.admit(actor, epoch, seq) == NEW

    def knows(self, actor: int) -> bool:
        return int(actor) in self._actors

    @property
    def tracked_actors(self) -> int:
        return len(self._actors)

    @property
    def full(self) -> bool:
        """No new actor id will be admitted."""
        return len(self._actors) >= self.max_actors

    @property
    def gaps(self) -> int:
        return sum(self.gaps_of(a) for a in self._actors) + sum(
            v for a, v in self._evicted_lost.items() if a not in self._actors
        )

    def gaps_of(self, actor: int) -> int:
        epochs = self._actors.get(int(actor), {})
        return self._evicted_lost.get(int(actor), 0) + sum(st.missing for st in epochs.values())

    def dropped_of(self, actor: int) -> int:
        """Batches the sender dropped on purpose before the learner had them."""
        return sum(st.dropped for st in self._actors.get(int(actor), {}).values())

    @property
    def dropped(self) -> int:
        return sum(self.dropped_of(a) for a in self._actors)

    def ack(self, actor: int, epoch: int) -> int:
        st = self._actors.get(int(actor), {}).get(int(epoch))
        return -1 if st is None else st.next - 1

    def acks(self) -> list[tuple[int, int, int]]:
        """(actor, epoch, last contiguous seq) for the newest epoch of every actor."""
        out = []
        for a in sorted(self._actors):
            e = max(self._actors[a])
            out.append((a, e, self._actors[a][e].next - 1))
        return out

    def state_dict(self) -> list[list]:
        """JSON-able state for checkpoints."""
        rows = [
            [a, e, st.next, sorted(st.ahead), st.lost, st.dropped]
            for a, epochs in self._actors.items()
            for e, st in epochs.items()
        ]
        rows += [["evicted_lost", a, n] for a, n in self._evicted_lost.items()]
        return rows + [["duplicates", self.duplicates]]

    def load_state_dict(self, state: list[list]) -> None:
        self._actors.clear()
        self._evicted_lost.clear()
        for row in state:
            if row[0] == "duplicates":
                self.duplicates = int(row[1])
                continue
            if row[0] == "evicted_lost":
                self._evicted_lost[int(row[1])] = int(row[2])
                continue
            a, e, nxt, ahead, lost = row[:5]
            dropped = row[5] if len(row) > 5 else 0  # checkpoints before the floor had none
            # Checkpoints are the learner's own state: loaded whole, caps apply to new ids.
            self._actors.setdefault(int(a), {})[int(e)] = _Stream(
                int(nxt), set(map(int, ahead)), int(lost), int(dropped)
            )
