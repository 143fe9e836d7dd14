"""The shape every problem shares: a functional, batched simulator over explicit state.

A problem is the tuple of Figure 4.5: the full state X (a ``Batch`` of numpy arrays with a
leading batch dimension B), the low-level simulator T (``step`` on primitive actions), the
option controller K (``controller``: option -> primitive actions), and the surjective map J
from X to the discretised abstract state S (``observe``). ``decide`` applies one decision
in the problem's action view: a primitive joint action (MDP view) or an option run until it
terminates (SMDP view), returning the discounted path reward and the duration k.

Nothing here loops over episodes in Python: every method acts on the whole batch. All
randomness comes from the ``numpy.random.Generator`` passed in (or from a batch's noise
keys, gpp/keyed_noise.py), so a seed fixes the episodes bit for bit.
"""

from __future__ import annotations

import abc
from collections.abc import Iterator, Mapping
from dataclasses import dataclass

import numpy as np


class Batch:
    """A batch of full states: named numpy arrays sharing the leading dimension B."""

    __slots__ = ("arrays",)

    def __init__(self, arrays: Mapping[str, np.ndarray]):
        self.arrays = dict(arrays)

    def __getattr__(self, name: str) -> np.ndarray:
        try:
            return self.arrays[name]
        except KeyError:
            raise AttributeError(name) from None

    def __getitem__(self, name: str) -> np.ndarray:
        return self.arrays[name]

    def __setitem__(self, name: str, value: np.ndarray) -> None:
        self.arrays[name] = value

    def __iter__(self) -> Iterator[str]:
        return iter(self.arrays)

    def __len__(self) -> int:
        return len(next(iter(self.arrays.values())))

    def copy(self) -> Batch:
        return Batch({k: v.copy() for k, v in self.arrays.items()})

    def take(self, index: np.ndarray) -> Batch:
        """The sub-batch at ``index`` (copied)."""
        if isinstance(index, np.ndarray) and index.ndim == 1:
            # ``take`` and ``compress`` gather the same rows as indexing with an index or
            # mask array at a third of the cost for (B, n, 2) arrays (vrp, B = 1024, 30%
            # of the rows: 10 arrays in 12-16 us against 48-50; masks 28 against 97-163);
            # both copy. A mask of the wrong length goes to indexing, which raises.
            if index.dtype.kind in "iu":
                return Batch({k: v.take(index, axis=0) for k, v in self.arrays.items()})
            if index.dtype == bool and len(index) == len(self):
                return Batch({k: v.compress(index, axis=0) for k, v in self.arrays.items()})
            return Batch({k: v[index] for k, v in self.arrays.items()})
        return Batch({k: v[index].copy() for k, v in self.arrays.items()})

    def put(self, index: np.ndarray, other: Batch) -> None:
        """Overwrite rows ``index`` with the rows of ``other`` (in place)."""
        for k, v in self.arrays.items():
            v[index] = other.arrays[k]

    def equals(self, other: Batch) -> bool:
        return self.arrays.keys() == other.arrays.keys() and all(
            np.array_equal(v, other.arrays[k]) for k, v in self.arrays.items()
        )


@dataclass
class Decision:
    """The outcome of one decision for every episode in a batch.

    reward is the intrinsic reward R_I, discounted inside an option (Eq. 4.5/4.8);
    duration is k, how long the decision took in units of the primitive step dt: 1 in
    the MDP view, whole numbers for stepped options, real for continuous-time options
    (which end at the exact event time, between steps).
    terminated means the goal was reached; truncated means the step budget ran out
    (they are kept apart because only termination stops bootstrapping).
    """

    reward: np.ndarray  # (B,) float64
    duration: np.ndarray  # (B,) float64 (int64 where every decision is one step)
    terminated: np.ndarray  # (B,) bool
    truncated: np.ndarray  # (B,) bool


