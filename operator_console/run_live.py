"""``gpp run``: execute a learned policy live, blended with operator commands.

The loop is one episode at a time, one decision (an option, run until it terminates) per
iteration, paced in wall-clock time (``pace`` seconds per primitive step the decision
took). Between decisions it pulls operator input (scripted commands, then Zenoh commands
and autonomy changes), applies the blend of ``operator_console.autonomy`` and reports the
decision: a printed line, a JSON line (``--json-log``) and Rerun entities.

Transport is kept at the edge: the loop sees an ``Inbox`` (where operator input comes
from) and a ``FeedbackSink`` (where the commands' human reward goes). ``ZenohLink`` is the
Zenoh implementation of both; ``Offline`` the in-process one for scripted runs.

Rerun entities (timelines ``decision`` and ``step``): ``world/*`` and ``cost/*`` from
``operator_console.rerun_world``; ``autonomy/w``, ``autonomy/obeyed``, ``autonomy/loss``,
``autonomy/option/{learned,commanded,chosen}`` (scalars), ``autonomy/score`` (bar chart of
the blended score over options, invalid ones 0) and ``autonomy/log`` (the printed line).
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Protocol

import numpy as np

from fleet_wire.messages import PairFeedback
from gpp.params import ParamError
from operator_console.autonomy import (
    Blend,
    Command,
    CommandBook,
    Timed,
    blend,
    check_command,
    check_w,
)

DEFAULT_W = 0.5  # the autonomy weight when no learner is there to own it
# How long to wait for a running learner's stats (and its w). A learner publishes them
# every --stats-ms (500 by default), so one arrives within a period; this is four.
LEARNER_WAIT_S = 2.0
PRESENCE_S = 1.0  # as long as the console's fleet() waits for liveliness replies


@dataclass
class LiveConfig:
    """What ``gpp run`` needs besides the problem and the Q table."""

    w: float = DEFAULT_W  # autonomy weight (0 autonomous ... 1 manual)
    episodes: int = 1  # episodes to run, one after the other
    seed: int = 0  # start states as the policy test's (gpp.evaluation.start_states)
    pace: float = 0.02  # wall seconds per primitive step (0: as fast as possible)
    timeout: int | None = None  # primitive steps per episode (None: the problem's t_max)
    feedback: float = 1.0  # human reward per command (0: send none)
    paused: bool = False  # start paused (the fleet is), until a resume arrives
    script: list[Timed] = field(default_factory=list)


# -- the two seams ---------------------------------------------------------------------------
class Inbox(Protocol):
    """Operator input, pulled between decisions (never handled in a callback)."""

    def poll(self) -> list[tuple[str, Any]]:
        """New input as ('command', Command) | ('autonomy', w) | ('stop'|'pause'|'resume',
        None), oldest first; invalid messages are reported and dropped by the inbox."""
        ...


class FeedbackSink(Protocol):
    def connected(self) -> bool:
        """Whether a learner is there to receive feedback."""
        ...

    def send(self, feedback: PairFeedback) -> None: ...


class Offline:
    """No operator link: scripted commands only, feedback kept in memory."""

    def __init__(self) -> None:
        self.sent: list[PairFeedback] = []

    def poll(self) -> list[tuple[str, Any]]:
        return []

    def connected(self) -> bool:
        return False

    def send(self, feedback: PairFeedback) -> None:
        self.sent.append(feedback)


# -- reporting -------------------------------------------------------------------------------
def alloc_text(options, option: int | None) -> str:
    if option is None:
        return "-"
    return "(" + ",".join(str(c - 1) if c else "-" for c in options.decode([option])[0]) + ")"


class Reporter:
    """Prints one line per decision and writes JSON lines and Rerun entities."""

    def __init__(self, problem, out: IO[str], json_log: IO[str] | None, rerun: bool):
        self.problem, self.out, self.json_log, self.rerun = problem, out, json_log, rerun
        self.trail = None
        if rerun:
            from operator_console import rerun_world

            self.rw = rerun_world
            self.trail = rerun_world.PathTrail()
            rerun_world.log_bounds(problem)

    def event(self, text: str, **fields: Any) -> None:
        print(f"gpp run: {text}", file=self.out, flush=True)
        if self.json_log is not None:
            self.json_log.write(json.dumps({"kind": "event", "text": text, **fields}) + "\n")
            self.json_log.flush()
        if self.rerun:
            import rerun as rr

            rr.log("autonomy/log", rr.TextLog(text))

    def world(self, state, k: int, new_episode: bool) -> None:
        if not self.rerun:
            return
        import rerun as rr

        rr.set_time("decision", sequence=k)
        rr.set_time("step", sequence=int(state["t"][0]))
        if new_episode and self.trail is not None:
            self.trail.clear()
        self.rw.log_world(self.problem, state, trail=self.trail)
        self.rw.log_cost_matrix(self.problem, state)

    def decision(self, rec: dict[str, Any], b: Blend) -> None:
        o = self.problem.options
        cmds = " ".join(c["text"] for c in rec["commands"]) or "none"
        line = (
            f"ep {rec['episode']} k {rec['k']} t {rec['t']} s {rec['s']} w {rec['w']:.2f} "
            f"cmd [{cmds}] learned {alloc_text(o, b.learned)} "
            f"commanded {alloc_text(o, b.commanded)} chose {alloc_text(o, b.choice)} "
            f"{'obeyed' if rec['obeyed'] else 'overruled' if rec['commands'] else 'auto'} "
            f"loss {rec['loss']:.3f} r {rec['reward']:+.2f} k_steps {rec['duration']}"
        )
        print(line, file=self.out, flush=True)
        if self.json_log is not None:
            self.json_log.write(json.dumps(rec) + "\n")
            self.json_log.flush()
        if self.rerun:
            import rerun as rr

            rr.log("autonomy/w", rr.Scalars(rec["w"]))
            rr.log("autonomy/obeyed", rr.Scalars(float(rec["obeyed"])))
            if math.isfinite(rec["loss"]):
                rr.log("autonomy/loss", rr.Scalars(rec["loss"]))
            rr.log("autonomy/option/learned", rr.Scalars(b.learned))
            rr.log("autonomy/option/chosen", rr.Scalars(b.choice))
            if b.commanded is not None:
                rr.log("autonomy/option/commanded", rr.Scalars(b.commanded))
            rr.log("autonomy/score", rr.BarChart(np.where(np.isfinite(b.score), b.score, 0.0)))
            rr.log("autonomy/log", rr.TextLog(line))


# -- the loop --------------------------------------------------------------------------------
def run_live(
    problem,
    q: np.ndarray,
    cfg: LiveConfig,
    inbox: Inbox,
    sink: FeedbackSink,
    report: Reporter,
    *,
    sender: str = "run",
    should_stop: Callable[[], bool] = lambda: False,
) -> dict[str, Any]:
    """Run ``cfg.episodes`` episodes; returns a summary (decisions, obeyed, feedback, ...)."""
    return LiveRun(problem, q, cfg, inbox, sink, report, sender, should_stop).run()


class LiveRun:
    """The state of one ``run_live``: the current w, pause, pending scripted commands,
    the global decision index and the summary counters."""

    def __init__(self, problem, q, cfg, inbox, sink, report, sender, should_stop):
        if not getattr(problem, "smdp", False) or not hasattr(problem, "options"):
            raise ParamError(
                f"gpp run needs a fleet problem in the smdp view (options are allocations); "
                f"the checkpoint's problem is {problem.name} "
                f"({'smdp' if problem.smdp else 'mdp'})"
            )
        self.problem, self.q, self.cfg = problem, q, cfg
        self.inbox, self.sink, self.report = inbox, sink, report
        self.sender, self.should_stop = sender, should_stop
        self.n, self.m = problem.n_agents, problem.n_tasks
        for t in cfg.script:
            check_command(t.command, self.n, self.m)
        self.w = check_w(cfg.w)
        self.paused = cfg.paused
        self.timeout = problem.t_max if cfg.timeout is None else int(cfg.timeout)
        self.pending = list(cfg.script)  # in file order; issued when due
        self.k = 0  # global decision index
        self.fb_seq = 0
        self.summary: dict[str, Any] = {
            "decisions": 0,
            "commanded": 0,
            "obeyed": 0,
            "feedback_sent": 0,
            "feedback_unsent": 0,
            "episodes": 0,
            "completed": 0,
            "stopped": "",
        }

    def run(self) -> dict[str, Any]:
        from gpp import evaluation as ev

        start = ev.start_states(self.problem, self.cfg.episodes, self.cfg.seed)
        for e in range(self.cfg.episodes):
            self._episode(e, start.take(np.array([e])))
            if self.summary["stopped"]:
                break
        return self.summary

    # -- one episode --------------------------------------------------------------------------
    def _episode(self, e: int, state) -> None:
        problem, report = self.problem, self.report
        rng = np.random.default_rng([self.cfg.seed, 1, e])
        book = CommandBook(self.n, self.m)
        step = 0
        report.world(state, self.k, new_episode=True)
        while True:
            budget = np.maximum(self.timeout - state["t"], 0)
            if problem.done(state)[0] or budget[0] <= 0:
                break  # before taking input: a command at k belongs to decision k
            self._take_input(book, e, step)
            while self.paused and not self.summary["stopped"] and not self.should_stop():
                time.sleep(0.05)
                self._take_input(book, e, step)
            if self.should_stop() and not self.summary["stopped"]:
                self.summary["stopped"] = "signal"
            if self.summary["stopped"]:
                break
            self._decide(state, book, rng, budget, e, step)
            self.k += 1
            step += 1
            report.world(state, self.k, new_episode=False)
        for t in [t for t in self.pending if t.missed(e + 1)]:
            self.pending.remove(t)
            report.event(f"scripted command not issued (episode {e} ended): {t.command.describe()}")
        for c in book.clear():
            report.event(f"command ended with the episode: {c.describe()}")
        done = bool(problem.done(state)[0])
        self.summary["episodes"] += 1
        self.summary["completed"] += done
        steps = int(state["t"][0])
        report.event(
            f"episode {e} {'done' if done else 'ended'} after {steps} steps",
            episode=e,
            steps=steps,
            completed=done,
        )

    def _take_input(self, book: CommandBook, e: int, step: int) -> None:
        """Scripted commands that are due, then operator input from the inbox."""
        for t in [t for t in self.pending if t.due(self.k, e, step)]:
            self.pending.remove(t)
            _issue(book, t.command, self.report)
        for what, value in self.inbox.poll():
            if what == "command":
                try:
                    check_command(value, self.n, self.m)
                except ParamError as exc:
                    self.report.event(f"rejected command: {exc}")
                    continue
                _issue(book, value, self.report)
            elif what == "autonomy":
                self.w = value
                self.report.event(f"autonomy w = {value:g}", w=value)
            elif what in ("pause", "resume"):
                self.paused = what == "pause"
                self.report.event("paused" if self.paused else "resumed")
            elif what == "stop":
                self.summary["stopped"] = "operator"

    # -- one decision -------------------------------------------------------------------------
    def _decide(self, state, book: CommandBook, rng, budget, e: int, step: int) -> None:
        """Blend, send the fresh commands' feedback, execute, report, pace."""
        problem = self.problem
        for c in book.expire_done(state["done"][0]):
            self.report.event(f"command done: {c.describe()}")
        s = int(problem.observe(state)[0])
        valid = problem.valid_actions(np.array([s]))[0]
        heuristic = int(problem.greedy(state)[0])
        active = book.active()
        b = blend(self.q[s], valid, problem.options, active, self.w, heuristic)
        self._feedback(book, s, b)
        t_step, t0 = int(state["t"][0]), time.monotonic()
        d = problem.decide(state, np.array([b.choice]), rng, budget=budget)
        dur = int(d.duration[0])
        rec = {
            "kind": "decision",
            "episode": e,
            "k": self.k,
            "step": step,
            "t": t_step,
            "s": s,
            "w": self.w,
            "valid": [int(x) for x in np.flatnonzero(valid)],
            "heuristic": heuristic,
            "commands": [
                {
                    "agent": c.agent,
                    "task": c.task,
                    "decisions": c.decisions,
                    "source": c.source,
                    "text": _short(c),
                }
                for c in active
            ],
            "learned": b.learned,
            "commanded": b.commanded,
            "choice": b.choice,
            "alloc": [int(x) - 1 for x in problem.options.decode([b.choice])[0]],
            "obeyed": bool(active) and b.obeyed,
            "loss": b.loss,
            "reward": float(d.reward[0]),
            "duration": dur,
            "terminated": bool(d.terminated[0]),
            "truncated": bool(d.truncated[0]),
        }
        self.report.decision(rec, b)
        self.summary["decisions"] += 1
        self.summary["commanded"] += bool(active)
        self.summary["obeyed"] += bool(active) and b.obeyed
        for c in book.tick():
            self.report.event(f"command expired: {c.describe()}")
        _pace(self.cfg.pace * dur - (time.monotonic() - t0), self.should_stop)

    def _feedback(self, book: CommandBook, s: int, b: Blend) -> None:
        """Each command becomes human reward once, for the (s, o) that obeys it."""
        if self.cfg.feedback == 0 or b.commanded is None:
            return
        for c in book.fresh():
            if not self.sink.connected():
                self.summary["feedback_unsent"] += 1
                continue
            # No w: the learner credits it with its own, the run's only w.
            self.sink.send(
                PairFeedback(
                    s, b.commanded, self.cfg.feedback, self.fb_seq, self.sender, c.agent, c.task
                )
            )
            self.fb_seq += 1
            self.summary["feedback_sent"] += 1


