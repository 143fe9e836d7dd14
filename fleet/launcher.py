"""Start, supervise and stop one run's processes: a learner (with its router) and N actors.

Children are real OS processes (``sys.executable -m cli ...``) in their own session,
so a Ctrl-C reaches only the launcher, which then stops them in order: actors first (they
flush), then the learner (it applies what they flushed and writes its final checkpoint).
Each child is sent SIGTERM by pid, waited for, and SIGKILLed after a timeout. A crashed
actor is restarted with exponential back-off. A learner that dies is restarted with
``--resume`` (from its last checkpoint; actors re-send what the crash lost) with back-off,
at most ``learner_restarts`` times in a row, each said on the console; then the run fails.
Progress comes from the learner's stats topic, read through a Zenoh client session; the
same session watches the actors' stats, so an actor whose process exists but that has
stopped reporting (SIGSTOP, a hang) is named as stalled and not counted as up.
"""

from __future__ import annotations

import itertools
import math
import os
import signal
import socket
import subprocess
import time
from dataclasses import dataclass, field

from fleet_wire.signals import PARENT_ENV, StopFlag
from gpp.evaluation import BASELINES
from gpp.params import ParamError

BACKOFF_FIRST_S = 0.5
BACKOFF_MAX_S = 30.0
STABLE_S = 60.0  # an actor that ran this long starts its back-off from scratch again
LEARNER_RESTARTS = 5  # consecutive learner restarts before the run is given up
# An actor reports every 0.5 s; one silent this long while the learner reports is stalled.
STALL_S = 5.0


@dataclass
class Child:
    name: str
    argv: list[str]
    proc: subprocess.Popen | None = None
    started: float = 0.0
    restarts: int = 0
    failures: int = 0  # consecutive
    restart_at: float | None = None
    done: bool = False
    history: list[int] = field(default_factory=list)  # exit codes
    ident: int | None = None  # actor id (stats are matched to the process by it)

    def start(self, env: dict[str, str]) -> None:
        self.proc = subprocess.Popen(self.argv, env=env, start_new_session=True)
        self.started = time.monotonic()
        self.restart_at = None
        print(f"gpp up: started {self.name} (pid {self.proc.pid})", flush=True)


def same_code_env() -> dict[str, str]:
    """Environment that makes a ``python -m cli`` child import the code this process runs.

    ``-m`` puts the working directory first on the child's path. After `pip install .`
    in a checkout the `gpp` script runs the installed package, so its children imported
    the checkout instead: two copies of the code in one fleet (an edited checkout's
    actors under the installed launcher), and on a fresh machine numba compiled every
    kernel twice, once per copy (tests/test_up_children_code.py). PYTHONSAFEPATH (3.11)
    drops that first entry; the directory this package came from (``cli`` is installed
    beside it) goes first on PYTHONPATH.
    """
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    path = [root, *filter(None, os.environ.get("PYTHONPATH", "").split(os.pathsep))]
    return {"PYTHONSAFEPATH": "1", "PYTHONPATH": os.pathsep.join(path)}


def check_port_free(port: int, what: str = "port", flag: str = "--port") -> None:
    """Refuse a loopback port something already listens on, before any process starts (a
    second fleet on a busy port used to fail its learner while its actors and recorder
    joined the first fleet's router and corrupted its recording)."""
    with socket.socket() as s:
        # As the router binds: a port whose last connections are in TIME_WAIT is free.
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            raise ParamError(
                f"{what} {port} on 127.0.0.1 is in use (another fleet or viewer?); choose a "
                f"free one with {flag}"
            ) from None


