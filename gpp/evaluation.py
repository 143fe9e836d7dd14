"""The policy test of Sections 3.5.1, 4.9 and 5.7.

h seeded test episodes are run to the goal or to a timeout. Every policy sees the same
start states (drawn from the test seed) so that policies compare episode by episode.
Timeouts are counted and reported beside the figures, never dropped silently; the
thesis's 2-sigma outlier rejection is available and reported next to the raw figures.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Generator, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field

import numpy as np

from gpp.params import ParamError
from gpp.problems.base import Batch, Problem

Policy = Callable[[Problem, Batch, np.ndarray], np.ndarray]

# A service's stop request, seen by every policy test run under ``stop_hook``: a test of
# 100 lookahead episodes at vrp-agent 10x30 takes minutes, and a stopping learner must
# not wait for it. A context variable, so that a problem's own test rows (which call
# run_policy themselves) and the lookahead's rollouts see it without taking an argument.
_should_stop: ContextVar[Callable[[], bool] | None] = ContextVar("gpp_test_stop", default=None)


class CutShort(Exception):
    """A policy test given up because its stop hook fired: it has no result."""


@contextmanager
def stop_hook(should_stop: Callable[[], bool]) -> Iterator[None]:
    """Policy tests run inside give up (``CutShort``) as soon as ``should_stop()`` is true."""
    token = _should_stop.set(should_stop)
    try:
        yield
    finally:
        _should_stop.reset(token)


def check_stop(where: str = "policy test") -> None:
    """Raise ``CutShort`` if the current stop hook fires (a no-op without one)."""
    hook = _should_stop.get()
    if hook is not None and hook():
        raise CutShort(f"{where} cut short")


def greedy_policy(problem: Problem, state: Batch, s: np.ndarray) -> np.ndarray:
    return problem.greedy(state)


def baseline_name(problem: Problem) -> str:
    """What ``greedy_policy`` runs on ``problem``, for every label that compares with it:
    the heuristic itself ("greedy"), the heuristic re-applied at every option end on an
    interruptible view ("greedy_interrupt"), or the reference policy a wrapper put at
    action 0 (taxi's ``reference=route``: "route")."""
    reference = getattr(problem, "reference", None)
    if reference is not None:
        return str(getattr(reference, "name", "reference"))
    if getattr(getattr(problem, "params", None), "interrupt", False):
        return "greedy_interrupt"
    return "greedy"


def heuristic_problem(problem: Problem) -> Problem:
    """The problem on which ``greedy_policy`` is the project's greedy heuristic: a wrapper
    whose action 0 is another policy (taxi's ``reference=route``) hands over its base."""
    return problem.base if getattr(problem, "reference", None) is not None else problem


# Every name baseline_name can give (a reader of stats checks a label against these).
BASELINES = ("greedy", "greedy_interrupt", "route", "reference")


class table_policy:  # noqa: N801 - used like a function, counts like an object
    """Act greedily on a value table Q (n_states, n_actions); ties go to the lowest index.

    Options the problem marks invalid for the state (``valid_actions``: allocations to
    done tasks, everybody idle) are never chosen. A state whose row was never updated
    (all zeros) has no learned preference, so with ``fallback`` (the default) it defers to
    the problem's greedy heuristic, the same policy that seeds learning.
    ``fallbacks``/``decisions`` count how often that happened; the policy test reports it.
    ``fallbacks_with_choice`` counts the fallbacks where two or more actions were valid
    (the others need no row: scripts/unlearned.py).
    """

    def __init__(self, q: np.ndarray, fallback: bool = True):
        self.q, self.fallback = q, fallback
        self.decisions = self.fallbacks = self.fallbacks_with_choice = 0

    def __call__(self, problem: Problem, state: Batch, s: np.ndarray) -> np.ndarray:
        rows = np.asarray(self.q[s])
        valid = getattr(problem, "valid_actions", None)
        ok = valid(s) if valid else None
        action = (np.where(ok, rows, -np.inf) if valid else rows).argmax(axis=1)
        live = ~problem.done(state)
        self.decisions += int(live.sum())
        if self.fallback:
            unknown = ~(rows != 0).any(axis=1) & live
            if unknown.any():
                self.fallbacks += int(unknown.sum())
                choice = ok.sum(axis=1) > 1 if ok is not None else rows.shape[1] > 1
                self.fallbacks_with_choice += int((unknown & choice).sum())
                action = np.where(unknown, problem.greedy(state), action)
        return action


def paired_gap(a, b, metric: str = "length") -> tuple[float | None, float | None]:
    """mean(a) / mean(b) - 1 on paired episodes, and one standard error of it (of the
    per-episode differences' mean, over b's mean, b's mean taken as exact).

    ``a``, ``b``: PolicyTests, paired on the episodes both ran (the first ones of the
    shorter: a planner's test is a prefix of the others) and both completed; or arrays of
    per-episode values, already paired. (None, None) without a pair; the error is None
    with one.
    """
    if isinstance(a, PolicyTest):
        n = min(len(a.length), len(b.length))
        ok = a.completed[:n] & b.completed[:n]
        a, b = getattr(a, metric)[:n][ok], getattr(b, metric)[:n][ok]
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.size == 0:
        return None, None
    gap = float(a.mean() / b.mean() - 1)
    if a.size < 2:
        return gap, None
    return gap, float((a - b).std(ddof=1) / np.sqrt(a.size) / b.mean())


def random_policy(seed: int = 0) -> Policy:
    rng = np.random.default_rng(seed)

    def act(problem: Problem, state: Batch, s: np.ndarray) -> np.ndarray:
        return rng.integers(0, problem.n_actions, len(state))

    return act


@dataclass
class PolicyTest:
    """Per-episode results of one policy on the test episodes."""

    policy: str
    steps: np.ndarray  # primitive steps per episode
    length: np.ndarray  # normalised episode length
    distance: np.ndarray  # normalised cumulative distance
    completed: np.ndarray  # reached the goal before the timeout
    timeout: int
    extra: dict[str, object] = field(default_factory=dict)

    @property
    def timeouts(self) -> int:
        return int((~self.completed).sum())

    def summary(self, metric: str = "length", reject_outliers: bool = False) -> dict[str, float]:
        """Mean/std/median of ``metric`` over completed episodes (optionally after removing
        values beyond 2 standard deviations of the mean), with the counts used."""
        values = getattr(self, metric)[self.completed]
        rejected = 0
        if reject_outliers and values.size > 2:
            mu, sd = values.mean(), values.std()
            keep = np.abs(values - mu) <= 2 * sd
            rejected = int((~keep).sum())
            values = values[keep]
        if values.size == 0:
            return {
                "mean": float("nan"),
                "std": float("nan"),
                "median": float("nan"),
                "n": 0,
                "rejected": rejected,
                "timeouts": self.timeouts,
            }
        return {
            "mean": float(values.mean()),
            "std": float(values.std()),
            "median": float(np.median(values)),
            "n": int(values.size),
            "rejected": rejected,
            "timeouts": self.timeouts,
        }


def start_states(problem: Problem, episodes: int, seed: int) -> Batch:
    """The start states of the policy test: a pure function of (problem, episodes, seed)."""
    return problem.reset(np.random.default_rng([seed, 0]), episodes)


def run_policy(
    problem: Problem,
    policy: Policy,
    start: Batch,
    *,
    name: str = "policy",
    seed: int = 0,
    timeout: int | None = None,
) -> PolicyTest:
    """Run ``policy`` from every start state until the goal or ``timeout`` primitive steps."""
    steps = policy_steps(problem, policy, start, name=name, seed=seed, timeout=timeout)
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value


def policy_steps(
    problem: Problem,
    policy: Policy,
    start: Batch,
    *,
    name: str = "policy",
    seed: int = 0,
    timeout: int | None = None,
) -> Generator[None, None, PolicyTest]:
    """``run_policy`` one batched decision at a time: yields after each, returns the
    PolicyTest (``StopIteration.value``). A service runs its tests in slices between its
    other work this way, and the result is the same as ``run_policy``'s, bit for bit."""
    timeout = problem.t_max if timeout is None else int(timeout)
    state = start.copy()
    rng = np.random.default_rng([seed, 1])
    # Decision latency: a batched policy decides for every live episode in one call, so
    # each of those decisions is charged the call's time divided by their number.
    call_seconds, call_decisions = [], []
    while True:
        budget = np.maximum(timeout - state["t"], 0)
        live = ~problem.done(state) & (budget > 0)
        if not live.any():
            break
        check_stop(f"policy test of {name}")
        s = problem.observe(state)
        t0 = time.perf_counter()
        action = np.asarray(policy(problem, state, s), dtype=np.int64)
        call_seconds.append(time.perf_counter() - t0)
        call_decisions.append(int(live.sum()))
        problem.decide(state, action, rng, budget=budget)
        yield
    metrics = problem.episode_metrics(state)
    extra: dict[str, object] = {}
    if isinstance(policy, table_policy):
        extra = {"decisions": policy.decisions, "fallbacks": policy.fallbacks}
    own = getattr(policy, "decision_seconds", None)
    if own is not None:  # a per-episode policy timed each of its decisions itself
        per_decision = np.asarray(own, np.float64)
        extra["latency_kind"] = "per episode"
    else:
        per_decision = np.repeat(
            np.asarray(call_seconds) / np.maximum(call_decisions, 1), call_decisions
        )
        extra["latency_kind"] = "batched"
    extra["latency_ms_median"], extra["latency_ms_p95"] = latency_ms(per_decision)
    extra["decisions_timed"] = int(per_decision.size)
    return PolicyTest(
        policy=name,
        steps=metrics["steps"],
        length=metrics["length"],
        distance=metrics["distance"],
        completed=problem.done(state),
        timeout=timeout,
        extra=extra,
    )


def latency_ms(seconds) -> tuple[float, float]:
    """Median and 95th percentile of per-decision times, in ms (NaN if there are none)."""
    x = np.asarray(seconds, np.float64) * 1000.0
    if x.size == 0:
        return float("nan"), float("nan")
    return float(np.median(x)), float(np.percentile(x, 95))


def planner_test(
    problem: Problem,
    start: Batch,
    spec=None,
    *,
    seed: int = 0,
    timeout: int | None = None,
) -> PolicyTest:
    """The OR-Tools planner baseline (gpp/baselines/planner.py) on the first
    ``spec.episodes`` start states (all if 0): it plans one episode at a time for up to
    ``spec.time`` seconds, so it may be given fewer episodes than the batched policies."""
    from gpp.baselines.planner import PlannerPolicy, PlannerSpec, check_problem

    spec = spec or PlannerSpec()
    check_problem(problem)
    episodes = len(start) if spec.episodes == 0 else min(spec.episodes, len(start))
    sub = start.take(np.arange(episodes))
    policy = PlannerPolicy(spec)
    test = run_policy(problem, policy, sub, name="planner", seed=seed, timeout=timeout)
    plan_median, plan_p95 = latency_ms(policy.plan_seconds)
    test.extra.update(
        replans=policy.replans,
        plan_fallbacks=policy.fallbacks,
        decisions=policy.decisions,
        plan_ms_median=plan_median,
        plan_ms_p95=plan_p95,
        description=policy.describe(),
        spec=dataclasses.asdict(spec),
    )
    return test


def optimal_test(problem: Problem, start: Batch, timeout: int | None = None) -> PolicyTest:
    """The exact optimum on the same start states, as a PolicyTest."""
    from gpp.baselines.optimal import solve_optimal

    result = solve_optimal(problem, start, t_max=timeout)
    return PolicyTest(
        policy="optimal",
        steps=result.metrics["steps"],
        length=result.metrics["length"],
        distance=result.metrics["distance"],
        completed=result.completed,
        timeout=problem.t_max if timeout is None else int(timeout),
    )


def exact_test(problem: Problem, start: Batch, timeout: int | None = None) -> PolicyTest:
    """The continuous-time optimum (gpp.baselines.exact) on the same start states: the
    achievable value (best Held-Karp plan run in the simulator); the lower bound and the
    share of episodes where both meet (the exact value) go in ``extra``."""
    from gpp.baselines.exact import solve_exact

    result = solve_exact(problem, start, t_max=timeout)
    up = result.upper
    return PolicyTest(
        policy="exact",
        steps=up["steps"],
        length=up["length"],
        distance=up["distance"],
        completed=np.isfinite(up["length"]),
        timeout=problem.t_max if timeout is None else int(timeout),
        extra={"lower_length": result.lower["length"], "exact_share": float(result.exact.mean())},
    )


def compare(
    tests: list[PolicyTest], *, reject_outliers: bool = False, reference: str = "optimal"
) -> list[dict[str, object]]:
    """One row per policy: length and distance summaries, timeouts, and the gap of mean
    length to ``reference`` (and to greedy) measured on the episodes both completed."""
    by_name = {t.policy: t for t in tests}
    rows = []
    for t in tests:
        row: dict[str, object] = {"policy": t.policy}
        length = t.summary("length")
        row.update(
            length_mean=length["mean"],
            length_std=length["std"],
            length_median=length["median"],
            distance_mean=t.summary("distance")["mean"],
            episodes=len(t.completed),
            timeouts=t.timeouts,
        )
        if t.extra.get("decisions") and "fallbacks" in t.extra:
            row["fallback_share"] = t.extra["fallbacks"] / t.extra["decisions"]
        if "latency_ms_median" in t.extra:
            row["latency_ms_median"] = t.extra["latency_ms_median"]
            row["latency_ms_p95"] = t.extra["latency_ms_p95"]
        if "replans" in t.extra:
            row["replans"] = t.extra["replans"]
            row["plan_ms_median"] = t.extra["plan_ms_median"]
            row["plan_fallbacks"] = t.extra["plan_fallbacks"]
        if reject_outliers:
            robust = t.summary("length", reject_outliers=True)
            row.update(length_mean_2sigma=robust["mean"], rejected_2sigma=robust["rejected"])
        for ref in (reference, "greedy"):
            if ref in by_name and ref != t.policy:
                other = by_name[ref]
                # A policy tested on fewer episodes (the planner) ran the first ones of
                # the same start states: paired_gap pairs on that prefix.
                gap = paired_gap(t, other)[0]
                if gap is not None:
                    row[f"gap_to_{ref}"] = gap
                    row[f"distance_gap_to_{ref}"] = paired_gap(t, other, "distance")[0]
        rows.append(row)
    return rows


# What each column means, printed under the table for the columns it shows.
LEGEND = (
    (("length_mean",), "length, std, median: episode length (mean, standard deviation, "
     "median){unit}"),
    (("length_mean_2sigma",), "length(2sd): mean length without the episodes beyond 2 sd of "
     "the mean (rejected: how many)"),
    (("distance_mean",), "distance: mean cumulative distance, same unit"),
    (("timeouts",), "timeouts: episodes not finished within the step limit (not in the means)"),
    (("fallback_share",), "unlearned: share of the table's decisions in states it never "
     "stored (it took the problem's greedy choice there: taxi's preset runs its route plan), "
     "including states with one valid action, which need no row; learned_factored answers "
     "every state, and takes greedy's choice only where no other slot predicts better"),
    (("latency_ms_median",), "ms/decision, p95 ms: wall time per decision, median and 95th "
     "percentile (a batched call's time / its live episodes)"),
    (("plan_ms_median",), "ms/plan: median planner time per (re-)plan"),
    (("gap_to_optimal", "gap_to_exact_upper", "gap_to_greedy"), "vs X: mean length / X's mean "
     "length - 1, on the episodes both finished (negative: shorter than X)"),
)  # fmt: skip


def format_table(rows: list[dict[str, object]], unit: str | None = None) -> str:
    """A plain-text table of ``compare`` rows."""
    cols = [
        c
        for c in (
            "policy",
            "length_mean",
            "length_std",
            "length_median",
            "length_mean_2sigma",
            "rejected_2sigma",
            "distance_mean",
            "episodes",
            "timeouts",
            "fallback_share",
            "latency_ms_median",
            "latency_ms_p95",
            "replans",
            "plan_ms_median",
            "gap_to_optimal",
            "gap_to_exact_upper",
            "gap_to_greedy",
        )
        if any(c in r for r in rows)
    ]
    heads = {
        "length_mean": "length",
        "length_std": "std",
        "length_median": "median",
        "length_mean_2sigma": "length(2sd)",
        "rejected_2sigma": "rejected",
        "distance_mean": "distance",
        "gap_to_optimal": "vs optimal",
        "gap_to_exact_upper": "vs exact_upper",
        "gap_to_greedy": "vs greedy",
        "fallback_share": "unlearned",
        "latency_ms_median": "ms/decision",
        "latency_ms_p95": "p95 ms",
        "plan_ms_median": "ms/plan",
    }

    def fmt(c: str, v: object) -> str:
        if v is None or v == "":
            return "-"
        if c.startswith("gap"):
            return f"{100 * float(v):+.2f}%"
        if c == "fallback_share":  # a share, not a gap: no sign
            return f"{100 * float(v):.2f}%"
        if c.startswith("latency") or c.startswith("plan_ms"):
            return f"{float(v):.3g}"
        if isinstance(v, float):
            return f"{v:.4f}"
        return str(v)

    table = [[heads.get(c, c) for c in cols]]
    table += [[fmt(c, r.get(c, "")) for c in cols] for r in rows]
    widths = [max(len(row[i]) for row in table) for i in range(len(cols))]
    lines = [
        "  ".join(
            cell.rjust(w) if i else cell.ljust(w)
            for i, (cell, w) in enumerate(zip(row, widths, strict=True))
        )
        for row in table
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    lines += [
        "  " + text.format(unit=f", in {unit}" if unit else "")
        for keys, text in LEGEND
        if any(k in cols for k in keys)
    ]
    return "\n".join(lines)


# How long a stopped run may spend on its final policy test: at vrp-agent 10x30 the full
# test (two lookahead rows of 100 episodes) took 2-3 minutes, and `gpp up` kills a child
# that has not stopped 10 s after its SIGTERM (docs/faults.md, "Stopping"). The learner
# and gpp train count it from the moment their loop stopped (the checkpoint included).
STOP_TEST_S = 2.0


def final_report(
    problem: Problem,
    q,
    episodes: int,
    seed: int,
    stop: Callable[[], bool],
    budget_s: float,
    counts=None,
) -> tuple[list[dict[str, object]] | None, str]:
    """``policy_report`` at the end of a run: in full after a normal end (cut short if
    ``stop()`` turns true meanwhile), at most ``budget_s`` seconds after a stopped one.
    Returns (rows, "") or (None, the line that says it was cut short)."""
    t0 = time.monotonic()
    if stop():
        hook = lambda: time.monotonic() - t0 > budget_s  # noqa: E731
        limit = f"{max(budget_s, 0):.1f} s were left after the stop"
    else:
        hook, limit = stop, "a stop request"
    try:
        with stop_hook(hook):
            return policy_report(problem, q, episodes, seed, counts=counts)[1], ""
    except CutShort:
        took = time.monotonic() - t0
        return None, f"final policy test cut short after {took:.1f} s ({limit}): no result"


def policy_report(
    problem: Problem, q, episodes: int, seed: int, reject_outliers: bool = True, counts=None
):
    """Learned table vs greedy (vs the exact optimum where it is defined) on one set of
    seeded test episodes: (tests, rows of ``compare``). ``counts``, the learner's update
    counts where it keeps them, let a problem add rows fitted to the table (vrp-agent's
    learned_factored)."""
    start = start_states(problem, episodes, seed)
    own = getattr(problem, "policy_test", None)
    if own is not None:  # a problem with its own rows and reference (vrp-agent)
        tests, reference = own(q, start, seed, counts=counts)
        return tests, compare(tests, reject_outliers=reject_outliers, reference=reference)
    tests = [
        run_policy(problem, table_policy(q), start, name="learned", seed=seed),
        run_policy(problem, greedy_policy, start, name="greedy", seed=seed),
    ]
    try:
        tests.append(optimal_test(problem, start))
    except ParamError as exc:
        print(f"(no exact optimum: {exc})")
    return tests, compare(tests, reject_outliers=reject_outliers)
