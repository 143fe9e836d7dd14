"""Draw a problem's world, its cost matrix J and the maze's values in Rerun.

Pure logging helpers: the caller has already called ``rr.init`` (and chosen a sink) and
set the timelines; these functions only turn a problem's state arrays into archetypes.
They never step or change the state. ``row`` picks one episode of a batched state.

Entities written (``entity`` is the prefix):
  world/agents        Points2D, one per agent (labelled a0, a1, ...)
  world/tasks         Points2D, one per task, coloured by status (open/carried/done)
  world/destinations  Points2D (taxi only): each fare's destination (estimate until pickup)
  world/allocations   LineStrips2D, agent -> allocated task (or destination when carrying)
  world/paths         LineStrips2D, each agent's recent trail (needs a PathTrail)
  world/bounds        LineStrips2D, the w x w world's border (static)
  cost/J              Tensor (agent x task) of the raw cost matrix
  cost/levels         SegmentationImage (agent x task) of J's levels, named by the
                      static AnnotationContext at ``cost`` (level -> colour and label)
  cost/colours        Image, the same levels in the legend's colours
  cost/labels         Points2D at the cell centres, each labelled with cost and level
  cost/legend         TextDocument (static): which colour is which level and cost range
  maze/values         Image of max_a Q per cell (walls dark grey, goal green)
  maze/policy         Arrows2D of the greedy action per free cell
  maze/agent          Points2D of the agent's cell (when ``pos`` is given)
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
import rerun as rr

# Colours (RGBA) chosen to stay apart on the viewer's dark background.
AGENT_COLOURS = np.array(
    [
        [66, 135, 245, 255],
        [245, 130, 48, 255],
        [60, 180, 75, 255],
        [240, 50, 230, 255],
        [255, 225, 25, 255],
        [70, 240, 240, 255],
        [230, 25, 75, 255],
        [170, 110, 40, 255],
    ],
    dtype=np.uint8,
)
TASK_OPEN = (255, 255, 255, 255)
TASK_CARRIED = (255, 200, 0, 255)
TASK_DONE = (110, 110, 110, 160)
DEST_COLOUR = (200, 120, 255, 200)
# Policy-test series: one fixed colour per policy, apart from each other.
POLICY_COLOURS = {
    "learned": (66, 135, 245, 255),
    "greedy": (245, 130, 48, 255),
    "optimal": (60, 180, 75, 255),
    # The other baselines the learner's test can run (gpp.evaluation.BASELINES).
    "greedy_interrupt": (200, 90, 20, 255),
    "route": (145, 80, 200, 255),
}
# J's level colours: level 0 (task done) dark grey, levels 1..c-1 along a viridis-like
# ramp (cheap dark blue -> dear yellow), and one more class for infeasible pairs.
RAMP = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]])
DONE_COLOUR = (70, 70, 70)
INFEASIBLE_COLOUR = (200, 30, 30)


def agent_colours(n: int) -> np.ndarray:
    """One RGBA colour per agent (cycling through the palette)."""
    return AGENT_COLOURS[np.arange(n) % len(AGENT_COLOURS)]


class PathTrail:
    """The last ``length`` positions of every agent, to draw paths as line strips.

    Reset it (``clear``) when a new episode starts, or the trail would jump across the world.
    """

    def __init__(self, length: int = 200):
        self.length = length
        self._trails: list[deque] = []

    def clear(self) -> None:
        self._trails = []

    def add(self, positions: np.ndarray) -> None:
        """Append one (n, 2) array of agent positions."""
        positions = np.asarray(positions, dtype=np.float64)
        if len(self._trails) != len(positions):
            self._trails = [deque(maxlen=self.length) for _ in range(len(positions))]
        for trail, p in zip(self._trails, positions, strict=True):
            trail.append((float(p[0]), float(p[1])))

    def strips(self) -> list[np.ndarray]:
        return [np.array(t, dtype=np.float64).reshape(-1, 2) for t in self._trails]


def _array(state: Any, name: str, row: int) -> np.ndarray | None:
    """``state[name][row]`` or None when the problem has no such array."""
    try:
        arr = state[name]
    except (KeyError, AttributeError):
        return None
    return np.asarray(arr)[row]


def _world_size(problem: Any) -> float:
    return float(getattr(getattr(problem, "params", None), "w", 1.0))


def log_world(
    problem: Any,
    state: Any,
    row: int = 0,
    entity: str = "world",
    trail: PathTrail | None = None,
) -> None:
    """Log agents, tasks (and taxi destinations), allocations and paths of one episode.

    Works for the fleet problems (vrp, taxi); for the maze use ``log_maze``. ``trail``, if
    given, is updated with the current positions and drawn as ``{entity}/paths``.
    """
    pos = _array(state, "pos", row)
    if pos is None:
        raise ValueError("log_world needs a fleet state with a 'pos' array")
    pos = pos.reshape(-1, 2).astype(np.float64)
    n = len(pos)
    w = _world_size(problem)
    radius = max(w / 120.0, 1e-3)
    colours = agent_colours(n)
    rr.log(
        f"{entity}/agents",
        rr.Points2D(
            pos,
            radii=radius * 1.6,
            colors=colours,
            labels=[f"a{i}" for i in range(n)],
            draw_order=30.0,
        ),
    )

    tasks = _array(state, "task", row)
    done = _array(state, "done", row)
    status = _array(state, "status", row)
    if tasks is not None:
        tasks = tasks.reshape(-1, 2).astype(np.float64)
        m = len(tasks)
        if status is not None:  # taxi: 0 waiting, 1 carried, 2 delivered
            task_colours = [
                TASK_OPEN if s == 0 else TASK_CARRIED if s == 1 else TASK_DONE for s in status
            ]
        else:
            done = np.zeros(m, bool) if done is None else done.astype(bool)
            task_colours = [TASK_DONE if d else TASK_OPEN for d in done]
        rr.log(
            f"{entity}/tasks",
            rr.Points2D(
                tasks,
                radii=radius,
                colors=task_colours,
                labels=[f"t{j}" for j in range(m)],
                draw_order=20.0,
            ),
        )
        dest = _array(state, "dest", row)
        est = _array(state, "est", row)
        if dest is not None and status is not None:
            # Before pickup only the estimate is known; draw what the planner sees.
            shown = np.where((status == 0)[:, None], est if est is not None else dest, dest)
            rr.log(
                f"{entity}/destinations",
                rr.Points2D(
                    shown.reshape(-1, 2),
                    radii=radius * 0.7,
                    colors=DEST_COLOUR,
                    labels=[f"d{j}" for j in range(m)],
                    draw_order=15.0,
                ),
            )
        _log_allocations(state, row, pos, tasks, status, colours, radius, entity)

    if trail is not None:
        trail.add(pos)
        strips = trail.strips()
        rr.log(
            f"{entity}/paths",
            rr.LineStrips2D(strips, colors=colours[: len(strips)], radii=radius * 0.25),
        )


def _log_allocations(
    state: Any,
    row: int,
    pos: np.ndarray,
    tasks: np.ndarray,
    status: np.ndarray | None,
    colours: np.ndarray,
    radius: float,
    entity: str,
) -> None:
    """Agent -> task lines for the current allocation (alloc 0 = none, j + 1 = task j)."""
    alloc = _array(state, "alloc", row)
    if alloc is None:
        return
    dest = _array(state, "dest", row)
    strips, strip_colours = [], []
    for i, a in enumerate(np.asarray(alloc).reshape(-1)):
        if a <= 0 or a > len(tasks):
            continue
        j = int(a) - 1
        target = tasks[j]
        if status is not None and dest is not None and status[j] == 1:
            target = dest[j]  # a carrier drives to the destination (C3)
        elif status is None:
            done = _array(state, "done", row)
            if done is not None and done[j]:
                continue  # a stale allocation to a finished waypoint says nothing
        strips.append(np.array([pos[i], target], dtype=np.float64))
        strip_colours.append(colours[i])
    # Always log (possibly empty) so lines of an earlier decision disappear.
    rr.log(
        f"{entity}/allocations",
        rr.LineStrips2D(
            strips, colors=strip_colours if strips else None, radii=radius * 0.4, draw_order=10.0
        ),
    )


def log_bounds(problem: Any, entity: str = "world") -> None:
    """The world's border as a static line strip (so the 2D view frames the whole world)."""
    w = _world_size(problem)
    box = np.array([[0, 0], [w, 0], [w, w], [0, w], [0, 0]], dtype=np.float64)
    rr.log(
        f"{entity}/bounds",
        rr.LineStrips2D([box], colors=(90, 90, 90, 255), radii=w / 600.0),
        static=True,
    )