def describe_exit(code: int) -> str:
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def stop_children(children: list[Child], timeout: float) -> None:
    """SIGTERM each live child by pid, wait up to ``timeout``, then SIGKILL survivors."""
    live = [c for c in children if c.proc is not None and c.proc.poll() is None]
    for c in live:
        try:
            os.kill(c.proc.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
    deadline = time.monotonic() + timeout
    for c in live:
        try:
            c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            print(f"gpp up: {c.name} did not stop in {timeout:g} s; killing it", flush=True)
            try:
                os.kill(c.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            c.proc.wait()


def _number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def progress_fields(s: dict) -> dict | None:
    """The fields of a learner stats message the progress line shows, checked; None if
    one is missing or malformed. Anyone on the stats key can publish (issue 10: a stats
    message without 'episodes' crashed `gpp up` with a KeyError), so nothing is assumed."""
    out = {}
    for name, default in (
        ("episodes", None),
        ("version", None),
        ("episodes_target", 1),
        ("transitions_per_s", 0.0),
        ("worst_lag", 0),
        ("transitions", 0),
    ):
        v = s.get(name, default)
        if v is None and default is not None:  # the learner sends None for "not yet"
            v = default
        if not _number(v):
            return None
        out[name] = v
    gap = s.get("test_gap_to_greedy")
    rejected = s.get("rejected", {})
    if gap is not None and not _number(gap):
        return None
    if not isinstance(rejected, dict) or not all(_number(x) for x in rejected.values()):
        return None
    total = sum(rejected.values())
    if not _number(total):  # 1e308 + 1e308
        return None
    out["gap"], out["rejected"] = gap, int(total)
    base = s.get("test_baseline")
    out["baseline"] = base if base in BASELINES else "greedy"
    return out


class LagWatch:
    """Actors outrunning the learner (issue 12) show as lag growth, which must not be silent.

    An actor's lag is the number of learner versions between the snapshot a batch was made
    with and the one it is applied to. While the learner keeps up it hovers (the learner
    makes one version per batch and broadcasts every few); when the actors produce faster
    than it applies, batches queue and the worst lag grows from one progress line to the
    next. ``note`` returns a one-line warning, with what to change, once the worst lag has
    grown on ``grow`` lines in a row and exceeds ``floor`` versions; then again only once
    it has doubled since the last warning.
    """

    def __init__(self, grow: int = 3, floor: int = 128):
        # floor: above the hovering lag of a fleet that keeps up (vrp 2x3, 2 actors on 2
        # cores: 6 to 63 versions on 2026-12-15; 4 actors, which outran the learner: 607,
        # then 850), so noise there is never reported.
        self.grow, self.floor = int(grow), int(floor)
        self.lags: list[int] = []
        self.warned_at = 0

    def note(self, worst_lag: int, actors: int) -> str | None:
        self.lags = (self.lags + [int(worst_lag)])[-(self.grow + 1) :]
        lags = self.lags
        growing = len(lags) > self.grow and all(b > a for a, b in itertools.pairwise(lags))
        if not growing or lags[-1] < max(self.floor, 2 * self.warned_at):
            return None
        self.warned_at = lags[-1]
        return (
            f"gpp up: warning: actors outrun the learner (worst lag {lags[-1]:,} versions and "
            f"growing over {self.grow} progress lines): lower --actors (now {actors}) or "
            "raise --batch, so the learner can apply what they send"
        )


class WaitWatch:
    """Actors held back by their in-flight window (``gpp actor --max-inflight``) are the
    other face of actors outrunning the learner: their lag stays bounded, so ``LagWatch``
    never fires, but the learner sets the pace and more actors add nothing. ``note`` takes
    the actors' latest shares of time spent waiting and returns a one-line warning, with
    what to change, once the mean share has been at least ``share`` on ``lines`` progress
    lines in a row; again only after it has fallen below and risen again.
    """

    def __init__(self, lines: int = 3, share: float = 0.5):
        self.lines, self.share = int(lines), float(share)
        self.run = 0  # progress lines in a row at or above the share
        self.warned = False

    def note(self, shares: list[float], actors: int) -> str | None:
        mean = sum(shares) / len(shares) if shares else 0.0
        if mean < self.share:
            self.run, self.warned = 0, False
            return None
        self.run += 1
        if self.run < self.lines or self.warned:
            return None
        self.warned = True
        return (
            f"gpp up: warning: the actors wait for the learner {100 * mean:.0f}% of the time "
            f"(their in-flight windows are full): the learner is the limit, so more actors "
            f"add nothing; lower --actors (now {actors}) or raise --batch"
        )


class Progress:
    """Learner stats from Zenoh (latest wins), printed as one line every ``every_s``;
    malformed stats are counted (``ignored``) and never replace the last good ones."""

    def __init__(
        self,
        run: str,
        endpoint: str,
        every_s: float = 2.0,
        credentials=None,
        stall_s: float = STALL_S,
        estimate=None,
    ):
        self.run, self.endpoint, self.every_s = run, endpoint, every_s
        # (gpp.estimate.Estimate, episodes): the ETA before any episode has ended.
        self.estimate = estimate
        self.started = time.monotonic()
        self.first_rows: tuple[float, float] | None = None  # (time, work done) of the first rows
        self.stall_s = float(stall_s)
        self.actor_sub = None
        self.heard: dict[int, float] = {}  # actor id -> when its last stats came
        self.learner_heard = 0.0  # when the last well-formed learner stats came
        self.stalled: dict[int, float] = {}  # actor id -> since when it is silent
        self.credentials = credentials  # fleet_wire.access.Credentials (observer) or None
        self.session = self.sub = None
        self.next_try = self.next_print = time.monotonic() + 1.0
        self.last: dict | None = None  # the newest well-formed learner stats
        self.ignored = 0  # stats messages that did not decode or were malformed
        self.first: tuple[float, float] | None = None  # (time, episodes) of the first line
        self.lag = LagWatch()
        self.waits = WaitWatch()
        self.wait_share: dict[int, float] = {}  # actor id -> its latest window wait share

    def _open(self) -> None:
        import json

        import zenoh

        from fleet_wire.protocol import Keys

        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([self.endpoint]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        if self.credentials is not None:
            from fleet_wire.access import apply

            apply(conf, self.credentials, router=False, prefix="")
        try:
            self.session = zenoh.open(conf)
        except zenoh.ZError:
            self.next_try = time.monotonic() + 1.0
            return
        self.sub = self.session.declare_subscriber(
            Keys(self.run).stats("learner", 0), zenoh.handlers.RingChannel(1)
        )
        self.actor_sub = self.session.declare_subscriber(
            Keys(self.run).stats("actor", "*"), zenoh.handlers.RingChannel(256)
        )

    def _hear_actors(self, now: float) -> None:
        """Note which actors reported (the key names the actor) and how much of their
        time they waited for the learner (a malformed message only loses that share)."""
        from fleet_wire.protocol import WireError, decode_stats

        while (sample := self.actor_sub.try_recv()) is not None:
            ident = str(sample.key_expr).rsplit("/", 1)[-1]
            if not ident.isdigit():
                continue
            self.heard[int(ident)] = now
            try:
                share = decode_stats(sample.payload.to_bytes()).get("window_wait_share")
            except WireError:
                continue
            if isinstance(share, int | float) and not isinstance(share, bool) and share >= 0:
                self.wait_share[int(ident)] = min(float(share), 1.0)

    def watch(self, actors: list[Child], now: float | None = None) -> list[Child]:
        """The running actors that are stalled: their process exists, but they have not
        reported for ``stall_s`` while the learner does (an actor waiting for a missing
        learner is not stalled). Says so once when one stalls and when it reports again."""
        now = time.monotonic() if now is None else now
        learner_up = now - self.learner_heard < self.stall_s
        out = []
        for a in actors:
            if a.ident is None or a.proc is None or a.proc.poll() is not None:
                self.stalled.pop(a.ident, None)
                continue
            last = max(self.heard.get(a.ident, 0.0), a.started)
            silent = now - last
            if a.ident in self.stalled:
                if silent < self.stall_s:
                    print(
                        f"gpp up: {a.name} reports again after "
                        f"{now - self.stalled.pop(a.ident):.0f} s",
                        flush=True,
                    )
                else:
                    out.append(a)
            elif learner_up and silent >= self.stall_s and now - a.started > 2 * self.stall_s:
                self.stalled[a.ident] = last
                print(
                    f"gpp up: {a.name} (pid {a.proc.pid}) is stalled: its process exists but "
                    f"it has not reported for {silent:.0f} s (stopped, or stuck)",
                    flush=True,
                )
                out.append(a)
        return out

    def poll(self, actors_up: int, actors: int, stalled: list[Child] = ()) -> None:
        from fleet_wire.protocol import WireError, decode_stats

        now = time.monotonic()
        if self.session is None:
            if now >= self.next_try:
                self._open()
            return
        self._hear_actors(now)
        sample = self.sub.try_recv()
        if sample is not None:
            try:
                fields = progress_fields(decode_stats(sample.payload.to_bytes()))
            except WireError as exc:  # checked against the wire schema: never a KeyError
                fields = None
                if self.ignored == 0:
                    print(f"gpp up: ignored a learner stats message: {exc}", flush=True)
            if fields is None:
                self.ignored += 1
            else:
                self.last = fields
                self.learner_heard = now
        if self.last is None or now < self.next_print:
            return
        self.next_print = now + self.every_s
        s = self.last
        gap = s["gap"]
        target = max(int(s["episodes_target"]), 1)
        share = min(100.0, max(0.0, 100 * s["episodes"] / target))
        # ETA from the episode rate since the first stats (a resumed run starts mid-way).
        if self.first is None:
            self.first = (now, s["episodes"])
        t0, e0 = self.first
        rate = (s["episodes"] - e0) / (now - t0) if now > t0 else 0.0
        left = max(target - s["episodes"], 0)
        eta = f"ETA {left / rate:,.0f} s" if rate > 0 else self._early_eta(s, now)
        up = f"actors {actors_up}/{actors}"
        if stalled:
            up += f" (stalled: {', '.join(a.name for a in stalled)})"
        print(
            f"gpp up: episode {int(s['episodes']):,}/{target:,} ({share:.0f}%, {eta})  "
            f"{s['transitions_per_s']:,.0f} transitions/s  version {int(s['version']):,}  "
            f"worst lag {s['worst_lag']}  vs {s['baseline']} "
            f"{'-' if gap is None else f'{100 * gap:+.1f}%'}  {up}  "
            f"rejected {s['rejected']}",
            flush=True,
        )
        if (warning := self.lag.note(s["worst_lag"], actors)) is not None:
            print(warning, flush=True)
        if (warning := self.waits.note(list(self.wait_share.values()), actors)) is not None:
            print(warning, flush=True)

    def _early_eta(self, s: dict, now: float) -> str:
        """The ETA while no episode has finished (a lookahead episode can take minutes):
        from the training rows so far against the up-front estimate's rows per episode,
        else the estimate itself; ``ETA -`` without an estimate."""
        if self.estimate is None:
            return "ETA -"
        from gpp.estimate import human, work_done

        est, episodes = self.estimate
        # Timed from the first stats that counted rows: the processes' start is not work.
        if self.first_rows is None and s["transitions"] > 0:
            self.first_rows = (now, work_done(s["transitions"], est, episodes))
        if self.first_rows is not None:
            t0, w0 = self.first_rows
            done = work_done(s["transitions"], est, episodes)
            if now > t0 and done > w0:
                left = (now - t0) * (1 - done) / (done - w0)
                return f"ETA ~{human(left)} (from transitions)"
        return f"ETA ~{human(max(est.train_s - (now - self.started), 0.0))} (estimate)"

    def close(self) -> None:
        if self.ignored:
            print(f"gpp up: ignored {self.ignored} malformed learner stats messages", flush=True)
        for sub in (self.actor_sub, self.sub):
            if sub is not None:
                sub.undeclare()
        if self.session is not None:
            self.session.close()


def supervise(
    learner: Child,
    actors: list[Child],
    progress: Progress | None,
    *,
    stop: StopFlag,
    actor_delay_s: float = 0.0,
    stop_timeout_s: float = 10.0,
    recorder: Child | None = None,
    recorder_grace_s: float = 5.0,
    viewer_note: str | None = None,
    learner_restarts: int = LEARNER_RESTARTS,
) -> int:
    """Run until the learner finishes (exit 0), fails more than ``learner_restarts`` times
    in a row (1), or ``stop`` is set (130). A failed learner is restarted with ``--resume``
    after a back-off (its router goes with it: actors and the stats session reconnect).

    ``recorder`` (``gpp record``) is an observer: it is started after the learner, never
    restarted, its failure does not fail the run, and it is stopped last so that it sees
    the learner's final stats (it exits by itself soon after them, within
    ``recorder_grace_s``; then it is sent SIGTERM, on which it flushes its .rrd file).
    A recorder that serves the web viewer (``viewer_note``: where) keeps serving after a
    finished run until ``stop``; it then ends the viewer, so nothing outlives the command.
    """
    env = {**os.environ, PARENT_ENV: str(os.getpid()), **same_code_env()}
    learner.start(env)
    if recorder is not None:
        recorder.start(env)
    if actor_delay_s:
        time.sleep(actor_delay_s)
    for a in actors:
        a.start(env)
    code = None
    try:
        while code is None:
            if stop:
                print(f"gpp up: {stop.reason}: stopping the fleet", flush=True)
                code = 130
                break
            now = time.monotonic()
            if learner.restart_at is not None:
                if now >= learner.restart_at:
                    learner.restarts += 1
                    learner.start(env)
            elif (rc := learner.proc.poll()) is not None:
                learner.history.append(rc)
                if rc == 0:
                    print("gpp up: learner finished", flush=True)
                    code = 0
                    break
                learner.failures = 1 if now - learner.started > STABLE_S else learner.failures + 1
                if learner.failures > learner_restarts:
                    print(
                        f"gpp up: learner failed: {describe_exit(rc)}; {learner.failures - 1} "
                        f"restarts in a row did not help, giving up",
                        flush=True,
                    )
                    code = 1
                    break
                delay = min(BACKOFF_FIRST_S * 2 ** (learner.failures - 1), BACKOFF_MAX_S)
                learner.restart_at = now + delay
                _resuming(learner)
                print(
                    f"gpp up: learner {describe_exit(rc)}; restarting it with --resume in "
                    f"{delay:.1f} s (restart {learner.failures} of at most {learner_restarts})",
                    flush=True,
                )
            for a in actors:
                if a.done:
                    continue
                if a.restart_at is not None:
                    if now >= a.restart_at:
                        a.restarts += 1
                        a.start(env)
                    continue
                rc = a.proc.poll()
                if rc is None:
                    continue
                a.history.append(rc)
                if rc == 0:
                    a.done = True
                    continue
                a.failures = 1 if now - a.started > STABLE_S else a.failures + 1
                delay = min(BACKOFF_FIRST_S * 2 ** (a.failures - 1), BACKOFF_MAX_S)
                a.restart_at = now + delay
                print(
                    f"gpp up: {a.name} {describe_exit(rc)}; restarting in {delay:.1f} s "
                    f"(restart {a.restarts + 1})",
                    flush=True,
                )
            if progress is not None:
                stalled = progress.watch(actors) if progress.actor_sub is not None else []
                up = sum(1 for a in actors if a.proc is not None and a.proc.poll() is None)
                progress.poll(up - len(stalled), len(actors), stalled)
            time.sleep(0.05)
    finally:
        stop_children(actors, stop_timeout_s)
        stop_children([learner], stop_timeout_s)
        if recorder is not None and recorder.proc is not None:
            if code == 0:  # a finished run: let the recorder log the final policy
                try:
                    recorder.proc.wait(timeout=recorder_grace_s)
                except subprocess.TimeoutExpired:
                    pass
                if viewer_note and recorder.proc.poll() is None and not stop:
                    print(
                        f"gpp up: run finished; the web viewer keeps serving at {viewer_note} "
                        "until Ctrl-C",
                        flush=True,
                    )
                    while recorder.proc.poll() is None and not stop:
                        time.sleep(0.2)
            stop_children([recorder], stop_timeout_s)
            rc = recorder.proc.returncode
            if rc not in (0, None):
                print(f"gpp up: recorder {describe_exit(rc)}", flush=True)
        if progress is not None:
            progress.close()
    return code


def _resuming(learner: Child) -> None:
    """The learner's argv for a restart: from its checkpoint, and retrying its router's
    port for a while (the dead process's socket may still be closing)."""
    if "--resume" not in learner.argv:
        learner.argv.append("--resume")
    if "--bind-retry-s" not in learner.argv:
        learner.argv += ["--bind-retry-s", "10"]
