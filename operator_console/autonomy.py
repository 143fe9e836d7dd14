"""Run-time adjustable autonomy: blend the learned policy with an operator's commands.

Pure logic over one decision of a fleet problem in the SMDP view (options are joint
allocations, ``problem.options``: per-agent choice 0 = none, j + 1 = task j). No transport:
a command travels as ``fleet_wire.messages.OperatorCommand`` (``to_wire``/``from_wire``).

The rule (docs/autonomy.md)
---------------------------
For the abstract state s, with V the valid options (``problem.valid_actions``):

* learned values, normalised per state over V::

      qn(o) = (Q(s, o) - min_V Q) / (max_V Q - min_V Q)      (qn = 1 on V if max = min)

  A row that was never updated (all zeros) has no learned preference; like
  ``gpp.evaluation.table_policy`` the policy then defers to the greedy heuristic:
  qn = 1 for the heuristic's option, 0 for the other valid options.
* preference of the active commands C (each: agent i -> task j, or i -> none)::

      pref(o) = number of commands c in C that o satisfies (o gives agent i choice j + 1,
                or 0 for "none")

* score and choice::

      score(o) = qn(o) + w * pref(o)        o in V
      choice   = argmax score; ties go to the larger pref, then the larger qn, then the
                 lower option index (so w = 0 is exactly table_policy's argmax)

Regimes. w = 0: score = qn, the command is ignored (pure learned policy). w = 1: an
option satisfying k commands scores in [k, k + 1], so with the ties rule the most commands
that can be satisfied together are obeyed, and among those options the best-valued one is
chosen. 0 < w < 1 with one command: let b be the learned choice and c the best-valued
option satisfying the command; the command wins iff its value loss qn(b) - qn(c) <= w.
So w is the fraction of the state's value range the operator may cost the fleet.

(A weighting (1 - w) qn + w pref would make the threshold w / (1 - w): at w = 0.5 every
command short of the very worst option would be obeyed and w = 0.5 could not be told from
w = 1; the linear threshold keeps the middle of the scale in the middle.)

Expiry. A command for agent i replaces an older one for agent i. It ends when its task is
done (by anyone), after ``decisions`` decisions if given, and at the end of the episode.
A "none" command without ``decisions`` lasts until the episode ends.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from fleet_wire.messages import OperatorCommand
from gpp.params import ParamError


# -- commands ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Command:
    """Operator command: allocate ``agent`` to ``task`` (0-based; None = no task).

    ``decisions``: how many decisions it stays active (None: until the task is done, or
    the episode ends for a "none" command). ``source`` and ``seq`` say where it came from.
    """

    agent: int
    task: int | None
    decisions: int | None = None
    source: str = "script"
    seq: int = 0

    @property
    def choice(self) -> int:
        """The per-agent option value this command asks for (0 none, j + 1 task j)."""
        return 0 if self.task is None else self.task + 1

    def describe(self) -> str:
        target = "none" if self.task is None else f"task {self.task}"
        life = "" if self.decisions is None else f" for {self.decisions} decisions"
        return f"agent {self.agent} -> {target}{life}"


def check_command(cmd: Command, n_agents: int, n_tasks: int) -> Command:
    """``cmd`` if it names an existing agent and task, else ``ParamError`` (one line)."""
    if isinstance(cmd.agent, bool) or not isinstance(cmd.agent, int | np.integer):
        raise ParamError(f"command agent {cmd.agent!r} is not an integer")
    if not 0 <= cmd.agent < n_agents:
        raise ParamError(
            f"command agent {cmd.agent} is unknown: the problem has agents 0..{n_agents - 1}"
        )
    if cmd.task is not None:
        if isinstance(cmd.task, bool) or not isinstance(cmd.task, int | np.integer):
            raise ParamError(f"command task {cmd.task!r} is not an integer")
        if not 0 <= cmd.task < n_tasks:
            raise ParamError(
                f"command task {cmd.task} is unknown: the problem has tasks 0..{n_tasks - 1}"
            )
    if cmd.decisions is not None and (
        isinstance(cmd.decisions, bool)
        or not isinstance(cmd.decisions, int | np.integer)
        or cmd.decisions < 1
    ):
        raise ParamError(f"command decisions {cmd.decisions!r} must be an integer >= 1")
    return cmd


def check_w(w: object) -> float:
    """The autonomy weight as a float in [0, 1], else ``ParamError``."""
    try:
        x = float(w)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ParamError(f"parameter 'w' = {w!r} is not a number") from None
    if isinstance(w, bool) or not math.isfinite(x) or not 0.0 <= x <= 1.0:
        raise ParamError(f"parameter 'w' = {w!r} is out of range: must be in [0, 1]")
    return x


def parse_task(text: str) -> int | None:
    """'none' (or '-') -> None, otherwise a 0-based task index."""
    if text.strip().lower() in ("none", "-"):
        return None
    try:
        return int(text)
    except ValueError:
        raise ParamError(f"command task {text!r} must be a task index or 'none'") from None


# -- the blend ---------------------------------------------------------------------------------
def satisfying(options, commands: Iterable[Command]) -> np.ndarray:
    """pref(o) for every option: how many ``commands`` option o satisfies, int (A,)."""
    alloc = options.decode(np.arange(options.size))  # (A, n)
    pref = np.zeros(options.size, np.int64)
    for c in commands:
        pref += alloc[:, c.agent] == c.choice
    return pref


def learned_values(
    q_row: np.ndarray, valid: np.ndarray, heuristic: int | None = None
) -> np.ndarray:
    """qn(o) of the module docstring: Q normalised to [0, 1] over the valid options.

    Invalid options get -inf. ``heuristic`` is the greedy option used when the row was
    never updated (all zeros); without it such a row counts as "no preference" (all 1).
    """
    q = np.asarray(q_row, dtype=np.float64)
    valid = np.asarray(valid, bool)
    if not valid.any():
        raise ValueError("no valid option in this state")
    qn = np.full(q.shape, -np.inf)
    if heuristic is not None and not (q != 0).any():
        qn[valid] = 0.0
        qn[heuristic] = 1.0  # table_policy's fallback: the heuristic decides
        return qn
    lo, hi = q[valid].min(), q[valid].max()
    qn[valid] = 1.0 if hi == lo else (q[valid] - lo) / (hi - lo)
    return qn


@dataclass
class Blend:
    """One blended decision: what was chosen, what each side wanted, and why."""

    choice: int  # the option executed
    learned: int  # the pure learned policy's option (w = 0)
    commanded: int | None  # the best-valued option obeying the most commands (w = 1)
    obeyed: bool  # choice satisfies every active command
    loss: float  # qn(learned) - qn(commanded) (0 with no command; nan if unsatisfiable)
    w: float
    score: np.ndarray = field(repr=False)
    qn: np.ndarray = field(repr=False)
    pref: np.ndarray = field(repr=False)


def _argmax(score: np.ndarray, pref: np.ndarray, qn: np.ndarray) -> int:
    """argmax of score, ties to larger pref, then larger qn, then lower index."""
    # np.lexsort sorts by the last key first; negate for descending, index ascending.
    idx = np.arange(len(score))
    return int(np.lexsort((idx, -qn, -pref, -score))[0])


def blend(
    q_row: np.ndarray,
    valid: np.ndarray,
    options,
    commands: Iterable[Command],
    w: float,
    heuristic: int | None = None,
) -> Blend:
    """The rule of the module docstring for one state's Q row."""
    commands = list(commands)
    qn = learned_values(q_row, valid, heuristic)
    pref = satisfying(options, commands)
    pref = np.where(np.isfinite(qn), pref, 0)
    zero = np.zeros_like(pref)
    learned = _argmax(qn, zero, qn)
    choice = _argmax(qn + w * pref, pref, qn) if commands and w > 0 else learned
    commanded: int | None = None
    loss = 0.0
    if commands:
        best = int(pref.max())
        if best > 0:
            # w = 1's choice: most commands obeyed, then best value (pref dominates).
            commanded = _argmax(pref.astype(np.float64), pref, qn)
            loss = float(qn[learned] - qn[commanded])
        else:
            loss = float("nan")
    obeyed = bool(pref[choice] == len(commands)) if commands else True
    return Blend(choice, learned, commanded, obeyed, loss, w, qn + w * pref, qn, pref)