class Problem(abc.ABC):
    """A Generalized Planning Problem in one action view.

    Subclasses set: ``name``, ``params`` (a validated parameter dataclass), ``n_states``
    (size of the abstract state space S), ``n_actions`` (decisions in this view),
    ``smdp`` (True if decisions are options) and ``n_agents``/``n_tasks``.
    """

    name: str
    params: object
    n_states: int
    n_actions: int
    # What ``episode_metrics``' length and distance are measured in (the policy test's legend).
    length_unit = "primitive steps"
    smdp: bool
    n_agents: int
    n_tasks: int

    # -- episodes -------------------------------------------------------------------------
    @abc.abstractmethod
    def reset(self, rng: np.random.Generator, batch: int) -> Batch:
        """Start states for ``batch`` independent episodes."""

    def reset_where(self, state: Batch, mask: np.ndarray, rng: np.random.Generator) -> None:
        """Replace the episodes where ``mask`` is true by fresh start states (in place).

        A full batch of start states is drawn whatever the mask so that randomness use does
        not depend on which episodes ended.
        """
        fresh = self.reset(rng, len(state))
        idx = np.flatnonzero(mask)
        if idx.size:
            # A gather and a scatter: np.copyto(..., where=mask) was slower (12 us against
            # 11 for 1024 x 2 x 2, 2.7 against 1.3 for 1024 rows).
            for k, v in state.arrays.items():
                v[idx] = fresh.arrays[k].take(idx, axis=0)

    # -- the maps of Figure 4.5 -------------------------------------------------------------
    @abc.abstractmethod
    def observe(self, state: Batch) -> np.ndarray:
        """J: the abstract state index of every episode, int64 (B,).

        Row by row: ``observe(state.take(i))`` equals ``observe(state)[i]``, so a rollout
        re-observes only the episodes it restarted.
        """

    @abc.abstractmethod
    def decide(
        self,
        state: Batch,
        action: np.ndarray,
        rng: np.random.Generator,
        gamma: float = 1.0,
        budget: np.ndarray | None = None,
    ) -> Decision:
        """Apply one decision per episode in place (a primitive step or a whole option).

        ``budget`` is the number of primitive steps each episode may still take before it
        is truncated (its timeout); options stop early when it runs out.
        """

    @abc.abstractmethod
    def greedy(self, state: Batch) -> np.ndarray:
        """The hand-coded greedy heuristic's decision in this view, int64 (B,).

        Row by row, as ``observe``: pi_3 asks only for the rows it seeds.
        """

    def done(self, state: Batch) -> np.ndarray:
        """Goal reached (all tasks done), bool (B,)."""
        return state["done"].all(axis=1)

    def resample_hidden(self, state: Batch, rng: np.random.Generator) -> None:
        """Replace, in place, what the policy cannot observe by a draw from its
        distribution (a lookahead that must not read the future); nothing by default."""
        del state, rng  # nothing hidden

    # -- metrics -------------------------------------------------------------------------------
    def episode_metrics(self, state: Batch) -> dict[str, np.ndarray]:
        """Normalised figures of the episodes so far: at least ``length`` and ``distance``."""
        return {
            "steps": state["t"].astype(np.float64),
            "length": state["t"].astype(np.float64),
            "distance": state["t"].astype(np.float64),
        }

    # -- abstract-state features used by shaping and by the simulated human --------------------
    def decode_costs(self, s: np.ndarray) -> np.ndarray:
        """The discretised cost matrix J(s) of abstract states ``s``, float (len(s), n, m)."""
        raise NotImplementedError(f"{self.name} has no cost-matrix state")

    def tasks_done(self, s: np.ndarray) -> np.ndarray:
        """Number of tasks done in abstract states ``s`` (for subgoal shaping, Eq. 4.15)."""
        levels = self.decode_costs(s)
        return (levels == 0).all(axis=1).sum(axis=1)

    def describe(self) -> dict[str, object]:
        return {
            "problem": self.name,
            "view": "smdp" if self.smdp else "mdp",
            "states": self.n_states,
            "actions": self.n_actions,
        }
