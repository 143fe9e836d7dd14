"""What the operator's recent-decision history costs the learner's update.

Every applied batch is recorded (``HumanChannel.record``) so that feedback can be credited
to an actor's newest decisions. This times ``record`` side by side in one process on
batches alternating between two actors, at several batch sizes; medians of
``--repeats`` runs of ``--batches`` batches.
An optional ``--old FILE`` times another ``human.py`` (e.g. ``git show REV:gpp/learning/
human.py > old.py``) beside the current one.

    python bench/human_history.py [--old old_human.py]   # writes docs/benchmarks/human_history.md
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from gpp.learning import human  # noqa: E402
from gpp.transitions import SCHEMA, Transitions  # noqa: E402

S, A = 250_000, 16  # the default vrp 2x3 table


def rows(n: int, rng: np.random.Generator) -> Transitions:
    t = Transitions(**{k: np.zeros(n, dt) for k, dt in SCHEMA.items()})
    t.s[:] = rng.integers(0, S, n)
    t.a[:] = rng.integers(0, A, n)
    t.s2[:] = rng.integers(0, S, n)
    t.k[:] = 1
    return t


def per_batch_us(fn, batches: int, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for i in range(batches):
            fn(i)
        times.append((time.perf_counter() - t0) / batches * 1e6)
    return statistics.median(times)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batches", type=int, default=200)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--old", type=Path, default=None, help="another human.py to time beside")
    p.add_argument("--out", type=Path, default=Path("docs/benchmarks/human_history.md"))
    a = p.parse_args()
    rng = np.random.default_rng(0)
    mods = {"current": human}
    if a.old is not None:
        spec = importlib.util.spec_from_file_location("human_old", a.old)
        old = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(old)
        mods["old"] = old
    lines = []
    for n in (64, 1024, 4096):
        data = [rows(n, rng) for _ in range(8)]
        row = {"rows": n}
        for name, mod in mods.items():
            h = mod.HumanChannel(S, A)
            row[f"record {name}"] = per_batch_us(
                lambda i, h=h, d=data: h.record(i % 2, d[i % 8].s, d[i % 8].a),
                a.batches,
                a.repeats,
            )
        lines.append(row)
        print({k: round(v, 1) if isinstance(v, float) else v for k, v in row.items()}, flush=True)
    cols = list(lines[0])
    cmd = " ".join(["python bench/human_history.py", *sys.argv[1:]])
    out = [
        "# The operator's recent-decision history in the learner's update",
        "",
        f"Command: `{cmd}`"
        f" ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}), medians of {a.repeats} runs"
        f" of {a.batches:,} batches alternating between 2 actors, vrp 2x3's {S:,} x {A}"
        " table. Microseconds per batch.",
        "",
        "| " + " | ".join(cols) + " |",
        "|" + "---|" * len(cols),
    ]
    for r in lines:
        out.append(
            "| " + " | ".join(f"{r[c]:,.1f}" if c != "rows" else f"{r[c]:,}" for c in cols) + " |"
        )
    a.out.write_text("\n".join(out) + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