# -- command book ------------------------------------------------------------------------------
@dataclass
class _Active:
    command: Command
    left: int | None  # decisions left (None: no count)
    applied: int = 0  # decisions it has been active for


class CommandBook:
    """The active commands of one episode, at most one per agent, with their expiry."""

    def __init__(self, n_agents: int, n_tasks: int):
        self.n_agents, self.n_tasks = n_agents, n_tasks
        self._active: dict[int, _Active] = {}

    def add(self, cmd: Command) -> Command | None:
        """Activate ``cmd`` (validated); returns the command it replaced, if any."""
        check_command(cmd, self.n_agents, self.n_tasks)
        old = self._active.get(cmd.agent)
        self._active[cmd.agent] = _Active(cmd, cmd.decisions)
        return old.command if old else None

    def active(self) -> list[Command]:
        return [a.command for _, a in sorted(self._active.items())]

    def fresh(self) -> list[Command]:
        """Commands not yet applied to any decision (for their one feedback message)."""
        return [a.command for _, a in sorted(self._active.items()) if a.applied == 0]

    def expire_done(self, done: np.ndarray) -> list[Command]:
        """Drop commands whose task is done (``done``: (m,) bool); returns them."""
        gone = [
            a.command
            for a in self._active.values()
            if a.command.task is not None and bool(done[a.command.task])
        ]
        for c in gone:
            del self._active[c.agent]
        return gone

    def tick(self) -> list[Command]:
        """One decision was taken under the active commands; returns those that ran out."""
        gone = []
        for a in self._active.values():
            a.applied += 1
            if a.left is not None:
                a.left -= 1
                if a.left <= 0:
                    gone.append(a.command)
        for c in gone:
            del self._active[c.agent]
        return gone

    def clear(self) -> list[Command]:
        """End of episode: every command ends."""
        gone = self.active()
        self._active.clear()
        return gone

    def __len__(self) -> int:
        return len(self._active)