def heatmap_rgb(values: np.ndarray, scale: int = 1) -> np.ndarray:
    """Colour-map a 2D array to RGB uint8 (non-finite cells red), each cell ``scale`` px."""
    v = np.asarray(values, dtype=np.float64)
    finite = np.isfinite(v)
    lo = float(v[finite].min()) if finite.any() else 0.0
    hi = float(v[finite].max()) if finite.any() else 1.0
    t = np.where(finite, (v - lo) / (hi - lo) if hi > lo else 0.5, 0.0)
    # A small viridis-like ramp: dark blue -> teal -> yellow.
    stops = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]])
    x = t * (len(stops) - 1)
    i = np.clip(np.floor(x).astype(int), 0, len(stops) - 2)
    f = (x - i)[..., None]
    rgb = stops[i] * (1 - f) + stops[i + 1] * f
    rgb[~finite] = (200, 30, 30)
    rgb = rgb.astype(np.uint8)
    if scale > 1:
        rgb = np.repeat(np.repeat(rgb, scale, axis=0), scale, axis=1)
    return rgb


def _ramp(t: np.ndarray) -> np.ndarray:
    x = np.clip(np.asarray(t, np.float64), 0.0, 1.0) * (len(RAMP) - 1)
    i = np.clip(np.floor(x).astype(int), 0, len(RAMP) - 2)
    f = (x - i)[..., None]
    return (RAMP[i] * (1 - f) + RAMP[i + 1] * f).astype(np.uint8)


