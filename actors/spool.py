"""An actor's unacknowledged batches on disk (``gpp actor --spool DIR``).

The actor keeps every sent batch that no checkpoint of the learner holds yet (actor.py,
``unacked``); in memory that buffer dies with the process, so an actor killed while its
learner is away (or before the learner's next checkpoint) loses what only it still had.
The spool is a copy of that buffer in ``DIR/actor<id>/``: one file per batch,
``<epoch>-<seq>.batch``, written (via a temporary name and a rename, so a kill leaves
either the whole file or none) before the batch is published and removed when the
buffer forgets it (a checkpoint holds it, or the ``--unacked-mb`` bound dropped it, which
the actor counts and announces as before). It is bounded by that same bound.

A restarted actor with the same id and spool finds its previous lives' batches, takes an
epoch above theirs, and re-sends them with their own (actor, epoch, seq) tags above the
learner's ack of that epoch, so the learner applies what it never had and recognises the
rest as duplicates. By default files survive the process, not the machine: no fsync (a
power cut can lose what the page cache held; the learner's checkpoint is the durable
copy), as message logs such as Kafka do by default. With ``sync`` (``--spool-sync``) each
file and then the folder are fsynced before the batch is published, so a batch that was
sent survives a host crash too; docs/benchmarks/spool.md has its cost per batch.
A spool that cannot be written (full, read-only) is said once and counted (``failed``);
the batch is still kept in memory and sent.
"""

from __future__ import annotations

import os
import sys
from collections import Counter
from pathlib import Path

SUFFIX = ".batch"


class Spool:
    def __init__(self, root: str | os.PathLike, actor: int, sync: bool = False):
        self.sync = sync
        self.dir = Path(root) / f"actor{int(actor)}"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.counts: Counter[str] = Counter()  # written, removed, failed, unreadable
        self._said = False
        for p in self.dir.glob(f".*{SUFFIX}.tmp"):  # a kill during a write
            p.unlink(missing_ok=True)

    def _path(self, epoch: int, seq: int) -> Path:
        return self.dir / f"{epoch}-{seq}{SUFFIX}"

    def load(self) -> dict[int, list[tuple[int, bytes]]]:
        """Every batch kept by earlier lives: epoch -> [(seq, payload)], seq ascending."""
        found: dict[int, list[tuple[int, bytes]]] = {}
        for p in self.dir.glob(f"*{SUFFIX}"):
            try:
                epoch, seq = (int(x) for x in p.name[: -len(SUFFIX)].split("-"))
                found.setdefault(epoch, []).append((seq, p.read_bytes()))
            except (ValueError, OSError):
                self.counts["unreadable"] += 1
        return {e: sorted(v) for e, v in sorted(found.items())}

    def add(self, epoch: int, seq: int, payload: bytes) -> None:
        path = self._path(epoch, seq)
        tmp = path.with_name(f".{path.name}.tmp")
        try:
            with open(tmp, "wb") as f:
                f.write(payload)
                if self.sync:
                    f.flush()
                    os.fsync(f.fileno())
            os.replace(tmp, path)
            if self.sync:  # the rename itself is durable only once the folder is
                fd = os.open(self.dir, os.O_RDONLY)
                try:
                    os.fsync(fd)
                finally:
                    os.close(fd)
        except OSError as exc:
            self.counts["failed"] += 1
            tmp.unlink(missing_ok=True)
            if not self._said:
                self._said = True
                print(
                    f"actor: spool '{self.dir}' not written ({exc.strerror or exc}); batches "
                    "are kept in memory only (counted as spool failed)",
                    file=sys.stderr,
                    flush=True,
                )
            return
        self.counts["written"] += 1

    def remove(self, epoch: int, seq: int) -> None:
        try:
            self._path(epoch, seq).unlink()
            self.counts["removed"] += 1
        except OSError:
            pass
