"""De-duplication and gap accounting of (actor, epoch, seq)-tagged batches.

Each actor incarnation (``epoch``) numbers its batches 0, 1, 2, ...; Zenoh's reliable
channel delivers them in order, but a router restart with recovery, a resent batch or a
misbehaving sender can repeat or skip some. Per stream the tracker keeps ``next`` (every
seq below it has been applied) and the set of seqs applied above it, so a repeat is
recognised wherever it falls and a gap is the count of seqs below the highest one seen
that never arrived. ``ack`` (``next - 1``) is what synchronous and flushing actors wait for.
"""

from __future__ import annotations

from dataclasses import dataclass, field

# Seqs kept above a gap before the gap is written off as lost (bounds memory).
MAX_AHEAD = 4096


@dataclass
class _Stream:
    next: int = 0
    ahead: set[int] = field(default_factory=set)
    lost: int = 0  # seqs written off

    @property
    def missing(self) -> int:
        if not self.ahead:
            return self.lost
        return self.lost + (max(self.ahead) + 1 - self.next) - len(self.ahead)


class SequenceTracker:
    """``observe`` says whether a batch is new; counts duplicates and gaps."""

    def __init__(self):
        self._streams: dict[tuple[int, int], _Stream] = {}
        self.duplicates = 0

    def observe(self, actor: int, epoch: int, seq: int) -> bool:
        st = self._streams.setdefault((actor, epoch), _Stream())
        if seq < st.next or seq in st.ahead:
            self.duplicates += 1
            return False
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
        return True

    @property
    def gaps(self) -> int:
        return sum(st.missing for st in self._streams.values())

    def gaps_of(self, actor: int) -> int:
        return sum(st.missing for (a, _), st in self._streams.items() if a == actor)

    def ack(self, actor: int, epoch: int) -> int:
        st = self._streams.get((actor, epoch))
        return -1 if st is None else st.next - 1

    def acks(self) -> list[tuple[int, int, int]]:
        """(actor, epoch, last contiguous seq) for the newest epoch of every actor."""
        newest: dict[int, int] = {}
        for a, e in self._streams:
            newest[a] = max(newest.get(a, -1), e)
        return [(a, e, self._streams[(a, e)].next - 1) for a, e in sorted(newest.items())]

    def state_dict(self) -> list[list]:
        """JSON-able state for checkpoints."""
        return [
            [a, e, st.next, sorted(st.ahead), st.lost] for (a, e), st in self._streams.items()
        ] + [["duplicates", self.duplicates]]

    def load_state_dict(self, state: list[list]) -> None:
        self._streams.clear()
        for row in state:
            if row[0] == "duplicates":
                self.duplicates = int(row[1])
                continue
            a, e, nxt, ahead, lost = row
            self._streams[(int(a), int(e))] = _Stream(int(nxt), set(map(int, ahead)), int(lost))
