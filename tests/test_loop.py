"""The one rollout loop against fakes of its two seams (as Acme tests its actors): how steps
are grouped, when finished episodes are handed over, and when a new snapshot is adopted."""

import numpy as np
import pytest

from gpp.core import Learner, PolicySource, Saveable, TransitionSink
from gpp.learning.behaviour import EpsilonGreedy
from gpp.learning.learners import PolicySnapshot, make_learner
from gpp.loop import RolloutLoop
from gpp.problems import make
from gpp.rollout import Rollout


class FakeSink:
    def __init__(self):
        self.groups = []

    def write(self, batch, finished):
        self.groups.append((len(batch), [r.episode for r in finished]))


class FakeSource:
    """Hands out a new version on every call, so each adoption is visible."""

    def __init__(self, shape):
        self.shape, self.version, self.calls = shape, 0, 0

    def latest(self):
        self.calls += 1
        self.version += 1
        return PolicySnapshot(self.version, np.zeros(self.shape), {})


def chain_rollout(batch=4):
    problem = make("chain", length=4)
    policy = EpsilonGreedy(problem.n_actions, greedy_prob=0.0)  # random walk: uneven ends
    return Rollout(problem, policy, batch=batch, seed=1, t_max=50)


def test_the_fakes_and_the_real_pieces_fit_the_seams():
    assert isinstance(FakeSink(), TransitionSink) and isinstance(FakeSource((1, 1)), PolicySource)
    learner = make_learner("smdp_q", 4, 2)
    assert isinstance(learner, Learner) and isinstance(learner, Saveable)


@pytest.mark.parametrize("every", [1, 3])
def test_groups_episodes_and_adoption(every):
    ro = chain_rollout()
    sink, source = FakeSink(), FakeSource((4, 2))
    loop = RolloutLoop(ro, sink, source, update_every=every, budget=30)
    loop.run()
    sizes = [n for n, _ in sink.groups]
    # Full groups of `every` steps of B rows, then at most one shorter one at the budget.
    assert all(n == every * ro.B for n in sizes[:-1]) and 0 < sizes[-1] <= every * ro.B
    handed = [e for _, eps in sink.groups for e in eps]
    assert len(handed) == len(set(handed)) == ro.episodes_finished >= 30
    assert source.calls == len(sink.groups) + 1  # after every write, and once at the end
    assert ro.snapshot.version == source.version
    assert not loop.holding


def test_without_a_budget_steps_are_held_until_the_group_is_full():
    ro = chain_rollout()
    sink, source = FakeSink(), FakeSource((4, 2))
    loop = RolloutLoop(ro, sink, source, update_every=5)
    for _ in range(4):
        assert loop.step() is False
    assert sink.groups == [] and loop.holding and ro.snapshot.version == -1
    assert loop.step() is True and len(sink.groups) == 1 and ro.snapshot.version == 1
    with pytest.raises(ValueError, match="budget"):
        loop.run()
