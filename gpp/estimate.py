"""How long a run will take, from a probe of about a second, before anything starts.

Only ``policy=lookahead`` (``learner=rollout_pi``) needs it: every decision simulates every
slot of every episode to the end of the episode with each base (the table and greedy), so
one episode costs about D^2 / 2 base decisions on B x K rows, D the decisions per episode.
With interruptible options every option end re-decides every agent, and D grows from 30 to
about 285 at 10 agents x 30 tasks: a run that never finishes one episode (issue 9).

The probe measures, on the real problem, what that model needs:

- D, on a few episodes of the greedy heuristic run to the end (its decisions are counted,
  not timed);
- the mean time g of one decision of each base (the table, read through ``observe``, and
  greedy) on the row counts the run simulates: B x K for an actor's batch, E_test x K for
  the policy test, timed there because the cost is far from linear in rows (per-call
  overhead dominates small batches: at 10x30 one row costs as much as four). While all
  rows are live a decision costs about the same at every phase of the episode.

An actor's wave of B episodes then costs sum over bases of g D (D + 1) / 2 (decision d
finishes every slot with D - d decisions) plus one decision per step that applies the
slots, ``ceil(E / (A B))`` waves per actor, slowed when the actors and the learner
outnumber the cores (the estimate is for an otherwise idle machine), and times
``OVERHEAD`` for what the model leaves out. The policy test runs learned_lookahead (two
bases) and greedy_rollout (one) over all test episodes at once. docs/results/estimate.md
measures its accuracy.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass

import numpy as np

from gpp import kernels
from gpp.problems.base import Batch, Problem

PROBE_ROWS = 4  # episodes of the greedy run that measures D
# What a fleet spends besides the actors' lookahead: processes, router and recorder
# starting and stopping, the other policy-test rows (docs/results/estimate.md).
FIXED_S = 10.0
# What the model leaves out of a lookahead decision (copying B x K states per base,
# scoring, the rollout's own observation): measured 1 / (estimated / measured wave) on six
# in-process waves, 3x3 to 10x30 (bench/estimate_accuracy.py), median 1.6.
OVERHEAD = 1.6


@dataclass(frozen=True)
class Estimate:
    """A run's estimated wall time and what it is made of."""

    seconds: float  # the whole run: fixed + training + policy test
    train_s: float
    test_s: float
    decisions: float  # D: decisions per episode (greedy's; the lookahead's are similar)
    rows_per_episode: float  # training rows the learner gets per episode (D x valid slots)
    probe_s: float  # what the probe itself took
    lower_bound: bool  # the probe ran out of time: D (and so the estimate) is at least this
    load: float = 0.0  # the other load the training time was slowed for

    def describe(self) -> str:
        """``about 2.1 h (training 1.5 h, policy test 36 min)``; ``at least`` for a bound."""
        how = "at least" if self.lower_bound else "about"
        return (
            f"{how} {human(self.seconds)} (training {human(self.train_s)}, policy test "
            f"{human(self.test_s)})"
        )


def human(seconds: float) -> str:
    """``45 s``, ``12 min``, ``2.1 h``."""
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def _steps(problem: Problem, state: Batch, policy, rng, timeout: int, k: int | None, until):
    """Run ``policy`` for ``k`` decisions (None: to the end) or until the clock passes
    ``until``: (seconds per decision, decisions per row, finished)."""
    times, decisions = [], np.zeros(len(state))
    while k is None or len(times) < k:
        budget = np.maximum(timeout - state["t"], 0)
        live = ~problem.done(state) & (budget > 0)
        if not live.any():
            return times, decisions, True
        if time.perf_counter() > until:
            return times, decisions, False
        t0 = time.perf_counter()
        # As ``run_to_end`` does it: finished episodes drop out of a copied sub-batch.
        idx = np.flatnonzero(live)
        sub = state if idx.size == len(state) else state.take(idx)
        s = problem.observe(sub) if policy is not None else None
        action = problem.greedy(sub) if policy is None else policy(problem, sub, s)
        problem.decide(sub, np.asarray(action, np.int64), rng, budget=budget[idx])
        if sub is not state:
            state.put(idx, sub)
        times.append(time.perf_counter() - t0)
        decisions += live
    return times, decisions, False


