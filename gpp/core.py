"""The seams the whole system is written against (after Acme's ``core.py``): interfaces only.

An actor knows a ``PolicySource`` (where the policy it acts on comes from) and a
``TransitionSink`` (where its experience goes); it cannot tell an in-process learner from
one across the network. ``gpp.loop.RolloutLoop`` drives a ``Rollout`` between the two;
``gpp.train`` plugs in in-memory ones, ``actors/`` Zenoh ones. A ``Learner`` turns batches
into snapshots; anything with state that must survive a restart is ``Saveable``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np

from gpp.learning.learners import PolicySnapshot
from gpp.rollout import FinishedEpisodes
from gpp.transitions import Transitions


@runtime_checkable
class TransitionSink(Protocol):
    """Where an actor's experience goes."""

    def write(self, batch: Transitions, finished: FinishedEpisodes) -> None:
        """Take one group of steps and the episodes that finished while it was made
        (columns; iterating gives ``EpisodeRecord`` objects)."""


@runtime_checkable
class PolicySource(Protocol):
    """Where an actor's policy comes from."""

    def latest(self) -> PolicySnapshot | None:
        """The newest snapshot available now, or None if nothing newer has arrived."""


@runtime_checkable
class Learner(Protocol):
    """The shape every learner shares (``gpp.learning.learners.Learner`` implements it)."""

    def update(self, batch: Transitions, actor: int = 0) -> dict[str, float]:
        """Learn from one batch; return its statistics (td_mean_abs, td_max_abs, updates)."""

    def snapshot(self, copy: bool = True) -> PolicySnapshot:
        """The current policy, versioned; ``copy=False`` is a read-only view."""


@runtime_checkable
class Saveable(Protocol):
    """State that survives a restart, as named arrays."""

    def state_dict(self) -> Mapping[str, np.ndarray | Any]: ...

    def load_state_dict(self, d: Mapping[str, np.ndarray | Any]) -> None: ...
