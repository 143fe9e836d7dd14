"""Run folders under ``runs/``: unique run ids, the ``runs/latest`` link, in-use checks,
listing and pruning.

Every job that writes a run (`gpp up`, `gpp train`, `gpp experiment`, ``gpp.learn``)
gets its own folder ``runs/<id>``, the id being the start time plus a short random part
(two jobs started in the same second still differ), and points ``runs/latest`` at it.
A run in progress holds an exclusive ``flock`` on ``<folder>/.lock``: the kernel drops it
when the process dies, so a crashed run never looks busy, and a second job on the same
folder is refused before it starts anything.

Only folders this module recognises (a ``run.json`` it wrote, or the files a run leaves:
checkpoint, recording, metrics) are listed or pruned, and pruning never leaves ``runs/``.
Pure standard library: the core stays free of transport and UI imports.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import re
import secrets
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gpp.params import ParamError

__all__ = [
    "ROOT",
    "RunInfo",
    "RunLock",
    "latest",
    "list_runs",
    "new_run_id",
    "next_segment",
    "parse_age",
    "resolve_client",
    "run_port",
    "prune",
    "set_latest",
    "write_run_json",
]

ROOT = Path("runs")
LATEST = "latest"
LOCK = ".lock"
RUN_JSON = "run.json"
# What a run leaves behind; a folder with none of these is not a run and is never touched.
MARKERS = ("run.json", "checkpoint.npz", "run.rrd", "metrics.json", "results.jsonl")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")  # fleet_wire's run-name rule
_SEGMENT = re.compile(r"^run(?:\.(\d+))?\.rrd$")


def new_run_id(now: float | None = None) -> str:
    """``YYYYmmdd-HHMMSS-xxxx``: sorts by start time, unique within a second."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(now))
    return f"{stamp}-{secrets.token_hex(2)}"


def latest(root: Path = ROOT) -> str | None:
    """The run ``root/latest`` points at, if it points at a folder."""
    link = Path(root) / LATEST
    try:
        target = os.readlink(link)
    except OSError:
        return None
    name = Path(target).name
    return name if (Path(root) / name).is_dir() else None


def set_latest(folder: Path, root: Path = ROOT) -> None:
    """Point ``root/latest`` at ``folder`` (a child of ``root``), atomically: a reader
    sees the old link or the new one, never none."""
    root, folder = Path(root), Path(folder)
    if folder.resolve().parent != root.resolve():
        return  # a folder elsewhere (--checkpoint-dir, --out) is not "the latest run"
    tmp = root / f".{LATEST}.{os.getpid()}"
    try:
        tmp.unlink()
    except FileNotFoundError:
        pass
    try:
        os.symlink(folder.name, tmp)  # relative: the tree can be moved
        os.replace(tmp, root / LATEST)
    except OSError:  # a filesystem without symlinks: the run itself is unaffected
        try:
            tmp.unlink()
        except OSError:
            pass


def run_port(folder: Path) -> int | None:
    """The router port a `gpp up` run was started on (its run.json), if known."""
    try:
        port = json.loads((Path(folder) / RUN_JSON).read_text()).get("port")
    except (OSError, ValueError, AttributeError):
        return None
    return port if isinstance(port, int) else None


def resolve_client(args: Any, fallback: str = "fleet") -> None:
    """Fill a client's ``--run`` (and, for the latest `gpp up` run, ``--connect``) when
    they were not given: `gpp up` names runs uniquely, so "fleet" would rarely be it."""
    if getattr(args, "run", None):
        return
    name = latest()
    args.run = name or fallback
    if name is None or getattr(args, "connect", None) or getattr(args, "zenoh_config", None):
        return
    port = run_port(ROOT / name)
    if port is not None and hasattr(args, "connect"):
        args.connect = [f"tcp/127.0.0.1:{port}"]  # as repeated --connect flags give it


class RunLock:
    """Exclusive, process-lifetime hold on a run folder (``flock`` on ``.lock``)."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.fd: int | None = None

    def holder(self) -> int | None:
        """The pid holding the folder, or None if it is free (checked without keeping it)."""
        path = self.folder / LOCK
        if not path.exists():
            return None
        fd = os.open(path, os.O_RDONLY)
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN):
                raise
            try:
                return int(Path(path).read_text().strip() or 0) or -1
            except (OSError, ValueError):
                return -1
        else:
            fcntl.flock(fd, fcntl.LOCK_UN)
            return None
        finally:
            os.close(fd)

    def acquire(self, what: str) -> RunLock:
        self.folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.folder / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            pid = self.holder()
            raise ParamError(
                f"{what} '{self.folder}' is in use by another run (pid {pid}); choose "
                "another --run, or stop that one first"
            ) from None
        try:  # the pid only tells others who holds it; the flock is what excludes
            # Written in place at a fixed width, never truncated: ext4 flushes a file that
            # was truncated and rewritten when it is closed (auto_da_alloc), and on a disk
            # whose journal waits for a slow checkpoint that close, at the learner's exit,
            # blocked until the disk caught up (tests/test_checkpoint_slow_disk.py).
            os.pwrite(fd, f"{os.getpid():<20}\n".encode(), 0)
        except OSError:
            pass  # a full disk: the run still holds its folder
        self.fd = fd  # held until release() or the process ends; children do not inherit it
        return self

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


def write_run_json(folder: Path, **fields: Any) -> None:
    """The run's own description (what started it, when), merged into any earlier one."""
    path = Path(folder) / RUN_JSON
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError):
        old = {}
    old.update(fields)
    tmp = path.with_name(f".{RUN_JSON}.{os.getpid()}")
    tmp.write_text(json.dumps(old, indent=1, default=str))
    os.replace(tmp, path)