def probe(
    config,
    problem: Problem,
    *,
    actors: int = 1,
    test_episodes: int = 0,
    cores: int | None = None,
    load: float = 0.0,
    budget_s: float = 1.5,
) -> Estimate | None:
    """The run's estimated wall time (see the module docstring); None for a policy whose
    cost the lookahead model does not describe (every policy but ``lookahead``). ``load``
    is what else runs on the ``cores``: none by default, so the estimate is for an otherwise
    idle machine and a refusal never overstates (the load average was no guide: it counts
    the commands run just before, and a fleet's own processes)."""
    if config.policy != "lookahead":
        return None
    from gpp.evaluation import table_policy
    from gpp.train import build_learner

    rng = np.random.default_rng([config.seed, 0xE5])
    timeout = config.t_max
    # One-off costs of a process's first calls (imports, caches, loading or compiling the
    # kernels of gpp/kernels.py) are not the run's, and the run pays them anyway: they
    # come before the probe's clock and budget.
    kernels.warm()  # the agent view's first option may run only after several decisions
    warm = problem.reset(rng, 1)
    problem.observe(warm)
    problem.decide(warm, problem.greedy(warm), rng, budget=np.full(1, timeout))
    start = time.perf_counter()
    until = start + budget_s
    # Greedy to the end on a few episodes: D, the decisions per episode.
    small = problem.reset(rng, PROBE_ROWS)
    g_times, d_rows, finished = _steps(problem, small, None, rng, timeout, None, until)
    decisions = float(d_rows.mean()) if len(g_times) else 1.0
    q = build_learner(config, None, problem.n_states, problem.n_actions).snapshot(copy=False).q
    bases = {"table": table_policy(q), "greedy": None}
    A = problem.n_actions

    def decision_s(rows: int, share: float) -> dict[str, float]:
        # Seconds of one decision of each base on ``rows`` rows: the mean over as many as
        # ``share`` of the budget left allows (not the median: in the agent view most
        # decisions only allocate, and the one that completes the allocation runs the option).
        state, out = problem.reset(rng, rows), {}
        for name, base in bases.items():
            stop = time.perf_counter() + max(share * (until - time.perf_counter()), 0.05)
            times, _, _ = _steps(problem, state.copy(), base, rng, timeout, None, stop)
            out[name] = float(np.mean(times)) if times else 0.0
        return out

    def lookahead_s(per: dict[str, float], names: tuple[str, ...], policies: int = 1) -> float:
        # A wave: decision d applies every slot (one greedy-sized decision per lookahead
        # policy) and finishes it with each base (D - d decisions), D (D + 1) / 2 in all.
        sims = sum(per[n] for n in names) * decisions * (decisions + 1) / 2
        return sims + decisions * per["greedy"] * policies

    run = decision_s(config.batch * A, 0.3 if test_episodes > 0 else 0.5)
    wave = lookahead_s(run, ("table", "greedy"))
    cores = cores or os.cpu_count() or 1
    # The actors share the cores with the learner and recorder (about half a core at
    # most, measured at 10x30) and with ``load``.
    slow = max(1.0, (actors + 0.5 + load) / cores)
    waves = math.ceil(config.episodes / (actors * config.batch))
    train_s = waves * wave * slow * OVERHEAD
    test_s = 0.0
    if test_episodes > 0:
        # learned_lookahead (table and greedy) and greedy_rollout (greedy) over all at once.
        test_s = OVERHEAD * lookahead_s(
            decision_s(test_episodes * A, 0.5), ("table", "greedy", "greedy"), policies=2
        )
    valid = getattr(problem, "valid_actions", None)
    slots = A
    if valid is not None:
        slots = float(np.mean(np.sum(valid(problem.observe(problem.reset(rng, 16))), axis=1)))
    return Estimate(
        seconds=FIXED_S + train_s + test_s,
        train_s=train_s,
        test_s=test_s,
        decisions=decisions,
        rows_per_episode=decisions * slots,
        probe_s=time.perf_counter() - start,
        lower_bound=not finished,
        load=load,
    )


