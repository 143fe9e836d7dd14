"""Render docs/results/scaling/results.jsonl (rows of scripts/scaling.py) as Markdown tables.

python scripts/scaling_report.py > docs/results/scaling/tables.md
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
POLICIES = ("greedy", "greedy_interrupt", "learned", "learned_lookahead", "greedy_rollout")


def pct(v) -> str:
    return "-" if v is None else f"{100 * v:+.1f}%"


def label(r) -> str:
    return f"{r['size']}{' interrupt' if r['interrupt'] else ''}, {r['train_episodes']} ep."


def main() -> int:
    path = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "docs/results/scaling/results.jsonl"
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    print("| run | policy | length | vs greedy | vs optimum | test time (500 ep.) | timeouts |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        pol = r["policies"]
        for name in (*POLICIES, "optimal"):
            if name not in pol:
                continue
            p = pol[name]
            print(
                f"| {label(r)} | {name} | {p['length']:.4f} | {pct(p['vs_greedy'])} | "
                f"{pct(p.get('vs_optimal'))} | {p['test_s']:.1f} s | {p['timeouts']} |"
            )
    print()
    print(
        "| run | training | train time | peak RSS training / whole run | states stored (sparse) "
        "| bytes/stored state "
        "| dense agent-view table | joint-view table entries (c=3) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {label(r)} | {r['train_decisions']} decisions | "
            f"{r['train_s']:.0f} s | {r['train_peak_mib']:.0f} / {r['peak_mib']:.0f} MiB | "
            f"{r['stored_states']} "
            f"({r['stored_entries']} entries, {r['sparse_bytes'] / 2**20:.2f} MiB) | "
            f"{r['bytes_per_stored_state']:.0f} | {r['dense_bytes_agent_view'] / 2**20:.1f} MiB | "
            f"{r['joint_view_entries_c3']:.3g} |"
        )
    print()
    for r in rows:
        print(f"- {label(r)}: `{r['command']}`")
    return 0


if __name__ == "__main__":
    sys.exit(main())
