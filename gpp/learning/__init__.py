"""Tabular learning: value tables, TD learners, behaviour policies, shaping, human input.

Pure numpy code with no global state and no transport: actors turn a ``PolicySnapshot``
into ``Transitions`` (``gpp.rollout``), learners turn ``Transitions`` into snapshots with
increasing versions. The same objects serve the single-process trainer (``gpp.train``)
and a distributed learner service.
"""

from gpp.learning.behaviour import Choice, EpsilonGreedy, Pi3, make_policy
from gpp.learning.human import HumanChannel, HumanInputError
from gpp.learning.learners import (
    SMDPQ,
    Learner,
    PolicySnapshot,
    QLambda,
    SarsaLambda,
    make_learner,
)
from gpp.learning.shaping import Shaper, make_shaper
from gpp.learning.sweeping import Sweeper
from gpp.learning.tables import DenseTable, ValueTable

__all__ = [
    "SMDPQ",
    "Choice",
    "DenseTable",
    "EpsilonGreedy",
    "HumanChannel",
    "HumanInputError",
    "Learner",
    "Pi3",
    "PolicySnapshot",
    "QLambda",
    "SarsaLambda",
    "Shaper",
    "Sweeper",
    "ValueTable",
    "make_learner",
    "make_policy",
    "make_shaper",
]
