"""What a benchmark should say about the machine it ran on: the load next to the figures.

Two cores are often shared with other work; a figure without the load average at the start
and end of its run cannot be compared with another.
"""

from __future__ import annotations

import os


def loadavg() -> str:
    """The 1, 5 and 15 minute load averages, as /proc/loadavg gives them ('n/a' elsewhere)."""
    try:
        return " ".join(open("/proc/loadavg").read().split()[:3])
    except OSError:
        return "n/a"


def load_note(start: str, end: str) -> str:
    """One sentence for a results page: the load around the run, and what it means."""
    cpus = os.cpu_count() or 1
    ones = [float(x.split()[0]) for x in (start, end) if x != "n/a"]
    shared = (
        f" The machine was loaded (1-minute load above its {cpus} cores): other work shared "
        "the cores, so absolute figures are low; ratios measured side by side in this run "
        "are the comparable part."
        if ones and max(ones) > cpus
        else ""
    )
    return f"Load average (1/5/15 min) at start: {start}; at end: {end}.{shared}"
