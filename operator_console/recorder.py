"""Record a live run to Rerun: a Zenoh observer that never slows the fleet down.

``Recorder`` is a Zenoh client. Every subscription delivers into a pull channel and the
recorder's own loop drains them; callbacks never log or decode. The transitions topic goes
through a ring channel (oldest dropped when the recorder falls behind) because an observer
must never back-pressure the actors; drops are counted from the batches' sequence numbers
and logged. What it logs (entity paths; timelines in brackets):

  metrics/episode_length, metrics/return  the learning curve and utility  [episode]
  metrics/td_error      mean |TD error| of each batch under the newest snapshot  [learner_step]
  fleet/transitions_per_s, fleet/version, fleet/episodes, fleet/lag/<actor>,
  fleet/live_actors, fleet/rejected, test/gap_to_greedy  learner stats  [learner_step]
  fleet/members         liveliness count; events/fleet joins and leaves (TextLog)
  human/value, events/human   every human/** sample (scalar of 'value' + TextLog)
  events/control        every control/** sample (TextLog)
  test/lengths          policy test of the newest snapshot vs greedy (and optimal for the
                        problems with value iteration): mean episode length per policy
  world/..., cost/...   a watched episode replayed with the newest greedy policy  [episode_step]
  maze/...              value function and greedy policy of a grid world  [learner_step]

Every sample also carries the "wall" timeline (time.time()).
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
import zenoh

from fleet_wire.protocol import (
    ACTOR_ID_LIMIT,
    Feedback,
    Keys,
    PairFeedback,
    Stats,
    WireError,
    decode_control,
    decode_human,
    decode_snapshot,
    decode_stats,
    decode_transitions,
)
from fleet_wire.signals import StopFlag
from fleet_wire.snapshots import SnapshotAssembler
from fleet_wire.zsession import undeclare_all
from operator_console import rerun_world as rw

APP_ID = "gpp-fleet"
WATCH_EVERY_S = 2.0  # at most one watched episode per this many seconds
TEST_EVERY_S = 5.0  # policy test of the newest snapshot at most this often
WATCH_MAX_DECISIONS = 300  # long (MDP-view) episodes are cut short in the view
WATCH_SEED = 4242
TRANSITIONS_RING = 4096


@dataclass
class Sink:
    """Where the recording goes. ``rrd`` is always written when given; ``viewer`` adds one
    of: 'spawn' (a local viewer), 'web' (web viewer served on 127.0.0.1) or 'connect'
    (a running viewer at ``url``)."""

    rrd: Path | None = None
    viewer: str = "none"
    url: str | None = None
    web_port: int = 9090
    grpc_port: int = 9876


def web_url(web_port: int, grpc_port: int, host: str = "127.0.0.1") -> str:
    """The web viewer's address with the recording's gRPC proxy filled in."""
    return f"http://{host}:{web_port}/?url=rerun%2Bhttp%3A%2F%2F{host}%3A{grpc_port}%2Fproxy"


def blueprint(world_kind: str | None = "plane") -> rrb.Blueprint:
    """The fixed layout: world and cost on the left, curves in the middle, logs right.
    ``world_kind`` is the problem's ``capabilities(name).world``: "grid" (cells, values
    and greedy policy), "plane" (agents and tasks, cost matrix J) or None (no world: the
    policy test and the watched episode's length instead)."""
    if world_kind == "grid":
        world = rrb.Spatial2DView(origin="maze", name="grid: values and greedy policy")
        cost = rrb.BarChartView(origin="test/lengths", name="policy test")
    elif world_kind == "plane":
        world = rrb.Spatial2DView(origin="world", name="watched episode")
        cost = rrb.Spatial2DView(origin="cost/heatmap", name="cost matrix J")
    else:
        world = rrb.BarChartView(origin="test/lengths", name="policy test")
        cost = rrb.TimeSeriesView(origin="watch/length", name="watched episode length")
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(world, cost, row_shares=[3, 2]),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="metrics/episode_length", name="learning curve"),
                rrb.TimeSeriesView(origin="metrics/return", name="utility (return)"),
                rrb.TimeSeriesView(origin="metrics/td_error", name="TD / Bellman error"),
                rrb.TimeSeriesView(origin="fleet/transitions_per_s", name="transitions/s"),
                rrb.TimeSeriesView(origin="fleet/lag", name="policy lag per actor"),
            ),
            rrb.Vertical(
                rrb.Tabs(
                    rrb.TimeSeriesView(origin="fleet/version", name="policy version"),
                    rrb.TimeSeriesView(origin="test", name="vs greedy"),
                    rrb.BarChartView(origin="test/lengths", name="policy test"),
                    rrb.TimeSeriesView(origin="human", name="human reward"),
                ),
                rrb.TextLogView(origin="events/fleet", name="fleet"),
                rrb.TextLogView(origin="events/human", name="human"),
                rrb.TextLogView(origin="events/control", name="control"),
            ),
            column_shares=[3, 3, 2],
        ),
        # Wall time carries every entity; without a choice the viewer picks a timeline
        # on which only some views have data.
        rrb.TimePanel(timeline="wall", play_state="following"),
        collapse_panels=True,
    )


