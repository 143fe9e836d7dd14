"""The figures of Sections 4.9 and 5.7: learning curves, utility, policy-test histograms and
line searches, written as PNG files.

matplotlib is an optional extra (``pip install gpp-fleet[plots]``): it is imported lazily,
with the non-interactive Agg backend, inside each function so that importing the core
package never needs it.
"""

from __future__ import annotations

import os
import textwrap
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # only for type hints; never imported at run time
    from gpp.evaluation import PolicyTest

Curve = np.ndarray | tuple[np.ndarray, np.ndarray]

RAW_POINTS = 2000  # longer curves are drawn smoothed only
METRIC_LABELS = {
    "length": "normalised episode length (makespan / world width)",
    "distance": "normalised cumulative distance (distance / world width)",
    "steps": "episode length (primitive steps)",
}


def _pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend, or a clear error if the extra is missing."""
    try:
        import matplotlib
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("plots need matplotlib: pip install 'gpp-fleet[plots]'") from e
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _title(ax: Any, text: str) -> None:
    """Titles wrap instead of running off the figure."""
    ax.set_title(textwrap.fill(text, 80), fontsize="medium")


def _save(fig: Any, path: str | os.PathLike) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
    _pyplot().close(fig)
    return path


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average; the first points average over what exists so far (the
    thesis fits its learning curves for the same reason: raw episode lengths are noisy)."""
    values = np.asarray(values, dtype=np.float64)
    window = max(1, min(int(window), len(values)))
    if values.size == 0:
        return values
    csum = np.cumsum(np.insert(values, 0, 0.0))
    idx = np.arange(1, len(values) + 1)
    lo = np.maximum(idx - window, 0)
    return (csum[idx] - csum[lo]) / (idx - lo)


def _xy(curve: Curve) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(curve, tuple):
        x, y = curve
        return np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    y = np.asarray(curve, dtype=np.float64)
    return np.arange(1, len(y) + 1, dtype=np.float64), y