def next_segment(rrd: Path) -> Path:
    """Where the next file of a recording goes: ``run.rrd`` if there is none yet, else
    ``run.N.rrd`` beside it, N one past the highest there (a resumed run's recorder, or the
    recorder's rotation, which removes old segments: a freed low N would sort first).
    Rerun 0.41 ends each .rrd with a manifest, so appending to a finished file makes it
    unreadable (`rerun rrd verify`: "More than one RRD manifest"); segments with the same
    recording id open as one recording: `rerun runs/<run>/*.rrd`."""
    rrd = Path(rrd)
    stem = rrd.name[: -len(".rrd")] if rrd.name.endswith(".rrd") else rrd.name
    m = re.match(r"^(.*)\.(\d+)$", stem)
    if m and (rrd.parent / f"{m.group(1)}.rrd").exists():
        stem = m.group(1)  # run.3.rrd -> the family of run.rrd
    head = rrd.parent / f"{stem}.rrd"
    if not head.exists():
        return head
    seg = re.compile(rf"^{re.escape(stem)}\.(\d+)\.rrd$")
    taken = [int(m.group(1)) for p in rrd.parent.iterdir() if (m := seg.match(p.name))]
    return rrd.parent / f"{stem}.{max(taken, default=0) + 1}.rrd"


@dataclass
class RunInfo:
    name: str
    path: Path
    size: int  # bytes, every file in the folder
    mtime: float  # newest file
    episodes: int | None
    checkpoint: Path | None
    kind: str  # up, train, experiment, or "" when unknown (a folder from before run.json)
    running: int | None  # pid of the run holding it
    latest: bool


def _recognised(folder: Path) -> bool:
    if folder.is_symlink() or not folder.is_dir() or not _NAME.match(folder.name):
        return False
    return any((folder / m).exists() for m in MARKERS)


def _info(folder: Path, latest_name: str | None) -> RunInfo:
    from gpp.train import checkpoint_episodes  # numpy: only when a run is listed

    size, mtime = 0, folder.stat().st_mtime
    for dirpath, _, files in os.walk(folder):
        for f in files:
            try:
                st = os.lstat(os.path.join(dirpath, f))
            except OSError:
                continue
            size += st.st_size
            mtime = max(mtime, st.st_mtime)
    try:
        meta = json.loads((folder / RUN_JSON).read_text())
    except (OSError, ValueError):
        meta = {}
    ck = folder / "checkpoint.npz"
    episodes = checkpoint_episodes(ck) if ck.exists() else None
    if episodes is None and isinstance(meta.get("episodes"), int):
        episodes = meta["episodes"]
    return RunInfo(
        name=folder.name,
        path=folder,
        size=size,
        mtime=mtime,
        episodes=episodes,
        checkpoint=ck if ck.exists() else None,
        kind=str(meta.get("kind", "")),
        running=RunLock(folder).holder(),
        latest=folder.name == latest_name,
    )


def list_runs(root: Path = ROOT) -> list[RunInfo]:
    """Every recognised run folder directly under ``root``, newest first."""
    root = Path(root)
    if not root.is_dir():
        return []
    name = latest(root)
    runs = [_info(p, name) for p in sorted(root.iterdir()) if _recognised(p)]
    return sorted(runs, key=lambda r: r.mtime, reverse=True)


def parse_age(text: str) -> float:
    """``90s``, ``30m``, ``12h``, ``7d`` or ``2w`` as seconds."""
    m = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*([smhdw])\s*", text or "")
    if not m:
        raise ParamError(
            f"parameter 'older-than' = {text!r} is not an age: give a number and a unit, "
            "s, m, h, d or w (e.g. 7d)"
        )
    return float(m[1]) * {"s": 1, "m": 60, "h": 3600, "d": 86400, "w": 604800}[m[2]]


def prune(
    root: Path = ROOT,
    *,
    keep: int | None = None,
    older_than_s: float | None = None,
    dry_run: bool = False,
    now: float | None = None,
) -> list[RunInfo]:
    """Delete recognised run folders beyond the ``keep`` newest and/or older than
    ``older_than_s``; a running run and anything that is not a recognised folder directly
    inside ``root`` are never touched. Returns what was (or would be) deleted."""
    if keep is None and older_than_s is None:
        raise ParamError("gpp runs prune needs --keep N and/or --older-than AGE (e.g. 7d)")
    if keep is not None and keep < 0:
        raise ParamError(f"parameter 'keep' = {keep} is out of range: must be >= 0")
    now = time.time() if now is None else now
    root = Path(root)
    base = root.resolve()
    doomed = []
    for i, run in enumerate(list_runs(root)):
        old_enough = older_than_s is None or now - run.mtime > older_than_s
        beyond = keep is None or i >= keep
        if not (old_enough and beyond) or run.running is not None:
            continue
        # Never follow a link or leave root, whatever the folder's name resolves to.
        real = run.path.resolve()
        if run.path.is_symlink() or real.parent != base:
            continue
        doomed.append(run)
        if not dry_run:
            shutil.rmtree(real)
    if not dry_run and (root / LATEST).is_symlink() and latest(root) is None:
        (root / LATEST).unlink()  # it pointed at a pruned run
    return doomed
