"""``gpp runs``: the run folders under runs/ with their size, age, episodes and checkpoint;
``gpp runs prune`` deletes old ones (only folders it recognises, never outside runs/)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from gpp import runs
from gpp.params import ParamError


def _size(n: int) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n} B"


def _age(s: float) -> str:
    s = max(0.0, s)
    for unit, length in (("d", 86400), ("h", 3600), ("m", 60)):
        if s >= length:
            return f"{s / length:.0f}{unit}"
    return f"{s:.0f}s"


def _root(args: argparse.Namespace) -> Path:
    root = Path(args.root)
    if root.exists() and not root.is_dir():
        raise ParamError(f"--root '{root}' is not a directory; give the folder that holds runs")
    return root


def cmd_runs(args: argparse.Namespace) -> int:
    root = _root(args)
    found = runs.list_runs(root)
    if not found:
        print(f"no runs in {root}/ (gpp up, gpp train and gpp experiment write them there)")
        return 0
    now = time.time()
    rows = [("run", "kind", "size", "age", "episodes", "checkpoint", "")]
    for r in found:
        state = "running" if r.running is not None else ""
        state = ", ".join(x for x in (state, "latest" if r.latest else "") if x)
        rows.append(
            (
                r.name,
                r.kind or "-",
                _size(r.size),
                _age(now - r.mtime),
                "-" if r.episodes is None else f"{r.episodes:,}",
                str(r.checkpoint) if r.checkpoint else "-",
                state,
            )
        )
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    for row in rows:
        print("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip())
    total = sum(r.size for r in found)
    print(f"{len(found)} runs, {_size(total)} in {root}/ (gpp runs prune --keep N to delete)")
    return 0


def cmd_prune(args: argparse.Namespace) -> int:
    root = _root(args)
    older = runs.parse_age(args.older_than) if args.older_than is not None else None
    gone = runs.prune(root, keep=args.keep, older_than_s=older, dry_run=args.dry_run)
    verb = "would delete" if args.dry_run else "deleted"
    for r in gone:
        print(f"{verb} {r.path} ({_size(r.size)})")
    print(f"{verb} {len(gone)} runs, {_size(sum(r.size for r in gone))}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("runs", help="list the run folders under runs/ (size, age, episodes)")
    p.add_argument("--root", default=str(runs.ROOT), help="folder that holds the runs")
    p.set_defaults(func=cmd_runs)
    s = p.add_subparsers(dest="action", parser_class=type(p))
    q = s.add_parser("prune", help="delete old run folders (never a running one)")
    q.add_argument("--keep", type=int, default=None, help="keep the N newest runs")
    q.add_argument("--older-than", default=None, metavar="AGE", help="only runs older, e.g. 7d")
    q.add_argument("--dry-run", action="store_true", help="say what would be deleted, delete none")
    q.add_argument("--root", default=str(runs.ROOT), help="folder that holds the runs")
    q.set_defaults(func=cmd_prune)
