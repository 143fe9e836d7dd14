"""The one rollout loop: a ``Rollout`` between a policy source and a transition sink.

Both runners drive it: the single-process trainer (``gpp.train``, in-memory sink and
source around its learner) and the actor process (``actors/``, Zenoh sink and source).
Because the grouping of steps into batches, the hand-over of finished episodes and the
moment a new snapshot is adopted are decided here and only here, one ``--sync`` actor
reproduces the trainer bit for bit (tests/test_distributed_fleet.py).
"""

from __future__ import annotations

from collections.abc import Callable

from gpp.core import PolicySource, TransitionSink
from gpp.evaluation import CutShort, stop_hook
from gpp.rollout import FinishedEpisodes, Rollout
from gpp.transitions import Transitions


class RolloutLoop:
    """``step()`` makes one decision in every episode; every ``update_every`` steps the
    group goes to the sink and the newest snapshot from the source is adopted.

    With an episode ``budget`` the group in hand is sent as soon as the budget is reached,
    so the learner sees every step of the budgeted episodes however the groups fall.
    """

    def __init__(
        self,
        rollout: Rollout,
        sink: TransitionSink,
        source: PolicySource,
        *,
        update_every: int = 1,
        budget: int | None = None,
    ):
        if update_every < 1:
            raise ValueError("update_every must be >= 1")
        self.rollout, self.sink, self.source = rollout, sink, source
        self.update_every, self.budget = int(update_every), budget
        self.steps: list[Transitions] = []
        self.finished: list[FinishedEpisodes] = []
        self.groups = 0

    @property
    def done(self) -> bool:
        """The episode budget (if any) is reached."""
        return self.budget is not None and self.rollout.episodes_finished >= self.budget

    @property
    def holding(self) -> bool:
        """Steps are in hand that the sink has not seen yet."""
        return bool(self.steps)

    def step(self) -> bool:
        """One decision in every episode; True when the step completed a group."""
        self.steps.append(self.rollout.step())
        if finished := self.rollout.pop_finished():
            self.finished.append(finished)
        if len(self.steps) >= self.update_every or self.done:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """Send the steps in hand (if any), then adopt the newest snapshot."""
        if self.steps:
            steps, finished = self.steps, self.finished
            self.steps, self.finished = [], []
            batch = steps[0] if len(steps) == 1 else Transitions.concat(steps)
            self.sink.write(batch, FinishedEpisodes.concat(finished))
            self.groups += 1
        self.adopt()

    def adopt(self) -> None:
        """Act on the source's newest snapshot from the next step on."""
        snapshot = self.source.latest()
        if snapshot is not None:
            self.rollout.set_snapshot(snapshot)

    def run(self, stop: Callable[[], bool] | None = None) -> None:
        """Step until the budget is reached (a budget is required) or ``stop()`` is true:
        checked between steps and inside a lookahead decision (one can take seconds at
        vrp-agent 10x30), which is then abandoned; the steps in hand still go to the sink."""
        if self.budget is None:
            raise ValueError("run() needs an episode budget")
        stop = stop or (lambda: False)
        try:
            with stop_hook(stop):
                while not self.done and not stop():
                    self.step()
        except CutShort:
            pass  # the decision under way is dropped: no step of it was taken
        self.flush()