def _short(c: Command) -> str:
    return f"a{c.agent}->{'none' if c.task is None else f't{c.task}'}"


def _issue(book: CommandBook, cmd: Command, report: Reporter) -> None:
    old = book.add(cmd)
    extra = f" (replaces {old.describe()})" if old else ""
    report.event(
        f"command {cmd.describe()} from {cmd.source}{extra}",
        agent=cmd.agent,
        task=cmd.task,
        source=cmd.source,
    )


def _pace(seconds: float, should_stop: Callable[[], bool]) -> None:
    """Sleep ``seconds`` in short slices so a stop request is seen promptly."""
    end = time.monotonic() + seconds
    while not should_stop():
        left = end - time.monotonic()
        if left <= 0:
            return
        time.sleep(min(left, 0.05))


# -- checkpoint ------------------------------------------------------------------------------
def load_policy(path: str | Path):
    """(problem, Q) from a checkpoint; ``ParamError`` with one line if it cannot be used."""
    from gpp.train import load_checkpoint, make_problem

    p = Path(path)
    if not p.is_file():
        raise ParamError(f"checkpoint '{path}' cannot be read: no such file")
    try:
        result = load_checkpoint(p)
    except ParamError:
        raise
    except Exception as exc:  # a truncated or foreign file: zip, json, key errors
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ParamError(f"checkpoint '{path}' cannot be read: {text}") from None
    problem = make_problem(result.config.problem, result.config.overrides)
    q = np.asarray(result.snapshot.q)
    if q.shape != (problem.n_states, problem.n_actions):
        raise ParamError(
            f"checkpoint '{path}' has a {q.shape[0]}x{q.shape[1]} table, its problem needs "
            f"{problem.n_states}x{problem.n_actions}"
        )
    return problem, q