def start_sinks(sink: Sink, world_kind: str | None = "plane") -> subprocess.Popen | None:
    """Point the current recording at ``sink``; returns the web-viewer process if started."""
    sinks: list[Any] = []
    proc = None
    if sink.rrd is not None:
        sink.rrd.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(sink.rrd)))
    if sink.viewer == "spawn":
        rr.spawn(port=sink.grpc_port, connect=False)
        sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{sink.grpc_port}/proxy"))
    elif sink.viewer == "web":
        # A separate `rerun --serve-web` bound to loopback: rr.serve_grpc would listen on
        # every interface, and the viewer outlives the recorder for a look afterwards.
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "rerun",
                "--serve-web",
                "--bind",
                "127.0.0.1",
                "--port",
                str(sink.grpc_port),
                "--web-viewer-port",
                str(sink.web_port),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        time.sleep(1.0)  # let it bind before the gRPC sink connects
        sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{sink.grpc_port}/proxy"))
        print(f"recorder: web viewer at {web_url(sink.web_port, sink.grpc_port)}", flush=True)
    elif sink.viewer == "connect":
        sinks.append(rr.GrpcSink(sink.url))
    if not sinks:
        raise ValueError("the recorder needs at least one sink (an .rrd path or a viewer)")
    rr.set_sinks(*sinks)
    rr.send_blueprint(blueprint(world_kind), make_active=True, make_default=True)
    return proc


def _describe(msg: Any) -> str:
    """An operator message as ``name=value`` pairs (arrays by their length)."""
    parts = []
    for f in dataclasses.fields(msg):
        v = getattr(msg, f.name)
        parts.append(f"{f.name}={len(v)} values" if isinstance(v, np.ndarray) else f"{f.name}={v}")
    return ", ".join(parts)


def _flush_and_close() -> None:
    """Flush every sink (the .rrd file is complete afterwards) and detach them."""
    rec = rr.get_global_data_recording()
    if rec is not None:
        try:
            rec.flush(blocking=True)
        except TypeError:  # older signature without ``blocking``
            rec.flush()
    rr.disconnect()