def level_count(problem: Any) -> int:
    """c, the number of J's levels (0 = done, 1..c-1 cost bins); 4 if it has none."""
    c = getattr(getattr(problem, "params", None), "c", None)
    return int(c) if isinstance(c, int | np.integer) and c >= 2 else 4


def cost_levels(problem: Any, state: Any, row: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(raw cost (n, m), level (n, m)) of one episode: the problem's own J when it has one
    (``levels``: what the learner sees), else equal bins of the largest finite cost."""
    cost = np.asarray(problem.cost_matrix(state), dtype=np.float64)[row]
    n, m = cost.shape
    c = level_count(problem)
    lv = None
    if hasattr(problem, "levels"):
        flat = np.asarray(problem.levels(state))[row]
        if flat.size >= n * m:
            lv = flat[: n * m].reshape(n, m).astype(np.int64)
    if lv is None:
        done = _array(state, "done", row)
        done = np.zeros(m, bool) if done is None else np.asarray(done, bool)
        finite = np.isfinite(cost)
        top = float(cost[finite].max()) if finite.any() else 1.0
        lv = 1 + np.clip(np.floor(cost / max(top, 1e-12) * (c - 1)), 0, c - 2)
        lv = np.where(done[None, :], 0, np.where(finite, lv, c - 1)).astype(np.int64)
    return cost, lv


def cost_legend(problem: Any) -> list[tuple[int, str, tuple[int, int, int]]]:
    """(class id, label, RGB) for every class drawn in ``cost/levels``."""
    c = level_count(problem)
    p = getattr(problem, "params", None)
    scale = getattr(p, "cost_scale", "absolute")
    ref = None
    if scale == "absolute" and hasattr(problem, "cost_reference"):
        r = np.asarray(problem.cost_reference(), dtype=np.float64)
        ref = float(r) if r.size == 1 else None
    out = [(0, "level 0: task done", DONE_COLOUR)]
    colours = _ramp(np.linspace(0.0, 1.0, max(c - 1, 2)))
    for k in range(1, c):
        if ref is not None:
            lo, hi = (k - 1) * ref / (c - 1), k * ref / (c - 1)
            rng = f"cost {lo:.3g} to {hi:.3g}" if k < c - 1 else f"cost >= {lo:.3g}"
        else:
            rng = {"relative": "share of the episode's dearest open cost",
                   "rank": "rank of the agent for the task",
                   "order": "rank among all open pairs"}.get(scale, "cost bin")  # fmt: skip
            rng = f"{rng}, bin {k} of {c - 1}"
        out.append((k, f"level {k}: {rng}", tuple(int(x) for x in colours[k - 1])))
    return out


_COLOUR_NAMES = ["dark purple", "blue", "teal", "green", "yellow"]


def _colour_name(rgb: tuple[int, int, int]) -> str:
    if tuple(rgb) == DONE_COLOUR:
        return "dark grey"
    d = ((RAMP - np.asarray(rgb)) ** 2).sum(axis=1)
    return _COLOUR_NAMES[int(d.argmin())]


# (recording, entity, legend) already logged: a recorder that rebuilds its problem (a
# resync brings the config again) must not log the same static legend twice.
_LEGENDS: set[tuple[str | None, str, str]] = set()


def _legend_key(problem: Any, entity: str) -> tuple[str | None, str, str]:
    return (rr.get_recording_id(), entity, repr(cost_legend(problem)))


def log_cost_legend(problem: Any, entity: str = "cost") -> None:
    """The static colour legend of J: an AnnotationContext (the viewer colours and names
    each level) and the same as text; once per recording, entity and legend."""
    key = _legend_key(problem, entity)
    if key in _LEGENDS:
        return
    _LEGENDS.add(key)
    legend = cost_legend(problem)
    rr.log(
        entity,
        rr.AnnotationContext(
            [rr.AnnotationInfo(id=k, label=lab, color=rgb) for k, lab, rgb in legend]
        ),
        static=True,
    )
    p = getattr(problem, "params", None)
    lines = [
        "**Cost matrix J** of the watched episode, at each decision: one row per agent, one "
        f"column per task; what the learner sees (c = {level_count(problem)} levels, "
        f"cost_scale = {getattr(p, 'cost_scale', 'n/a')}). Each cell is labelled "
        "*cost (level)*.",
        "",
    ]
    lines += [f"- {_colour_name(rgb)}: {lab}" for _, lab, rgb in legend]
    rr.log(
        f"{entity}/legend",
        rr.TextDocument("\n".join(lines), media_type="text/markdown"),
        static=True,
    )


def log_cost_matrix(problem: Any, state: Any, row: int = 0, entity: str = "cost") -> np.ndarray:
    """Log one decision's cost matrix J (agents x tasks); returns the levels.

    ``{entity}/J`` the raw costs (done tasks NaN), ``{entity}/levels`` the levels as a
    segmentation image coloured by the legend (``log_cost_legend``), ``{entity}/labels``
    each cell's cost and level as text at the cell centre (pixel (j, i) spans
    [j, j+1] x [i, i+1]).
    """
    log_cost_legend(problem, entity)  # once; without it the levels get arbitrary colours
    cost, lv = cost_levels(problem, state, row)
    done = lv == 0
    shown = np.where(done | ~np.isfinite(cost), np.nan, cost)
    n, m = lv.shape
    rr.log(f"{entity}/J", rr.Tensor(shown, dim_names=("agent", "task")))
    rr.log(f"{entity}/levels", rr.SegmentationImage(lv.astype(np.uint8)))
    # The levels drawn in the legend's colours (the 0.41 web viewer did not apply the
    # annotation context to the segmentation image: it showed its default class colours).
    palette = np.zeros((max(level_count(problem), int(lv.max()) + 1), 3), np.uint8)
    for k, _, rgb in cost_legend(problem):
        palette[k] = rgb
    rr.log(
        f"{entity}/colours",
        rr.Image(palette[lv], magnification_filter="Nearest", draw_order=0.0),
    )
    ii, jj = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    labels = [
        "done" if d else f"{c:.2f} ({k})"
        for c, k, d in zip(cost.ravel(), lv.ravel(), done.ravel(), strict=True)
    ]
    rr.log(
        f"{entity}/labels",
        rr.Points2D(
            np.stack([jj.ravel() + 0.5, ii.ravel() + 0.5], axis=1),
            radii=0.02,
            colors=(255, 255, 255, 255),
            labels=labels,
            show_labels=True,
            draw_order=50.0,
        ),
    )
    return lv


def log_maze(
    maze: Any,
    q: np.ndarray,
    entity: str = "maze",
    pos: np.ndarray | None = None,
    static: bool = False,
) -> None:
    """Log the maze's value function max_a Q as an image and the greedy policy as arrows.

    Pixel (col, row) is the cell centre at (col + 0.5, row + 0.5), so arrows and the agent
    overlay the image. ``pos`` is the agent's (row, col) if it should be drawn.
    """
    w = int(maze.w)
    q = np.asarray(q, dtype=np.float64).reshape(w * w, -1)
    values = q.max(axis=1).reshape(w, w)
    walls = np.asarray(maze.wall_mask, bool)
    img = heatmap_rgb(np.where(walls, np.nan, values))
    img[walls] = (50, 50, 50)
    goal = int(maze.goal)
    img[goal // w, goal % w] = (0, 200, 0)
    rr.log(f"{entity}/values", rr.Image(img), static=static)

    from gpp.problems.maze import MOVES  # local: keep this module importable on its own

    free = ~walls.ravel()
    free[goal] = False
    cells = np.flatnonzero(free)
    action = q[cells].argmax(axis=1)
    centres = np.stack([cells % w + 0.5, cells // w + 0.5], axis=1)
    # MOVES are (row, col) offsets; image x is the column and y the row (pointing down).
    vectors = MOVES[action][:, ::-1].astype(np.float64) * 0.35
    learned = (q[cells] != 0).any(axis=1)
    colours = np.where(learned[:, None], [255, 255, 255, 255], [140, 140, 140, 255])
    rr.log(
        f"{entity}/policy",
        rr.Arrows2D(origins=centres, vectors=vectors, colors=colours.astype(np.uint8), radii=0.04),
        static=static,
    )
    if pos is not None:
        p = np.asarray(pos).reshape(-1, 2)
        rr.log(
            f"{entity}/agent",
            rr.Points2D(p[:, ::-1] + 0.5, radii=0.3, colors=AGENT_COLOURS[0], draw_order=30.0),
        )