# -- scripted commands -------------------------------------------------------------------------
@dataclass(frozen=True)
class Timed:
    """A scripted command issued before decision ``at``.

    With ``episode`` None, ``at`` is the global decision index (0-based, counted across
    episodes); otherwise it is the decision index within episode ``episode``.
    """

    at: int
    command: Command
    episode: int | None = None

    def due(self, k: int, episode: int, step: int) -> bool:
        """Issue now, before global decision ``k`` (decision ``step`` of ``episode``)?"""
        if self.episode is None:
            return self.at <= k
        return self.episode == episode and self.at <= step

    def missed(self, episode: int) -> bool:
        """Its episode is over (it was never due: the episode ended first)."""
        return self.episode is not None and self.episode < episode


def parse_script(text: str, where: str = "commands") -> list[Timed]:
    """Parse a commands file: one ``AT AGENT TASK|none [DECISIONS]`` per line.

    AT is ``K`` (the global decision index, 0-based, counted across episodes) or ``E:K``
    (decision K of episode E, both 0-based); the command is issued before that decision.
    '#' starts a comment. Errors name the line (``ParamError``).
    """
    out: list[Timed] = []
    for no, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) not in (3, 4):
            raise ParamError(f"{where}:{no}: expected 'AT AGENT TASK|none [DECISIONS]': {raw!r}")
        try:
            ep_text, _, at_text = parts[0].rpartition(":")
            episode = int(ep_text) if ep_text else None
            at, agent = int(at_text), int(parts[1])
            decisions = int(parts[3]) if len(parts) == 4 else None
        except ValueError:
            raise ParamError(
                f"{where}:{no}: AT (K or E:K), AGENT and DECISIONS must be integers"
            ) from None
        if at < 0 or (episode is not None and episode < 0):
            raise ParamError(f"{where}:{no}: AT = {parts[0]} must be >= 0")
        task = parse_task(parts[2])
        cmd = Command(agent, task, decisions, source=f"script:{no}", seq=no)
        out.append(Timed(at, cmd, episode))
    return out


# -- wire form ---------------------------------------------------------------------------------
def to_wire(cmd: Command, seq: int = 0, sender: str = "console") -> OperatorCommand:
    """The control message for ``gpp/<run>/control/command`` (encoded by fleet_wire)."""
    return OperatorCommand(
        seq=seq, sender=sender, agent=cmd.agent, task=cmd.task, decisions=cmd.decisions
    )


def from_wire(msg: OperatorCommand) -> Command:
    """A received command (not yet checked against a problem: see ``check_command``)."""
    return Command(msg.agent, msg.task, msg.decisions, source=f"zenoh:{msg.sender}", seq=msg.seq)