# -- Zenoh -----------------------------------------------------------------------------------
class ZenohLink:
    """Inbox and FeedbackSink over one Zenoh session (FIFO channels, pulled by the loop).

    Subscribes to control/command, control/autonomy, control/stop|pause|resume, to the
    learner's liveliness token and its stats (where the run's w is read); publishes
    feedback on human/pair_feedback (reliable).
    """

    def __init__(self, session, run: str, report: Reporter):
        import zenoh

        from fleet_wire.protocol import Autonomy, Keys, PairFeedback, Pause, Resume, Stop
        from fleet_wire.zsession import reliable_publisher

        self.session, self.report = session, report
        k = Keys(run)
        fifo = zenoh.handlers.FifoChannel
        self.cmd_sub = session.declare_subscriber(k.control("command"), fifo(256))
        self.ctl_subs = [
            session.declare_subscriber(k.control(c.command), fifo(64))
            for c in (Autonomy, Stop, Pause, Resume)
        ]
        self.alive_sub = session.liveliness().declare_subscriber(
            k.alive("learner", "*"), fifo(64), history=True
        )
        self.stats_sub = session.declare_subscriber(
            k.stats("learner", 0), zenoh.handlers.RingChannel(1)
        )
        self.pub = reliable_publisher(session, k.human(PairFeedback.kind))
        self.learners: set[str] = set()
        self.keys = k
        self.rejected = 0

    def _reject(self, key, exc) -> None:
        self.rejected += 1
        self.report.event(f"rejected message on {key}: {exc} ({self.rejected} so far)")

    def poll(self) -> list[tuple[str, Any]]:
        from fleet_wire.protocol import Autonomy, OperatorCommand, WireError, decode_control
        from operator_console.autonomy import from_wire

        out: list[tuple[str, Any]] = []
        for sub in (self.cmd_sub, *self.ctl_subs):
            while (sample := sub.try_recv()) is not None:
                key = str(sample.key_expr)
                try:
                    msg = decode_control(sample.payload.to_bytes(), key)
                except WireError as exc:
                    self._reject(key, exc)
                    continue
                if isinstance(msg, OperatorCommand):
                    out.append(("command", from_wire(msg)))
                else:
                    out.append((msg.command, msg.w if isinstance(msg, Autonomy) else None))
        return out

    def learner_operator(self, timeout: float) -> dict[str, Any] | None:
        """The operator state (w, paused, ...) of the run's learner, which owns it (its
        stats carry it), or None when no learner is there or none reports within
        ``timeout`` seconds."""
        from fleet_wire.protocol import WireError, decode_stats

        t0 = time.monotonic()
        while time.monotonic() < t0 + timeout:
            sample = self.stats_sub.try_recv()
            if sample is None:
                # Liveliness history arrives within milliseconds of subscribing; a
                # moment without a learner token means there is no learner.
                if time.monotonic() > t0 + PRESENCE_S and not self.connected():
                    return None
                time.sleep(0.05)
                continue
            try:
                op = decode_stats(sample.payload.to_bytes())["operator"]
                return {"w": float(op["w"]), "paused": bool(op["paused"])}
            except (WireError, KeyError, TypeError, ValueError) as exc:
                self._reject(str(sample.key_expr), exc)
        return None

    def set_w(self, w: float, sender: str) -> None:
        """Ask the learner, the owner of w, to change it (as a console does)."""
        from fleet_wire.protocol import Autonomy, encode_control
        from fleet_wire.zsession import reliable_publisher

        pub = reliable_publisher(self.session, self.keys.control(Autonomy.command))
        try:
            pub.put(encode_control(Autonomy(sender=sender, w=w)))
        finally:
            pub.undeclare()

    def connected(self) -> bool:
        import zenoh

        while (sample := self.alive_sub.try_recv()) is not None:
            key = str(sample.key_expr)
            if sample.kind == zenoh.SampleKind.DELETE:
                self.learners.discard(key)
            else:
                self.learners.add(key)
        return bool(self.learners)

    def send(self, feedback: PairFeedback) -> None:
        from fleet_wire.protocol import encode_pair_feedback

        self.pub.put(encode_pair_feedback(feedback))

    def close(self) -> None:
        from fleet_wire.zsession import undeclare_all

        for sub in self.ctl_subs:
            try:
                sub.undeclare()
            except Exception:  # the session may already have dropped it
                pass
        undeclare_all(self, ("cmd_sub", "alive_sub", "stats_sub", "pub"))