class Recorder:
    """Observe run ``run`` through a Zenoh client session and log everything to Rerun."""

    def __init__(
        self,
        run: str,
        zenoh_config: zenoh.Config,
        sink: Sink,
        *,
        quiet: bool = False,
        episode_offset: int = 0,
    ):
        self.run_name, self.conf, self.sink, self.quiet = run, zenoh_config, sink, quiet
        self.keys = Keys(run)
        self.assembler = SnapshotAssembler()
        self.problem = None
        self._optimal_q: np.ndarray | None = None
        self.config: dict[str, Any] | None = None
        self.q: np.ndarray | None = None
        self.version = 0
        # Finished episodes seen (arrival order), counted on from ``episode_offset``: a
        # resumed run's segment continues the first one's episode timeline.
        self.start_episode = self.episode = int(episode_offset)
        self.members: set[str] = set()
        self.last_seq: dict[tuple[int, int], int] = {}
        self.dropped = 0
        self.watch_step = 0
        self.watched = 0
        self.next_watch = 0.0
        self.next_test = 0.0
        self.last_stats: Stats | None = None
        self.rejected: dict[str, int] = {}  # messages that did not decode, by reason
        self.final_seen = False
        self.counts = {"stats": 0, "snapshots": 0, "batches": 0, "human": 0, "control": 0}
        self._viewer: subprocess.Popen | None = None

    # -- set-up -------------------------------------------------------------------------------
    def _declare(self) -> None:
        s, k = self.session, self.keys
        fifo = zenoh.handlers.FifoChannel
        self.stats_sub = s.declare_subscriber(k.stats_all, fifo(1024))
        self.policy_sub = s.declare_subscriber(k.policy, fifo(256))
        self.human_sub = s.declare_subscriber(k.human_all, fifo(1024))
        self.control_sub = s.declare_subscriber(k.control_all, fifo(256))
        self.trans_sub = s.declare_subscriber(
            k.transitions_all, zenoh.handlers.RingChannel(TRANSITIONS_RING)
        )
        self.alive_sub = s.liveliness().declare_subscriber(k.alive_all, fifo(256), history=True)

    def _undeclare(self) -> None:
        undeclare_all(
            self,
            ("alive_sub", "trans_sub", "control_sub", "human_sub", "policy_sub", "stats_sub"),
        )

    def _caps(self):
        """What the problem declares (gpp.problems registry): the recorder never tells
        problems apart by name, so a new problem records as soon as it is registered."""
        from gpp.problems import capabilities

        return capabilities(self.problem.name)

    def _fetch_config(self, timeout: float = 1.0) -> bool:
        """Ask the learner for the run config and the newest table (False: no answer)."""
        for reply in self.session.get(self.keys.policy_latest, timeout=timeout):
            if reply.ok is None:
                continue
            try:
                msg = decode_snapshot(reply.ok.payload.to_bytes())
            except WireError as exc:
                print(f"recorder: bad reply from the learner: {exc}", file=sys.stderr)
                continue
            if msg.config is None:
                continue
            from gpp.train import make_problem

            self.config = msg.config
            self.problem = make_problem(msg.config["problem"], msg.config.get("overrides"))
            self._apply_snapshot(msg)
            return True
        return False

    # -- the loop -----------------------------------------------------------------------------
    def run(self, stop: StopFlag, *, exit_when_done: bool = True, linger_s: float = 1.0) -> dict:
        """Record until ``stop`` (or, with ``exit_when_done``, the learner's final stats)."""
        from fleet_wire.zsession import open_session

        rr.init(APP_ID, recording_id=f"gpp-{self.run_name}", spawn=False)
        self.session = open_session(self.conf, "recorder", retry_s=30.0, should_stop=lambda: stop)
        try:
            self._declare()
            while not stop and not self._fetch_config():
                stop.wait(0.2)
            self._viewer = start_sinks(self.sink, self._caps().world if self.problem else None)
            self._log_static()
            if not self.quiet:
                print(f"recorder: recording run {self.run_name}", flush=True)
            done_at: float | None = None
            while not stop:
                busy = self._poll()
                now = time.monotonic()
                if self.q is not None and now >= self.next_watch:
                    self._watch()
                    self.next_watch = time.monotonic() + WATCH_EVERY_S
                if self.q is not None and now >= self.next_test:
                    self._policy_test()
                    self.next_test = time.monotonic() + TEST_EVERY_S
                if exit_when_done and self.final_seen and done_at is None:
                    done_at = now
                    self._watch()  # the final policy, whatever the rate limit says
                    self._policy_test()
                if done_at is not None and now - done_at > linger_s:
                    break
                if not busy:
                    stop.wait(0.01)
            self._poll()  # what arrived while stopping
        finally:
            self._undeclare()
            self.session.close()
            _flush_and_close()
        return {
            "dropped_batches": self.dropped,
            "episodes": self.episode - self.start_episode,
            "rejected": dict(self.rejected),
            **self.counts,
        }

    def _poll(self) -> bool:
        busy = False
        for sub, handle in (
            (self.alive_sub, self._on_alive),
            (self.stats_sub, self._on_stats),
            (self.policy_sub, self._on_policy),
            (self.human_sub, self._on_human),
            (self.control_sub, self._on_control),
            (self.trans_sub, self._on_transitions),
        ):
            for _ in range(256):
                sample = sub.try_recv()
                if sample is None:
                    break
                busy = True
                try:
                    handle(sample)
                except WireError as exc:
                    self.rejected[exc.reason] = self.rejected.get(exc.reason, 0) + 1
                    total = sum(self.rejected.values())
                    if total <= 10 or total % 1000 == 0:  # say so, without flooding the log
                        print(
                            f"recorder: ignored {sample.key_expr}: {exc} ({total} so far)",
                            file=sys.stderr,
                        )
        return busy

    # -- time ---------------------------------------------------------------------------------
    def _time(self, **seqs: int) -> None:
        rr.reset_time()
        rr.set_time("wall", timestamp=time.time())
        for name, value in seqs.items():
            rr.set_time(name, sequence=int(value))

    def _log_static(self) -> None:
        rr.log("metrics/episode_length", rr.SeriesLines(names="episode length"), static=True)
        rr.log("metrics/return", rr.SeriesLines(names="return"), static=True)
        rr.log("metrics/td_error", rr.SeriesLines(names="mean |TD error|"), static=True)
        rr.log("fleet/transitions_per_s", rr.SeriesLines(names="transitions/s"), static=True)
        rr.log("fleet/version", rr.SeriesLines(names="policy version"), static=True)
        rr.log("test/gap_to_greedy", rr.SeriesLines(names="gap to greedy"), static=True)
        if self.problem is not None and self._caps().world == "plane":
            rw.log_bounds(self.problem)
        desc = json.dumps(
            {k: self.config.get(k) for k in ("problem", "overrides", "learner", "episodes")}
            if self.config
            else {},
            default=str,
        )
        rr.log("run", rr.TextDocument(f"run {self.run_name}: {desc}"), static=True)

    # -- handlers -----------------------------------------------------------------------------
    def _on_alive(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        who = key.split("/alive/", 1)[-1]
        joined = sample.kind == zenoh.SampleKind.PUT
        if joined == (who in self.members):
            return
        (self.members.add if joined else self.members.discard)(who)
        self._time(learner_step=self.version)
        rr.log(
            "events/fleet",
            rr.TextLog(
                f"{who} {'joined' if joined else 'left'} ({len(self.members)} live)",
                level="INFO" if joined else "WARN",
            ),
        )
        rr.log("fleet/members", rr.Scalars(float(len(self.members))))

    def _on_stats(self, sample: zenoh.Sample) -> None:
        st = decode_stats(sample.payload.to_bytes())
        self.counts["stats"] += 1
        role, ident = st.role, st.ident
        if role != "learner":
            self._time(learner_step=self.version)
            for name, v in st.values.items():
                if (
                    isinstance(v, int | float)
                    and not isinstance(v, bool)
                    and name not in ("seq", "t", "schema")
                ):
                    rr.log(f"stats/{role}/{ident}/{name}", rr.Scalars(float(v)))
            return
        self.last_stats = st
        self._time(learner_step=st["version"])
        for name in ("transitions_per_s", "version", "episodes", "worst_lag", "updates"):
            if isinstance(st.get(name), int | float):
                rr.log(f"fleet/{name}", rr.Scalars(float(st[name])))
        rr.log("fleet/live_actors", rr.Scalars(float(len(st.get("live_actors") or []))))
        # Only the numbers: the schema says 'rejected' is a map, not what is in it (a None
        # there raised TypeError out of the recorder's loop).
        counts = (st.get("rejected") or {}).values()
        total = sum(float(v) for v in counts if isinstance(v, int | float))
        rr.log("fleet/rejected", rr.Scalars(total))
        for aid, info in (st.get("actors") or {}).items():
            if isinstance(info, dict) and isinstance(info.get("lag"), int | float):
                rr.log(f"fleet/lag/actor{aid}", rr.Scalars(float(info["lag"])))
        gap = st.get("test_gap_to_greedy")
        if isinstance(gap, int | float):
            rr.log("test/gap_to_greedy", rr.Scalars(float(gap)))
        if st.get("done"):
            rr.log("events/fleet", rr.TextLog(f"learner finished: {st.get('reason', '')}"))
            self.final_seen = True

    def _apply_snapshot(self, msg) -> None:
        q = self.assembler.apply(msg)
        if q is not None:
            self.q, self.version = q, msg.version

    def _on_policy(self, sample: zenoh.Sample) -> None:
        shape = None if self.problem is None else (self.problem.n_states, self.problem.n_actions)
        msg = decode_snapshot(sample.payload.to_bytes(), shape)
        self.counts["snapshots"] += 1
        self._apply_snapshot(msg)
        if self.assembler.needs_resync:
            self._fetch_config(timeout=0.5)
        if msg.final:
            self.final_seen = self.final_seen or False  # the final stats decide

    def _on_human(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        # An observer has no bounds of its own: the learner decides what it accepts.
        S, A = (
            (self.problem.n_states, self.problem.n_actions)
            if self.problem is not None
            else (ACTOR_ID_LIMIT, ACTOR_ID_LIMIT)
        )
        msg = decode_human(
            key.rsplit("/", 1)[-1],
            sample.payload.to_bytes(),
            n_states=S,
            n_actions=A,
            value_bound=math.inf,
            potential_bound=math.inf,
        )
        self._log_operator(key, "human", msg)
        if isinstance(msg, Feedback | PairFeedback):
            rr.log("human/value", rr.Scalars(float(msg.value)))

    def _on_control(self, sample: zenoh.Sample) -> None:
        msg = decode_control(sample.payload.to_bytes(), str(sample.key_expr))
        self._log_operator(str(sample.key_expr), "control", msg)

    def _log_operator(self, key: str, kind: str, msg: Any) -> None:
        self.counts[kind] += 1
        self._time(learner_step=self.version)
        short = key.split(f"/{kind}/", 1)[-1]
        rr.log(f"events/{kind}", rr.TextLog(f"{short}: {_describe(msg)}"[:500]))

    def _on_transitions(self, sample: zenoh.Sample) -> None:
        if self.problem is None:
            return
        msg = decode_transitions(
            sample.payload.to_bytes(), self.problem.n_states, self.problem.n_actions
        )
        self.counts["batches"] += 1
        tag = (msg.actor, msg.epoch)
        last = self.last_seq.get(tag)
        if last is not None and msg.seq > last + 1:
            self.dropped += msg.seq - last - 1  # the ring channel overflowed
        self.last_seq[tag] = max(msg.seq, last if last is not None else -1)
        if msg.episodes:
            idx = np.arange(self.episode, self.episode + msg.episodes)
            self.episode += msg.episodes
            rr.reset_time()
            # Also on wall time (the viewer's default timeline, so every view shows at
            # once) and on the snapshot version the actor acted on.
            cols = [
                rr.TimeColumn("episode", sequence=idx),
                rr.TimeColumn("wall", timestamp=np.full(len(idx), time.time())),
                rr.TimeColumn("learner_step", sequence=np.full(len(idx), msg.version)),
            ]
            rr.send_columns(
                "metrics/episode_length",
                indexes=cols,
                columns=rr.Scalars.columns(scalars=msg.lengths.astype(np.float64)),
            )
            rr.send_columns(
                "metrics/return",
                indexes=cols,
                columns=rr.Scalars.columns(scalars=msg.returns.astype(np.float64)),
            )
        if self.q is not None and len(msg.batch):
            b = msg.batch
            gamma = float((self.config or {}).get("gamma", 0.99))
            boot = np.where(b.terminated, 0.0, self.q[b.s2].max(axis=1))
            td = b.r + gamma ** b.k.astype(np.float64) * boot - self.q[b.s, b.a]
            self._time(learner_step=self.version)
            rr.log("metrics/td_error", rr.Scalars(float(np.abs(td).mean())))
            if self.dropped:
                rr.log("recorder/dropped_batches", rr.Scalars(float(self.dropped)))

    # -- watched episodes and policy tests ----------------------------------------------------
    def _watch(self) -> None:
        """Replay one seeded episode with the newest greedy policy, decision by decision."""
        from gpp import evaluation as ev

        p, q = self.problem, self.q
        if p is None or q is None:
            return
        policy = ev.table_policy(q)
        rng = np.random.default_rng([WATCH_SEED, 1])
        state = p.reset(np.random.default_rng([WATCH_SEED, 0]), 1)
        self.watched += 1
        self._time(learner_step=self.version)
        rr.log(
            "events/fleet",
            rr.TextLog(
                f"watching episode {self.watched} (policy version {self.version})", level="DEBUG"
            ),
        )
        world = self._caps().world
        if world == "grid":
            rw.log_maze(p, q)
        trail = rw.PathTrail()
        for _ in range(WATCH_MAX_DECISIONS):
            self._time(episode_step=self.watch_step, learner_step=self.version)
            self.watch_step += 1
            if world == "grid":
                rr.log(
                    "maze/agent",
                    rr.Points2D(state["pos"][:, ::-1] + 0.5, radii=0.3, colors=rw.AGENT_COLOURS[0]),
                )
            elif world == "plane":
                rw.log_world(p, state, 0, trail=trail)
                if hasattr(p, "cost_matrix"):  # a plane world without a joint J
                    rw.log_cost_matrix(p, state, 0)
            if p.done(state)[0] or state["t"][0] >= p.t_max:
                break
            budget = np.maximum(p.t_max - state["t"], 0)
            p.decide(state, policy(p, state, p.observe(state)), rng, budget=budget)
        self._time(learner_step=self.version)
        rr.log("watch/length", rr.Scalars(float(state["t"][0])))

    def _policy_test(self) -> None:
        """Mean episode length of the newest greedy policy vs greedy (and optimal where the
        problem has exact value iteration)."""
        from gpp import evaluation as ev

        p, q = self.problem, self.q
        if p is None or q is None:
            return
        cfg = self.config or {}
        n = int(min(cfg.get("test_episodes", 50) or 50, 50))
        start = ev.start_states(p, n, int(cfg.get("test_seed", 12345) or 12345))
        tests = [
            ev.run_policy(p, ev.table_policy(q), start, name="learned"),
            ev.run_policy(p, ev.greedy_policy, start, name="greedy"),
        ]
        if self._caps().value_iteration:
            if self._optimal_q is None:  # the model does not change during a run
                vi = p.value_iteration()  # maze: a result with .Q; chain: Q itself
                self._optimal_q = np.asarray(getattr(vi, "Q", vi))
            tests.append(ev.run_policy(p, ev.table_policy(self._optimal_q), start, name="optimal"))
        means = [t.summary("length")["mean"] for t in tests]
        self._time(learner_step=self.version)
        rr.log("test/lengths", rr.BarChart(np.nan_to_num(np.array(means), nan=0.0)))
        rr.log(
            "events/fleet",
            rr.TextLog(
                "policy test: "
                + ", ".join(f"{t.policy} {m:.3f}" for t, m in zip(tests, means, strict=True)),
                level="DEBUG",
            ),
        )
