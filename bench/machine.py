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
    # Judged on the start only: by the end the load includes the benchmark's own processes
    # (a fleet bench alone takes the 1-minute load past 2 on two cores).
    first = float(start.split()[0]) if start != "n/a" else 0.0
    shared = (
        f" The machine was loaded before the run (1-minute load above its {cpus} cores): "
        "other work shared the cores, so absolute figures are low; ratios measured side by "
        "side in this run are the comparable part."
        if first > cpus
        else ""
    )
    return (
        f"Load average (1/5/15 min) at start: {start}; at end: {end} (the end includes this "
        f"run's own processes).{shared}"
    )