def learning_curve(
    results: Mapping[str, Curve],
    path: str | os.PathLike,
    *,
    window: int | None = None,
    title: str = "Learning curve",
    ylabel: str = "episode length (primitive steps)",
) -> Path:
    """Episode length against learning episode (Figures 4.7b, 4.9b, 5.5a).

    ``results`` maps a run label to its per-episode lengths, or to ``(episodes, values)``.
    Each curve is drawn as a moving average over ``window`` points (default: 1/20 of the
    longest curve), and raw (faint) too when it is short enough to stay readable.
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 5))
    longest = max((len(_xy(c)[1]) for c in results.values()), default=1)
    window = window or max(1, longest // 20)
    for i, (label, curve) in enumerate(results.items()):
        x, y = _xy(curve)
        color = f"C{i % 10}"
        if len(y) <= RAW_POINTS:
            ax.plot(x, y, color=color, alpha=0.15, linewidth=0.6)
        ax.plot(x, smooth(y, window), color=color, linewidth=1.8, label=label)
    _title(ax, f"{title} (moving average over {window} points)")
    ax.set_xlabel("learning episode")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    if results:
        ax.legend(fontsize="small")
    return _save(fig, path)


@dataclass
class Panel:
    """One problem size: its runs' curves (label -> (episodes, values)) and the reference
    levels the results have for it (label, value, kind: greedy | optimal | planner)."""

    title: str
    curves: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    refs: list[tuple[str, float, str]] = field(default_factory=list)


REF_STYLE = {"greedy": ("--", "black"), "optimal": (":", "black"), "planner": ("-.", "dimgray")}


def palette(n: int) -> list[Any]:
    """``n`` colours with no repeat (tab10 up to 10, then tab20, then an evenly spaced map)."""
    plt = _pyplot()
    if n <= 10:
        return [plt.get_cmap("tab10")(i) for i in range(n)]
    if n <= 20:
        return [plt.get_cmap("tab20")(i) for i in range(n)]
    return [plt.get_cmap("turbo")(x) for x in np.linspace(0.05, 0.95, n)]


def needs_log_x(curves: Mapping[str, Curve], ratio: float = 3.0) -> bool:
    """True when the runs' lengths differ by more than ``ratio`` (short runs would be a
    sliver at the left of a linear axis)."""
    ends = [float(_xy(c)[0][-1]) for c in curves.values() if len(_xy(c)[0])]
    return len(ends) > 1 and min(ends) > 0 and max(ends) / min(ends) > ratio


def learning_panels(
    panels: Sequence[Panel],
    path: str | os.PathLike,
    *,
    title: str,
    xlabel: str = "learning episode",
    ylabel: str = "episode length (primitive steps)",
    note: str = "",
) -> Path:
    """One panel per problem size: each run's curve in its own colour, the greedy, planner
    and optimal levels as horizontal lines, episodes on a log axis where the runs in a
    panel differ in length. A curve of few points gets markers (a point per record)."""
    plt = _pyplot()
    n = max(len(panels), 1)
    cols = 1 if n == 1 else 2 if n <= 4 else 3
    rows = -(-n // cols)
    size = (9.0, 5.6) if n == 1 else (6.4 * cols, 4.2 * rows)
    fig, axes = plt.subplots(rows, cols, figsize=size, squeeze=False)
    for ax, panel in zip(axes.ravel(), panels, strict=False):
        colours = palette(len(panel.curves))
        for colour, (label, curve) in zip(colours, panel.curves.items(), strict=True):
            x, y = _xy(curve)
            if len(x) > 60:  # many noisy records: faint as they are, a moving average on top
                window = len(x) // 25
                ax.plot(x, y, color=colour, linewidth=0.6, alpha=0.2)
                y, label = smooth(y, window), f"{label} (avg of {window} records)"
            ax.plot(
                x, y, color=colour, linewidth=1.6, label=label,
                marker="o" if len(x) <= 12 else None, markersize=3.5,
            )  # fmt: skip
        seen: dict[str, int] = {}
        for label, value, kind in panel.refs:
            style, colour = REF_STYLE.get(kind, ("--", "gray"))
            k = seen[kind] = seen.get(kind, -1) + 1
            if k:  # a second level of the same kind (another view): apart in grey and dash
                colour, style = ("gray", (0, (6, 2, 1, 2))) if k == 1 else ("silver", style)
            ax.axhline(value, linestyle=style, color=colour, linewidth=1.2,
                       label=f"{label} ({value:.3g})")  # fmt: skip
        if needs_log_x(panel.curves):
            ax.set_xscale("log")
        _title(ax, panel.title)
        ax.set_xlabel(xlabel + (" (log scale)" if ax.get_xscale() == "log" else ""))
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize="small")
    for ax in axes.ravel()[len(panels) :]:
        ax.set_visible(False)
    width = 100 if cols == 1 else 100 * cols // 2
    head = "\n".join(textwrap.fill(t, width) for t in (title, note) if t)
    fig.suptitle(head, fontsize="medium")
    return _save(fig, path)


def utility_curve(
    results: Mapping[str, Curve],
    path: str | os.PathLike,
    *,
    title: str = "Utility",
    ylabel: str = "utility (Eq. 3.18)",
) -> Path:
    """Value-function utility against learning episode (Figures 4.7a, 4.9a, 5.5b).

    ``results`` maps a run label to ``(episodes, utility)`` (or to utility per record).
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 5))
    for i, (label, curve) in enumerate(results.items()):
        x, y = _xy(curve)
        ax.plot(x, y, color=f"C{i % 10}", linewidth=1.6, label=label)
    _title(ax, title)
    ax.set_xlabel("learning episode")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    if results:
        ax.legend(fontsize="small")
    return _save(fig, path)