def main(args) -> int:
    """``gpp run`` (argparse namespace from ``operator_console.cli_run``)."""
    from fleet_wire.protocol import check_run
    from fleet_wire.signals import StopFlag
    from operator_console.autonomy import parse_script

    check_run(args.run)
    w_flag = None if args.w is None else check_w(args.w)
    w = DEFAULT_W if w_flag is None else w_flag
    if args.episodes < 1:
        raise ParamError(f"parameter 'episodes' = {args.episodes} is out of range: must be >= 1")
    if not (math.isfinite(args.pace) and args.pace >= 0):
        raise ParamError(f"parameter 'pace' = {args.pace} is out of range: must be >= 0")
    if not math.isfinite(args.feedback) or abs(args.feedback) > 1e6:
        raise ParamError(f"parameter 'feedback' = {args.feedback} must be a finite number")
    script: list[Timed] = []
    if args.commands:
        try:
            text = Path(args.commands).read_text()
        except OSError as exc:
            raise ParamError(
                f"commands file '{args.commands}' cannot be read: {exc.strerror}"
            ) from None
        script = parse_script(text, where=args.commands)
    problem, q = load_policy(args.checkpoint)
    if not getattr(problem, "smdp", False) or not hasattr(problem, "options"):
        raise ParamError(
            f"gpp run needs a fleet problem in the smdp view; the checkpoint's is {problem.name}"
        )
    for t in script:
        try:
            check_command(t.command, problem.n_agents, problem.n_tasks)
        except ParamError as exc:
            raise ParamError(f"{args.commands}:{t.command.seq}: {exc}") from None
        if t.episode is not None and t.episode >= args.episodes:
            raise ParamError(
                f"{args.commands}:{t.command.seq}: episode {t.episode} is not run "
                f"(--episodes {args.episodes})"
            )
    cfg = LiveConfig(
        w=w,
        episodes=args.episodes,
        seed=args.seed,
        pace=args.pace,
        timeout=args.timeout,
        feedback=args.feedback,
        script=script,
    )

    rerun = _start_rerun(args)
    json_log = open(args.json_log, "w") if args.json_log else None  # noqa: SIM115
    report = Reporter(problem, sys.stdout, json_log, rerun)
    stop = StopFlag()
    link: Any = Offline()
    session = None
    try:
        if not args.offline:
            from fleet_wire.zsession import open_session, zenoh_config

            session = open_session(zenoh_config(args, role="run"), "gpp run")
            link = ZenohLink(session, args.run, report)
            w, cfg.paused, w_source = _run_w(link, w_flag, sender=f"run-{args.run}-w")
            cfg.w = w
        else:
            w_source = "--w" if w_flag is not None else "default"
        d = problem.describe()
        where = (
            "offline"
            if args.offline
            else f"listening on {link.keys.control('command')} and control/autonomy"
        )
        report.event(
            f"{d['problem']} n={problem.n_agents} m={problem.n_tasks}, w = {w:g} ({w_source}), "
            f"{args.episodes} episode(s), pace {args.pace:g} s/step, "
            f"{len(script)} scripted command(s); {where}"
        )
        if cfg.paused:
            report.event("paused: the fleet is paused; waiting for resume")
        summary = run_live(
            problem,
            q,
            cfg,
            link,
            link,
            report,
            sender=f"run-{args.run}",
            should_stop=lambda: bool(stop),
        )
        report.event(
            "summary: " + ", ".join(f"{k} {v}" for k, v in summary.items() if v != ""),
            **{"summary": summary},
        )
    finally:
        if isinstance(link, ZenohLink):
            link.close()
        if session is not None:
            session.close()
        if json_log is not None:
            json_log.close()
        if rerun:
            import rerun as rr

            rr.disconnect()
    return 0


