"""The learner's policy tests in slices (learner_service/policy_tests.py): the same figures
as a whole test, bit for bit, whatever the slice; a stop cuts one short; one at a time."""

import numpy as np
import pytest

from gpp import evaluation as ev
from gpp.problems import make
from learner_service import policy_tests
from learner_service.policy_tests import PolicyTests


def _same(a: ev.PolicyTest, b: ev.PolicyTest) -> None:
    for field in ("steps", "length", "distance", "completed"):
        assert np.array_equal(getattr(a, field), getattr(b, field)), field


@pytest.mark.parametrize(
    "name, overrides",
    [
        ("vrp", {"n": 2, "m": 3}),
        ("vrp", {"n": 2, "m": 3, "p_fail": 0.1}),  # random draws: their order must not change
        ("vrp-agent", {"n": 3, "m": 5}),
    ],
)
def test_a_test_in_slices_gives_the_whole_tests_figures(name, overrides):
    problem = make(name, **overrides)
    start = ev.start_states(problem, 64, 7)
    rng = np.random.default_rng(3)
    q = rng.normal(size=(problem.n_states, problem.n_actions))
    whole_greedy = ev.run_policy(problem, ev.greedy_policy, start, name="greedy", seed=5)
    whole = ev.run_policy(problem, ev.table_policy(q), start, name="learned", seed=5)
    tests = PolicyTests(problem, start, 5, lambda: False)
    assert tests.start(q.copy(), version=11, tag="operator")
    assert not tests.start(q, version=12)  # one at a time
    slices, out = 0, None
    while out is None:
        out = tests.advance(0.0)  # the smallest slice: one batched decision
        slices += 1
    assert slices > 2 and not tests.busy
    assert out.version == 11 and out.tag == "operator" and not out.stopped
    _same(out.greedy, whole_greedy)
    _same(out.learned, whole)
    both = whole.completed & whole_greedy.completed
    assert out.gap == pytest.approx(
        whole.length[both].mean() / whole_greedy.length[both].mean() - 1
    )
    # Greedy's figures are kept: the next test runs only the table.
    again = tests.run(q, version=13)
    assert again.greedy is out.greedy and again.version == 13
    _same(again.learned, whole)


def test_a_stop_request_cuts_a_test_short_and_abandon_gives_it_up():
    problem = make("vrp", n=2, m=3)
    start = ev.start_states(problem, 32, 1)
    q = np.zeros((problem.n_states, problem.n_actions))
    stop = []
    tests = PolicyTests(problem, start, 0, lambda: bool(stop))
    tests.start(q, version=1)
    assert tests.advance(0.0) is None
    stop.append(True)
    out = tests.advance(0.0)
    assert out is not None and out.stopped and out.learned is None and out.gap is None
    assert not tests.busy and tests.advance() is None
    stop.clear()
    tests.start(q, version=2)
    tests.advance(0.0)
    gone = tests.abandon()
    assert gone is not None and gone.learned is None and not gone.stopped
    assert tests.abandon() is None and not tests.busy


def test_beyond_a_chunk_the_test_is_each_chunks_own_whole_test(monkeypatch):
    # Chunks bound one slice's time at any number of test episodes; chunk k draws from
    # seed + k. With failures (random draws), 40 episodes in chunks of 16: 16, 16, 8.
    monkeypatch.setattr(policy_tests, "CHUNK", 16)
    problem = make("vrp", n=2, m=3, p_fail=0.1)
    start = ev.start_states(problem, 40, 2)
    q = np.random.default_rng(0).normal(size=(problem.n_states, problem.n_actions))
    out = PolicyTests(problem, start, 9, lambda: False).run(q, version=1)
    for name, got, policy in (
        ("greedy", out.greedy, ev.greedy_policy),
        ("learned", out.learned, ev.table_policy(q)),
    ):
        parts = [
            ev.run_policy(problem, policy, start.take(np.arange(a, min(40, a + 16))), seed=9 + k)
            for k, a in enumerate(range(0, 40, 16))
        ]
        assert got.extra["chunks"] == 3, name
        for field in ("steps", "length", "distance", "completed"):
            want = np.concatenate([getattr(p, field) for p in parts])
            assert np.array_equal(getattr(got, field), want), (name, field)
