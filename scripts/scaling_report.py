"""Render the rows of scripts/scaling.py as Markdown tables.

    python scripts/scaling_report.py [docs/results/scaling/results.jsonl]

Static rows (no task/env/p_fail override) give the headline, latency and memory tables;
rows of dynamic variants give the dynamic table. Every row's command is listed.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def pct(v) -> str:
    return "-" if v is None else f"{100 * v:+.1f}%"


def num(v) -> str:
    return "-" if v is None else f"{v:.4f}"


def ms(p) -> str:
    if p is None or p.get("latency_ms_median") is None:
        return "-"
    return f"{p['latency_ms_median']:.3g} / {p['latency_ms_p95']:.3g}"


def label(r) -> str:
    world = ", ".join(f"{k}={v}" for k, v in r.get("world", {}).items() if k != "time")
    bits = [r["size"], world, "interrupt" if r["interrupt"] else "", f"{r['train_episodes']} ep."]
    return " ".join(b for b in bits if b)


def gap(p, k) -> str:
    """The gap, with its standard error (paired episodes) where the row has one."""
    if not p:
        return "-"
    se = p.get(k + "_se")
    return pct(p.get(k)) + (f" ± {100 * se:.1f}" if se else "")


def gaps(p, keys=("vs_greedy", "vs_exact", "vs_planner")) -> str:
    return " / ".join(gap(p, k) for k in keys)


def headline(rows) -> None:
    print(
        "| run | greedy | greedy_interrupt | greedy_rollout | learned | learned + lookahead "
        "| exact upper "
        "(lower; share exact) | planner (episodes) | learned vs greedy / exact / planner "
        "| learned + lookahead vs greedy / exact / planner | planner vs greedy / exact |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        pol = r["policies"]
        g = pol.get
        ex = g("exact")
        exact = (
            f"{ex['length']:.4f} ({r['exact_lower_length']:.4f}; {100 * r['exact_share']:.0f}%)"
            if ex
            else "-"
        )
        pl = g("planner")
        planner = f"{pl['length']:.4f} ({pl['episodes']})" if pl else "-"
        print(
            f"| {label(r)} | {num(g('greedy')['length'])} | "
            f"{num(g('greedy_interrupt')['length']) if g('greedy_interrupt') else '-'} | "
            f"{num(g('greedy_rollout')['length']) if g('greedy_rollout') else '-'} | "
            f"{num(g('learned')['length'])} | "
            f"{num(g('learned_lookahead')['length']) if g('learned_lookahead') else '-'} | "
            f"{exact} | {planner} | {gaps(g('learned'))} | {gaps(g('learned_lookahead'))} | "
            f"{gaps(pl, ('vs_greedy', 'vs_exact'))} |"
        )


def latency(rows) -> None:
    names = ("greedy", "greedy_interrupt", "learned", "learned_lookahead", "greedy_rollout")
    print(
        "| run | " + " | ".join(names) + " | planner | planner plans (ms/plan median) "
        "| test wall s: learned / learned + lookahead / planner |"
    )
    print("|---|" + "---:|" * (len(names) + 3))
    for r in rows:
        pol = r["policies"]
        pl = pol.get("planner")
        plans = f"{pl['replans']} ({pl['plan_ms_median']:.0f})" if pl and "replans" in pl else "-"
        walls = " / ".join(
            f"{pol[k]['test_s']:.1f}" if k in pol else "-"
            for k in ("learned", "learned_lookahead", "planner")
        )
        print(
            f"| {label(r)} | "
            + " | ".join(ms(pol.get(k)) for k in names)
            + f" | {ms(pl)} | {plans} | {walls} |"
        )


def memory(rows) -> None:
    print(
        "| run | training | train time | peak RSS training / whole run | states stored (sparse) "
        "| bytes/stored state | dense agent-view table | joint-view table entries (c=3) |"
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


def dynamic(rows) -> None:
    print(
        "| run | greedy | greedy_interrupt | learned | learned + lookahead | planner (episodes) "
        "| learned vs greedy / planner | learned + lookahead vs greedy / planner "
        "| planner vs greedy | distance vs greedy: learned / learned + lookahead / planner |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    keys = ("vs_greedy", "vs_planner")
    for r in rows:
        pol = r["policies"]
        pl = pol.get("planner")
        dist = " / ".join(
            pct(pol[k].get("distance_vs_greedy")) if k in pol else "-"
            for k in ("learned", "learned_lookahead", "planner")
        )
        print(
            f"| {label(r)} | {num(pol['greedy']['length'])} | "
            f"{num(pol['greedy_interrupt']['length']) if 'greedy_interrupt' in pol else '-'} | "
            f"{num(pol['learned']['length'])} | "
            f"{num(pol['learned_lookahead']['length']) if 'learned_lookahead' in pol else '-'} | "
            f"{pl['length']:.4f} ({pl['episodes']}) | "
            f"{gaps(pol['learned'], keys)} | {gaps(pol.get('learned_lookahead'), keys)} | "
            f"{gap(pl, 'vs_greedy')} | {dist} |"
            if pl
            else f"| {label(r)} | {num(pol['greedy']['length'])} | - | - | - | - | - | - | - | - |"
        )


BASE_NAMES = {
    "greedy",
    "greedy_interrupt",
    "learned",
    "learned_lookahead",
    "greedy_rollout",
    "exact",
    "planner",
}
BASES_OF = {"route": "(route base alone)", "greedy_rollout": "greedy"}
# World keys that change the view or the clock, not the world: such rows stay static.
VIEW_ONLY = {"time", "k"}


def variants(rows) -> None:
    """Every lookahead variant and extra base beside the headline columns: one line per
    (run, policy), with the K=1 lookahead over {learned, greedy} repeated for reference."""
    print(
        "| run | policy | bases | futures per action | length | vs greedy | vs exact "
        "| vs planner | latency ms (median / p95) | test wall s |"
    )
    print("|---|---|---|---|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        pol, var = r["policies"], r.get("lookahead_variants", {})
        for name in ["learned_lookahead"] + [k for k in pol if k not in BASE_NAMES]:
            if name not in pol:
                continue
            p, v = pol[name], var.get(name, {})
            bases = ", ".join(v.get("bases", [])) or BASES_OF.get(name, "learned, greedy")
            k = v.get("samples", 1)
            futures = f"{k}" + (" (common)" if v.get("crn") else "")
            if name == "route":
                futures = "-"
            print(
                f"| {label(r)} | {name} | {bases} | {futures} | {num(p['length'])} | "
                f"{gap(p, 'vs_greedy')} | {pct(p.get('vs_exact'))} | {gap(p, 'vs_planner')} | "
                f"{ms(p)} | {p.get('test_s', float('nan')):.1f} |"
            )


def main() -> int:
    paths = [Path(a) for a in sys.argv[1:]] or [ROOT / "docs/results/scaling/results.jsonl"]
    rows = [
        json.loads(line) for path in paths for line in path.read_text().splitlines() if line.strip()
    ]
    static = [r for r in rows if not set(r.get("world", {})) - VIEW_ONLY]
    varied = [r for r in rows if set(r.get("world", {})) - VIEW_ONLY]
    if static:
        headline(static)
        print("\nDecision latency, ms per decision (median / p95):\n")
        latency(static)
        print()
        memory(static)
    if varied:
        print()
        dynamic(varied)
        print("\nDecision latency, ms per decision (median / p95):\n")
        latency(varied)
    extra = [r for r in rows if set(r["policies"]) - BASE_NAMES]
    if extra:
        print("\nLookahead variants and extra bases:\n")
        variants(extra)
    print()
    for r in rows:
        print(f"- {label(r)}: `PYTHONPATH=. {r['command']}`")
    return 0


if __name__ == "__main__":
    sys.exit(main())