def _run_w(link: ZenohLink, w_flag: float | None, sender: str) -> tuple[float, bool, str]:
    """The autonomy weight to start with, whether the fleet is paused, and where w came
    from.

    The run's learner owns both: without --w, `gpp run` takes the learner's w; with --w
    it sets the learner's (every reader follows the same control message). Without a
    learner, --w or the default, unpaused.
    """
    op = link.learner_operator(LEARNER_WAIT_S)
    if op is None:
        return (DEFAULT_W, False, "default") if w_flag is None else (w_flag, False, "--w")
    owner, paused = op["w"], op["paused"]
    if w_flag is None or w_flag == owner:
        return owner, paused, "the learner's"
    link.set_w(w_flag, sender)
    return w_flag, paused, f"--w, sent to the learner (it had {owner:g})"


def _start_rerun(args) -> bool:
    """Initialise the Rerun sink the flags ask for; False when none was asked for."""
    if not (args.rrd or args.spawn or args.serve_web):
        return False
    try:
        from operator_console import rerun_world  # noqa: F401 - checked before any logging
    except ImportError as exc:
        raise ParamError(f"Rerun logging is not available: {exc}") from None
    import rerun as rr

    rr.init("gpp_run", recording_id=f"gpp-run-{args.run}", spawn=False)
    if args.rrd:
        Path(args.rrd).parent.mkdir(parents=True, exist_ok=True)
        rr.save(args.rrd)
    elif args.spawn:
        rr.spawn()
    else:
        url = rr.serve_grpc()
        rr.serve_web_viewer(connect_to=url, open_browser=False)
        print(f"gpp run: Rerun web viewer serving {url}", flush=True)
    return True