def work_done(transitions: float, est: Estimate, episodes: int) -> float:
    """Share of the training done after ``transitions`` learner rows, for an ETA before any
    episode has finished: rows against the estimate's rows per episode. Rows arrive at a
    steady rate while a decision's cost falls along the episode, so from the first rows on
    (the first, dearest decision done) this runs a little ahead; measured in
    docs/results/estimate.md."""
    return min(1.0, max(transitions, 0.0) / max(est.rows_per_episode * episodes, 1.0))


def describe_refusal(
    est: Estimate, alt: Estimate | None, max_hours: float, actors: int, what: str = "actors"
) -> str:
    """The one line that refuses a run over ``max_hours``: the estimate, what dominates it,
    and what to run instead (``alt``: the same run with interrupt=false, if probed)."""
    part = "training" if est.train_s >= est.test_s else "the policy test's lookahead rows"
    why = (
        f"{part} dominates: {est.decisions:.0f} decisions per episode, each simulating every "
        "slot to the episode's end, so an episode costs about D^2/2 simulated decisions"
    )
    # Without ``alt`` the run is not interruptible: interrupt=false is no way out.
    instead = ""
    if alt is not None:
        how = "at least" if alt.lower_bound else "about"
        instead = f"interrupt=false ({how} {human(alt.seconds)}), "
        why += " (interrupt=true re-decides every agent at every option end)"
    return (
        f"run refused: estimated {est.describe()} with {actors} {what}, over --max-hours "
        f"{max_hours:g}; {why}; use {instead}fewer --episodes or --test-episodes, "
        "--policy pi3 --learner smdp_q (no lookahead), or more actors on more cores; "
        "--max-hours N or --no-estimate runs it anyway"
    )


def add_estimate_args(p) -> None:
    """`--max-hours` and `--no-estimate`, as `gpp up` and `gpp train` take them."""
    p.add_argument(
        "--max-hours",
        type=float,
        default=1.0,
        help="refuse, before anything starts, a run whose up-front estimate (a probe of "
        "about a second; policy=lookahead only) exceeds this many hours (default 1)",
    )
    p.add_argument(
        "--no-estimate", action="store_true", help="start without the up-front time estimate"
    )


def check_hours(max_hours: float) -> None:
    """--max-hours must be a positive number of hours (checked even when not probing)."""
    from gpp.params import ParamError

    if not 0 < max_hours < 1e6:  # NaN fails too
        raise ParamError(
            f"parameter 'max-hours' = {max_hours} is out of range: must be in (0, 1e6)"
        )


def check_budget(
    config, *, actors: int, test_episodes: int, max_hours: float, what: str = "actors"
) -> Estimate | None:
    """Probe ``config`` and refuse it (ParamError, one line) when the estimate exceeds
    ``max_hours``; the estimate otherwise (None: not estimated). With interrupt=true the
    refusal also probes interrupt=false and quotes its time. Shared by `gpp up` and
    `gpp train` (``what`` names the workers in the line: actors, or the one process)."""
    import dataclasses

    from gpp.params import ParamError
    from gpp.train import make_problem

    check_hours(max_hours)

    def run(cfg):
        problem = make_problem(cfg.problem, cfg.overrides)
        return probe(cfg, problem, actors=actors, test_episodes=test_episodes)

    est = run(config)
    if est is None or est.seconds <= 3600 * max_hours:
        return est
    alt = None
    if (config.overrides or {}).get("interrupt"):
        alt = run(dataclasses.replace(config, overrides={**config.overrides, "interrupt": False}))
    raise ParamError(describe_refusal(est, alt, max_hours, actors, what))
