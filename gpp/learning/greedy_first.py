"""A joint-option problem whose action 0 is the greedy heuristic's own option.

Rollout policy iteration (gpp/learning/rollout_pi.py) scores each action against action
0, the base policy's choice, as it is on the agent view (slot 0 = greedy). On a joint
view (vrp, taxi) action 0 is "every agent unallocated", which is never valid while tasks
are open, so there nothing would be learned. This wrapper gives action 0 that meaning:
it runs whatever the greedy heuristic picks in the full state, every other action is the
problem's own option of the same index. Nothing is lost: option 0 was only ever valid
when no task is open, where greedy also leaves everybody idle.

It is what taxi's ``greedy_first=true`` builds (gpp.problems registry; with
``reference=route`` action 0 is the route plan's option instead, gpp/learning/taxi_route.py),
so the learner, the actors and every reader of the table agree on what action 0 means; its
policy test adds a lookahead row over {table, action 0} (``TEST_LOOKAHEAD``), and the
reference's own row.
"""

from __future__ import annotations

import numpy as np

from gpp.problems.base import Batch, Decision, Problem


class GreedyFirst:
    """``problem`` with action 0 = its greedy option (see module); the rest delegates.

    With ``reference`` (a base policy on ``problem``: (problem, state, s) -> option), action
    0 runs that policy's option instead, e.g. taxi's route plan (gpp/learning/taxi_route.py):
    the table then learns where deviating from the plan pays.
    """

    def __init__(self, problem: Problem, reference=None):
        self.base = problem
        self.reference = reference

    def __getattr__(self, name):
        if name in ("base", "reference"):  # not set yet (copy, pickle): no recursion
            raise AttributeError(name)
        return getattr(self.base, name)

    def reference_option(self, state: Batch) -> np.ndarray:
        """The problem's own option that action 0 stands for, per episode."""
        if self.reference is None:
            return self.base.greedy(state)
        return np.asarray(self.reference(self.base, state, None), dtype=np.int64)

    def joint(self, state: Batch, action: np.ndarray) -> np.ndarray:
        """The problem's own option index of each action."""
        action = np.asarray(action, dtype=np.int64)
        if not (action == 0).any():
            return action
        return np.where(action == 0, self.reference_option(state), action)

    def decide(self, state, action, rng, gamma=1.0, budget=None) -> Decision:
        return self.base.decide(state, self.joint(state, action), rng, gamma, budget)

    def greedy(self, state: Batch) -> np.ndarray:
        return np.zeros(len(state), np.int64)

    def valid_actions(self, s: np.ndarray) -> np.ndarray:
        ok = np.asarray(self.base.valid_actions(s)).copy()
        ok[:, 0] = True
        return ok

    def reset_where(self, state: Batch, mask: np.ndarray, rng: np.random.Generator) -> None:
        self.base.reset_where(state, mask, rng)

    def policy_test(self, q, start: Batch, seed: int, counts=None):
        """The policy test's rows on ``start`` and the reference of their gaps: learned
        (the table alone, one look-up per decision), learned_lookahead (the rollout over
        {table, action 0} with ``TEST_LOOKAHEAD``'s settings, planning on draws of every
        hidden destination, never on the true one) and greedy; gaps are to greedy (taxi
        has no exact optimum once destinations are hidden)."""
        from gpp import evaluation as ev
        from gpp.learning.observed_lookahead import ObservedLookahead

        # ev.greedy_policy is action 0 here: the reference (greedy's or the plan's option).
        look = ObservedLookahead([ev.table_policy(q), ev.greedy_policy], **TEST_LOOKAHEAD)
        tests = [
            ev.run_policy(self, ev.table_policy(q), start, name="learned", seed=seed),
            ev.run_policy(self, look, start, name="learned_lookahead", seed=seed),
            # On the problem itself: here greedy's action 0 would be the reference.
            ev.run_policy(
                ev.heuristic_problem(self), ev.greedy_policy, start, name="greedy", seed=seed
            ),
        ]
        if self.reference is not None:
            tests.append(
                ev.run_policy(
                    self.base,
                    self.reference,
                    start,
                    name=getattr(self.reference, "name", "reference"),
                    seed=seed,
                )
            )
        return tests, "greedy"


# The test's lookahead: 16 futures per option on each row's keyed numbers (the same
# destinations and noise for every option), scored by length + 0.5 x distance, and the
# table's own option kept unless another is one paired standard error better. Chosen for
# loiter on validation seed 777 (docs/results/taxi.md, "a lookahead over the plan"); the
# actors' rollouts keep one draw per option, since the table averages over its visits.
TEST_LOOKAHEAD = {
    "samples": 16,
    "crn": True,
    "objective": "sum",
    "distance_weight": 0.5,
    "protect": 1.0,
}
