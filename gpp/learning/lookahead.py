"""Decision-time lookahead: a rollout policy over one or more base policies.

At each decision, every valid action is tried on a copy of the full state and each base
policy (the learned table's greedy policy, the hand-coded heuristic, ...) is run from
there to the end of the episode in the problem's own simulator; the action with the
shortest completion (then the least distance) is taken, ties to the lowest action index.
This is the rollout algorithm of approximate dynamic programming (Bertsekas, Tsitsiklis
and Wu 1997) with several base heuristics.

Why it cannot lose to its bases on deterministic instances: the base's own action is one
of the actions tried, so the chosen continuation is never longer than the base's from the
current state; the next decision then starts exactly where that continuation went, and
again one of its candidates is the base's continuation from there. The completion time
the policy commits to therefore never increases along the episode, and the final one is
at most the base's from the start (a test checks this episode by episode against greedy).
With stochastic dynamics a completion is a sampled estimate and the guarantee holds in
expectation only if the rollouts are averaged: ``samples`` = K averages K futures per
action, on common random numbers across the actions of a row as far as the simulator
allows (see ``LookaheadPolicy``); the default K = 1 simulates each action once.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from gpp.keyed_noise import row_keys, set_keys, without_keys
from gpp.problems.base import Batch, Problem

BasePolicy = Callable[[Problem, Batch, np.ndarray], np.ndarray]


def run_to_end(problem: Problem, state: Batch, policy: BasePolicy, rng, timeout: int) -> None:
    """Run ``policy`` in place until every episode of ``state`` is done or timed out."""
    from gpp.evaluation import check_stop, greedy_policy

    # The heuristic reads the full state only, so its abstract state need not be built.
    needs_s = policy is not greedy_policy
    while True:
        budget = np.maximum(timeout - state["t"], 0)
        live = ~problem.done(state) & (budget > 0)
        idx = np.flatnonzero(live)
        if idx.size == 0:
            return
        check_stop("lookahead rollout")  # one decision of a policy test can take seconds
        # Finished episodes drop out, so the cost follows the episodes still running.
        sub = state if idx.size == len(state) else state.take(idx)
        s = problem.observe(sub) if needs_s else np.zeros(len(sub), np.int64)
        action = np.asarray(policy(problem, sub, s), dtype=np.int64)
        problem.decide(sub, action, rng, budget=budget[idx])
        if sub is not state:
            state.put(idx, sub)


def tie_break(problem, sim, main, tie, rowwise: bool) -> np.ndarray:
    """``main`` plus less than 1e-6 of ``tie``, inf where the episode did not finish.

    The tie-breaker cannot outweigh a real difference in the main score. Scaled by the
    batch's largest tie (the original lookahead) it compares rows of one batch only; with
    common random numbers each action is its own batch, so it is scaled row by row.
    """
    scale = 1.0 + (tie if rowwise else tie.max())
    return np.where(problem.done(sim), main + 1e-6 * tie / scale, np.inf)


class LookaheadPolicy:
    """Rollout policy: try each action, finish with each base, keep the best (see module).

    ``samples`` = K averages each action's completion over K sampled futures. With
    ``crn`` they are common random numbers: every copy of a row is keyed by the row and
    the future (gpp/keyed_noise.py), so all its actions meet the same gust, action
    failure and task wander at the same simulated time, however the batch shrinks, and
    their difference carries much less noise than two independent futures do.
    (Until 2026-12-22 ``crn`` gave each action its own batch from the same generator
    seed, which kept the draws aligned only while the batches shrank alike; the _crn rows
    measured then in docs/results/ are that older scheme.) K = 1 without ``crn`` is the
    original lookahead, bit for bit.

    ``protect`` = z > 0 (with K >= 2) keeps the first base's own action unless the best
    action's completion is shorter by more than z standard errors of their paired
    difference over the K futures. Taking the shortest of several noisy means favours
    whichever action drew lucky futures: at 3x5 with p_fail = 0.1 and six slots, the
    rollout over exact routes with one future was 11.7% longer than those routes alone.
    On a deterministic world every error is 0, so any real improvement is still taken.

    ``decisions`` and ``simulated`` count decisions made and rows simulated, so a caller
    can report the lookahead's cost; ``decided`` counts rows decided and ``kept`` those
    where ``protect`` kept the first base's action.
    """

    def __init__(
        self,
        bases: Sequence[BasePolicy],
        timeout: int | None = None,
        seed: int = 0,
        samples: int = 1,
        crn: bool = False,
        protect: float = 0.0,
    ):
        if not bases:
            raise ValueError("a lookahead needs at least one base policy")
        if samples < 1:
            raise ValueError(f"samples must be >= 1, got {samples}")
        if not (np.isfinite(protect) and protect >= 0):
            raise ValueError(f"protect must be a finite number >= 0, got {protect!r}")
        if protect > 0 and samples < 2:
            raise ValueError("protect needs samples >= 2: one future gives no standard error")
        self.bases = list(bases)
        self.timeout = timeout
        self.seed = seed
        self.samples = samples
        self.crn = bool(crn)
        self.protect = float(protect)
        self.decisions = self.simulated = 0
        self.decided = self.kept = 0  # rows decided; of them, kept by ``protect``

    # K = 1 without crn runs the original single batch seeded by (seed, decision); a
    # subclass that always seeded futures by (seed, decision, k) turns it off.
    one_future_batch = True

    # -- hooks a subclass may change -------------------------------------------------------
    def _hide(self, problem: Problem, batch: Batch, rng: np.random.Generator) -> None:
        """Replace what the policy may not read in a simulated copy (nothing here)."""

    def _score(self, problem: Problem, sim: Batch) -> np.ndarray:
        """Completion score of finished simulations: steps, then total distance."""
        m = problem.episode_metrics(sim)
        return tie_break(problem, sim, m["steps"], m["distance"], self.crn)

    # -- scoring ----------------------------------------------------------------------------
    def _simulate(self, problem, first, acts, rng, base_rngs, budget, timeout) -> np.ndarray:
        """Apply ``acts`` to the copies ``first`` and finish each with every base (base i
        on ``base_rngs[i]``); the best score per row."""
        self._hide(problem, first, rng)
        problem.decide(first, acts, rng, budget=budget)
        best = np.full(len(first), np.inf)
        for base, g in zip(self.bases, base_rngs, strict=True):
            sim = first.copy() if len(self.bases) > 1 else first
            run_to_end(problem, sim, base, g, timeout)
            best = np.minimum(best, self._score(problem, sim))
        return best

    def scores(
        self, problem: Problem, state: Batch, s: np.ndarray, rng: np.random.Generator | None = None
    ) -> np.ndarray:
        """(B, A) completion score of each action, the mean over ``samples`` futures: steps
        first, then total distance (inf where a future timed out, and for invalid actions).

        ``rng`` drives the simulated futures (default: generators seeded by ``seed`` and the
        decision count); a rollout passes its own so that a seed fixes the whole run.
        """
        B, A = len(state), problem.n_actions
        timeout = problem.t_max if self.timeout is None else self.timeout
        budget = np.maximum(timeout - state["t"], 0)
        nb = len(self.bases)
        rows, acts = np.repeat(np.arange(B), A), np.tile(np.arange(A), B)
        self.simulated += B * A * self.samples
        if self.samples == 1 and not self.crn and self.one_future_batch:
            # One future for all B x A rows in one batch: the original lookahead.
            if rng is None:
                rng = np.random.default_rng([self.seed, self.decisions])
            first = without_keys(state.take(rows))  # never the episode's own noise
            out = self._simulate(problem, first, acts, rng, [rng] * nb, budget[rows], timeout)
            out = out.reshape(B, A)
        else:
            if rng is None:
                seeds = [[self.seed, self.decisions, k] for k in range(self.samples)]
            else:
                seeds = [[int(x)] for x in rng.integers(0, 2**63 - 1, size=self.samples)]
            futures = np.zeros((self.samples, B, A))
            for k, ent in enumerate(seeds):
                g = np.random.default_rng(ent)
                first = state.take(rows)
                if self.crn:
                    # Every action of a row gets the row's key: the same draws at the same
                    # time, however the batch shrinks (gpp/keyed_noise.py).
                    set_keys(first, row_keys(*ent, rows=B)[rows])
                else:  # a keyed episode's own future noise is not the policy's to read
                    without_keys(first)
                sc = self._simulate(problem, first, acts, g, [g] * nb, budget[rows], timeout)
                futures[k] = sc.reshape(B, A)
            self._futures = futures
            out = futures.mean(axis=0)
        valid = getattr(problem, "valid_actions", None)
        if valid is not None:
            out = np.where(valid(s), out, np.inf)
        return out

    def _keep_incumbent(self, futures: np.ndarray, pick: np.ndarray, inc: np.ndarray):
        """Rows (B,) where ``pick`` is not shorter than ``inc`` by ``protect`` standard
        errors of their paired difference over the futures: the noise could explain it."""
        b = np.arange(len(pick))
        with np.errstate(invalid="ignore"):
            d = futures[:, b, pick] - futures[:, b, inc]  # (K, B)
            mean = d.mean(axis=0)
            se = d.std(axis=0, ddof=1) / np.sqrt(d.shape[0])
            better = mean < -self.protect * se
        # A timed-out incumbent loses to any action whose every future finished.
        better |= ~np.isfinite(futures[:, b, inc]).all(axis=0) & np.isfinite(
            futures[:, b, pick]
        ).all(axis=0)
        return (pick != inc) & ~better

    def __call__(self, problem: Problem, state: Batch, s: np.ndarray) -> np.ndarray:
        live = ~problem.done(state)
        action = np.zeros(len(state), np.int64)
        idx = np.flatnonzero(live)
        if idx.size:
            sub = state.take(idx)
            sc = self.scores(problem, sub, s[idx])
            pick = sc.argmin(axis=1)
            # Every action timed out: keep the first base's own choice.
            stuck = ~np.isfinite(sc.min(axis=1))
            if stuck.any() or self.protect > 0:
                own = np.asarray(self.bases[0](problem, sub, s[idx]), np.int64)
                pick[stuck] = own[stuck]
                if self.protect > 0:
                    keep = self._keep_incumbent(self._futures, pick, own)
                    pick[keep] = own[keep]
                    self.kept += int(keep.sum())
            action[idx] = pick
            self.decided += idx.size
        self.decisions += 1
        return action