def policy_histogram(
    tests: Sequence[PolicyTest],
    path: str | os.PathLike,
    metric: str = "length",
    *,
    bins: int = 12,
    tail_quantile: float = 0.9,
    title: str = "Policy test",
) -> Path:
    """Histogram of a policy-test metric per policy, side by side (Figures 4.8, 4.13).

    Bars are the share of each policy's test episodes, so policies tested on different
    numbers of episodes (several training seeds pooled vs one baseline run) compare. Only
    completed episodes are binned (timeouts are given in the legend). The last bin
    collects the long tail: everything at or above the ``tail_quantile`` of the pooled
    values, as the thesis's "35 steps or greater" bin does.
    """
    plt = _pyplot()
    data = [np.asarray(getattr(t, metric), dtype=np.float64)[t.completed] for t in tests]
    pooled = np.concatenate([d for d in data if d.size] or [np.zeros(1)])
    lo = float(pooled.min())
    cut = float(np.quantile(pooled, tail_quantile))
    if cut <= lo:
        cut = lo + 1.0
    edges = np.linspace(lo, cut, bins)  # bins - 1 regular bins, then the tail bin
    width = edges[1] - edges[0]
    edges = np.append(edges, cut + width)
    fig, ax = plt.subplots(figsize=(8, 5))
    clipped = [np.minimum(d, cut + width / 2) for d in data]
    labels = [
        f"{t.policy} (mean {np.mean(d):.3f}, {t.timeouts} timeouts)"
        if d.size
        else f"{t.policy} (all {t.timeouts} timed out)"
        for t, d in zip(tests, data, strict=True)
    ]
    colors = [f"C{i % 10}" for i in range(len(tests))]
    weights = [
        np.full(len(d), 100.0 / max(len(t.completed), 1)) for t, d in zip(tests, data, strict=True)
    ]
    ax.hist(clipped, bins=edges, weights=weights, label=labels, color=colors)
    # Ticks on the regular bin edges, and one under the tail bin saying what it holds.
    ticks = list(edges[:-1:2] if len(edges) > 8 else edges[:-1])
    ax.set_xticks([*ticks, cut + width / 2])
    ax.set_xticklabels([f"{v:.2f}" for v in ticks] + [f">={cut:.2f}"], rotation=30)
    counts = ", ".join(f"{t.policy.split(' ')[0]} {len(t.completed)}" for t in tests)
    _title(ax, f"{title} (test episodes: {counts}); the last bin collects the tail")
    ax.set_xlabel(METRIC_LABELS.get(metric, metric))
    ax.set_ylabel("share of test episodes (%)")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize="small")
    return _save(fig, path)


def line_search(
    values: Sequence[Any],
    means: Sequence[float],
    stds: Sequence[float],
    greedy_mean: float | Sequence[float] | None,
    optimal_mean: float | Sequence[float] | None,
    path: str | os.PathLike,
    *,
    xlabel: str = "parameter",
    ylabel: str = METRIC_LABELS["length"],
    title: str = "Line search",
) -> Path:
    """Policy-test mean (error bars: one std) against the swept parameter (Figures 4.8b,
    4.10, 5.7, 5.8), with the greedy and optimal baselines as lines.

    A baseline is one number (drawn as a horizontal line) or one per value (when the swept
    parameter changes the problem itself). Non-numeric values are placed evenly.
    """
    plt = _pyplot()
    numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)
    x = np.asarray(values, dtype=np.float64) if numeric else np.arange(len(values), dtype=float)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.errorbar(
        x,
        np.asarray(means, dtype=np.float64),
        yerr=np.asarray(stds, dtype=np.float64),
        marker="o",
        capsize=4,
        linewidth=1.8,
        label="learned policy (mean ± std)",
    )
    for name, base, style in (("greedy", greedy_mean, "--"), ("optimal", optimal_mean, ":")):
        if base is None:
            continue
        if np.ndim(base) == 0:
            ax.axhline(float(base), color="k", linestyle=style, label=f"{name} ({base:.3f})")
        else:
            ax.plot(x, np.asarray(base, dtype=np.float64), "k" + style, label=name)
    if not numeric:
        ax.set_xticks(x)
        ax.set_xticklabels([str(v) for v in values])
    _title(ax, title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    return _save(fig, path)
