"""vrp start-state layouts (uniform, clustered, depot): distributions, seeding, bad input."""

import numpy as np
import pytest

from gpp.params import ParamError
from gpp.problems import make


def _draw(layout, seed=3, batch=2000, **kw):
    p = make("vrp", n=3, m=6, layout=layout, **kw)
    return p, p.reset(np.random.default_rng(seed), batch)


def test_uniform_is_the_draw_of_example_6():
    # The default layout draws exactly what the vrp drew before layouts existed: agents,
    # headings, wind, hour, then tasks, each uniform, in that order.
    p, s = _draw("uniform", batch=50)
    rng = np.random.default_rng(3)
    pos = rng.random((50, 3, 2)) * p.params.w
    rng.random((50, 3))  # heading
    rng.random(50)  # wind direction
    rng.random(50)  # hour
    task = rng.random((50, 6, 2)) * p.params.w
    # Rows redrawn because they started on the goal are rare; compare the others.
    same = np.all(np.isclose(s["pos"], pos), axis=(1, 2))
    assert same.mean() > 0.9
    np.testing.assert_array_equal(s["task"][same], task[same])
    assert make("vrp", n=3, m=6).params.layout == "uniform"


@pytest.mark.parametrize("layout", ["uniform", "clustered", "depot"])
def test_same_seed_same_episodes_other_seed_others(layout):
    _, a = _draw(layout, seed=5, batch=64)
    _, b = _draw(layout, seed=5, batch=64)
    _, c = _draw(layout, seed=6, batch=64)
    for key in ("pos", "task", "done"):
        np.testing.assert_array_equal(a[key], b[key])
    assert not np.allclose(a["task"], c["task"])


def test_clustered_tasks_lie_around_few_centres():
    p, s = _draw("clustered", clusters=1, spread=0.05)
    w = p.params.w
    task = s["task"]
    assert task.min() >= 0.0 and task.max() <= w
    # One centre: the tasks' spread about their mean is the layout's spread (clipping at
    # the edges only shrinks it), far below the uniform layout's w / sqrt(12).
    sd = task.std(axis=1).mean()
    assert 0.03 * w < sd < 0.055 * w
    _, u = _draw("uniform")
    assert u["task"].std(axis=1).mean() > 0.25 * w

    # Several centres: nearest-neighbour distances between tasks are much shorter than in
    # the uniform layout.
    def nearest(t):
        d = np.linalg.norm(t[:, :, None] - t[:, None, :], axis=-1)
        d[:, np.arange(t.shape[1]), np.arange(t.shape[1])] = np.inf
        return d.min(axis=2).mean()

    _, c3 = _draw("clustered", clusters=3)
    assert nearest(c3["task"]) < 0.5 * nearest(u["task"])
    # Agents are still uniform.
    assert abs(c3["pos"].mean() / w - 0.5) < 0.02


def test_depot_agents_start_together_tasks_stay_uniform():
    p, s = _draw("depot")
    pos = s["pos"]
    np.testing.assert_array_equal(pos, np.repeat(pos[:, :1], 3, axis=1))
    # The depot itself is uniform over the world, different per episode.
    assert abs(pos[:, 0].mean() / p.params.w - 0.5) < 0.02
    assert len(np.unique(pos[:, 0, 0])) == len(pos)
    # Tasks are the uniform layout's (the depot is drawn after them).
    _, u = _draw("uniform")
    same = ~np.any(s["done"], axis=1) & ~np.any(u["done"], axis=1)
    np.testing.assert_array_equal(s["task"][same][:100], u["task"][same][:100])


def test_agent_view_and_its_wrapped_vrp_share_the_layout():
    a = make("vrp-agent", n=2, m=4, layout="depot")
    assert a.base.params.layout == "depot"
    s = a.reset(np.random.default_rng(0), 10)
    assert np.all(s["pos"][:, 0] == s["pos"][:, 1])
    # Options run from a depot start as from any other.
    a.decide(s, np.zeros(10, np.int64), np.random.default_rng(1))


@pytest.mark.parametrize(
    ("over", "name"),
    [
        ({"layout": "ring"}, "layout"),
        ({"layout": "clustered", "clusters": 0}, "clusters"),
        ({"layout": "clustered", "clusters": 1.5}, "clusters"),
        ({"layout": "clustered", "spread": 0.0}, "spread"),
        ({"layout": "clustered", "spread": 2.0}, "spread"),
    ],
)
def test_bad_layout_parameters_are_one_line_errors(over, name):
    with pytest.raises(ParamError) as e:
        make("vrp", **over)
    msg = str(e.value)
    assert f"'{name}'" in msg and "\n" not in msg
