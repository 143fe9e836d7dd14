"""``gpp run`` as real OS processes: scripted commands at w = 0, 0.5, 1, a live Zenoh
command through a router, and bad input.

The expected decisions are computed here, independently of operator_console.autonomy: the
documented rule as a plain loop over options, on the checkpoint's Q, along the same seeded
episodes. Every process has a deadline and is stopped by its pid.
"""

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gpp import evaluation as ev
from gpp.train import load_checkpoint, make_config, make_problem, save_checkpoint, train

ROOT = Path(__file__).resolve().parents[1]
GPP = [sys.executable, "-m", "gpp.cli"]
SEED = 0
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    cfg = make_config(
        {"problem": "vrp", "overrides": {"n": 2, "m": 2}, "episodes": 3000, "seed": 0}
    )
    return save_checkpoint(tmp_path_factory.mktemp("ck") / "vrp22.npz", train(cfg))


def policy(path: Path):
    r = load_checkpoint(path)
    return make_problem(r.config.problem, r.config.overrides), np.asarray(r.snapshot.q)


# -- the rule, as a plain loop -----------------------------------------------------------------
def rule(problem, q_row, valid, heuristic, cmds, w):
    """Option chosen by the documented rule; cmds are (agent, task or None)."""
    opts = [o for o in range(problem.n_actions) if valid[o]]
    if not any(q_row != 0):
        qn = {o: 1.0 if o == heuristic else 0.0 for o in opts}
    else:
        lo, hi = min(q_row[o] for o in opts), max(q_row[o] for o in opts)
        qn = {o: 1.0 if hi == lo else (q_row[o] - lo) / (hi - lo) for o in opts}
    alloc = problem.options.decode(np.arange(problem.n_actions))

    def pref(o):
        return sum(int(alloc[o, a] == (0 if t is None else t + 1)) for a, t in cmds)

    key = {o: (qn[o] + w * pref(o), pref(o) if w > 0 else 0, qn[o], -o) for o in opts}
    return max(opts, key=key.get), qn, pref


def loss(problem, q_row, valid, heuristic, cmd):
    """Normalised value loss of obeying one command (inf if it cannot be obeyed)."""
    learned, qn, _ = rule(problem, q_row, valid, heuristic, [], 0.0)
    alloc = problem.options.decode(np.arange(problem.n_actions))
    want = 0 if cmd[1] is None else cmd[1] + 1
    ok = [qn[o] for o in qn if alloc[o, cmd[0]] == want]
    return qn[learned] - max(ok) if ok else np.inf


def reference(problem, q, episodes, w, script):
    """Choices per decision of the documented loop; script: {(episode, step): [(a, t, n)]}."""
    start = ev.start_states(problem, episodes, SEED)
    out = []
    for e in range(episodes):
        state = start.take(np.array([e]))
        rng = np.random.default_rng([SEED, 1, e])
        active: dict[int, list] = {}  # agent -> [task, decisions left or None]
        step = 0
        while not problem.done(state)[0] and state["t"][0] < problem.t_max:
            for a, t, n in script.get((e, step), []):
                active[a] = [t, n]
            for a in [a for a, (t, _) in active.items() if t is not None and state["done"][0, t]]:
                del active[a]
            s = int(problem.observe(state)[0])
            valid = problem.valid_actions(np.array([s]))[0]
            h = int(problem.greedy(state)[0])
            cmds = [(a, t) for a, (t, _) in sorted(active.items())]
            choice, _, _ = rule(problem, q[s], valid, h, cmds, w)
            out.append({"episode": e, "step": step, "s": s, "choice": choice, "cmds": cmds})
            problem.decide(state, np.array([choice]), rng)
            for a in list(active):
                if active[a][1] is not None:
                    active[a][1] -= 1
                    if active[a][1] <= 0:
                        del active[a]
            step += 1
    return out


def learned_policy(problem, q, episodes):
    """The pure learned policy (gpp.evaluation.table_policy) on the same episodes."""
    start = ev.start_states(problem, episodes, SEED)
    pol = ev.table_policy(q)
    out = []
    for e in range(episodes):
        state = start.take(np.array([e]))
        rng = np.random.default_rng([SEED, 1, e])
        while not problem.done(state)[0] and state["t"][0] < problem.t_max:
            a = int(pol(problem, state, problem.observe(state))[0])
            out.append(a)
            problem.decide(state, np.array([a]), rng)
    return out


def pick_commands(problem, q, episodes):
    """A cheap command (0.05 < loss < 0.4: obeyed at w = 0.5) and a dear one (loss > 0.6:
    overruled at w = 0.5), each at the first decision of its own episode."""
    start = ev.start_states(problem, episodes, SEED)
    cheap, dear = [], []
    for e in range(episodes):
        state = start.take(np.array([e]))
        s = int(problem.observe(state)[0])
        valid = problem.valid_actions(np.array([s]))[0]
        h = int(problem.greedy(state)[0])
        for a in range(problem.n_agents):
            for t in [None, *range(problem.n_tasks)]:
                x = loss(problem, q[s], valid, h, (a, t))
                if 0.05 < x < 0.4:
                    cheap.append((e, a, t))
                elif 0.6 < x < np.inf:
                    dear.append((e, a, t))
    for c in cheap:
        for d in dear:
            if c[0] != d[0]:
                return c, d
    pytest.fail(f"no cheap/dear command pair in the first {episodes} episodes")


def read_log(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        os.kill(p.pid, signal.SIGTERM)
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.kill(p.pid, signal.SIGKILL)
            p.wait()


# -- the must-show -------------------------------------------------------------------------------
def test_same_commands_at_w_0_half_1(checkpoint, tmp_path):
    problem, q = policy(checkpoint)
    episodes = 10  # the start states depend on the number of episodes: fix it first
    cheap, dear = pick_commands(problem, q, episodes)
    other = min({*range(episodes)} - {cheap[0], dear[0]})
    persistent = (other, 0, 1)  # agent 0 -> task 1 until it is done
    lines = [f"{e}:0 {a} {'none' if t is None else t} 1" for e, a, t in (cheap, dear)]
    lines.append(f"{persistent[0]}:0 {persistent[1]} {persistent[2]}")
    (tmp_path / "cmds.txt").write_text("\n".join(lines) + "\n")
    script = {
        (cheap[0], 0): [(cheap[1], cheap[2], 1)],
        (dear[0], 0): [(dear[1], dear[2], 1)],
        (persistent[0], 0): [(persistent[1], persistent[2], None)],
    }
    procs = {}
    try:
        for w in ("0", "0.5", "1"):
            out = open(tmp_path / f"w{w}.out", "w")
            procs[w] = subprocess.Popen(
                [*GPP, "run", "--checkpoint", str(checkpoint), "--offline", "--pace", "0",
                 "--seed", str(SEED), "--episodes", str(episodes), "--w", w,
                 "--commands", str(tmp_path / "cmds.txt"),
                 "--json-log", str(tmp_path / f"w{w}.jsonl"),
                 *(["--rrd", str(tmp_path / "w1.rrd")] if w == "1" else [])],
                stdout=out, stderr=subprocess.STDOUT, env=ENV,
            )  # fmt: skip
        for w, p in procs.items():
            assert p.wait(timeout=60) == 0, (tmp_path / f"w{w}.out").read_text()[-2000:]
    finally:
        for p in procs.values():
            stop(p)

    decisions = {}
    for w in ("0", "0.5", "1"):
        log = [r for r in read_log(tmp_path / f"w{w}.jsonl") if r["kind"] == "decision"]
        decisions[w] = log
        expected = reference(problem, q, episodes, float(w), script)
        assert [(r["episode"], r["step"], r["s"], r["choice"]) for r in log] == [
            (x["episode"], x["step"], x["s"], x["choice"]) for x in expected
        ], f"w = {w}"

    def at(w, e):  # the first decision of episode e
        return next(r for r in decisions[w] if r["episode"] == e and r["step"] == 0)

    # w = 0: exactly the learned policy, commands or not.
    assert [r["choice"] for r in decisions["0"]] == learned_policy(problem, q, episodes)
    assert all(r["choice"] == r["learned"] for r in decisions["0"])
    # w = 1: every active command's allocation is executed.
    commanded = [r for r in decisions["1"] if r["commands"]]
    assert len(commanded) >= 3
    for r in commanded:
        for c in r["commands"]:
            want = -1 if c["task"] is None else c["task"]
            assert r["alloc"][c["agent"]] == want, r
        assert r["obeyed"]
    # w = 0.5: in between: the cheap command is obeyed (against the learned choice), the
    # dear one is overruled.
    c, d = at("0.5", cheap[0]), at("0.5", dear[0])
    assert c["obeyed"] and c["choice"] != c["learned"] and 0 < c["loss"] < 0.5
    assert not d["obeyed"] and d["choice"] == d["learned"] and d["loss"] > 0.5
    assert at("1", dear[0])["obeyed"] and not at("0", cheap[0])["obeyed"]

    # The w = 1 run's Rerun recording has the world, J and one w/obeyed value per decision.
    from rerun.chunk import RrdReader

    rows: dict[str, int] = {}
    for chunk in RrdReader(tmp_path / "w1.rrd").stream().to_chunks():
        rows[str(chunk.entity_path)] = rows.get(str(chunk.entity_path), 0) + len(
            chunk.to_record_batch()
        )
    assert {"/world/agents", "/world/tasks", "/cost/J", "/autonomy/score"} <= set(rows)
    assert rows["/autonomy/w"] == rows["/autonomy/obeyed"] == len(decisions["1"])


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(pred, timeout: float, what: str, poll=None):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if poll is not None:
            poll()
        if pred():
            return
        time.sleep(0.1)
    pytest.fail(f"timed out waiting for {what}")


def test_zenoh_command_reaches_a_running_gpp_run(checkpoint, tmp_path):
    import zenoh

    from fleet_wire.protocol import Autonomy, Keys, Stop, encode_control
    from operator_console.autonomy import Command, to_wire

    port, run = free_port(), "live"
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    router = zenoh.open(conf)
    keys = Keys(run)
    token = router.liveliness().declare_token(keys.alive("learner", 0))  # a learner is up
    fb_sub = router.declare_subscriber(f"{keys.prefix}/human/pair_feedback")
    log_path, out_path = tmp_path / "live.jsonl", tmp_path / "live.out"
    out = open(out_path, "w")
    p = subprocess.Popen(
        [*GPP, "run", "--checkpoint", str(checkpoint), "--run", run, "--w", "1",
         "--episodes", "200", "--pace", "0.01", "--json-log", str(log_path),
         "--connect", f"tcp/127.0.0.1:{port}"],
        stdout=out, stderr=subprocess.STDOUT, env=ENV,
    )  # fmt: skip
    try:
        wait_for(lambda: "listening on" in out_path.read_text(), 20, "gpp run to listen")
        seq = iter(range(1000))

        def send():
            router.put(
                keys.control("command"),
                encode_control(to_wire(Command(0, None, decisions=1), next(seq), "test")),
            )

        def received():
            return log_path.exists() and '"source": "zenoh:test"' in log_path.read_text()

        wait_for(received, 15, "the command to arrive", poll=send)
        router.put(keys.control("autonomy"), encode_control(Autonomy(1, "test", w=0.25)))
        wait_for(lambda: "autonomy w = 0.25" in out_path.read_text(), 10, "w to change")
        router.put(keys.control("stop"), encode_control(Stop(2, "test")))
        assert p.wait(timeout=15) == 0, out_path.read_text()[-2000:]
        log = read_log(log_path)
        mine = [
            r
            for r in log
            if r["kind"] == "decision" and any(c["source"] == "zenoh:test" for c in r["commands"])
        ]
        assert mine and mine[0]["w"] == 1.0 and mine[0]["obeyed"]
        assert mine[0]["alloc"][0] == -1  # agent 0 left unallocated, as commanded
        assert "stopped operator" in out_path.read_text()
        # Each command became human reward for the commanded (s, o).
        fbs = []
        while (sample := fb_sub.try_recv()) is not None:
            import msgpack

            fbs.append(msgpack.unpackb(sample.payload.to_bytes()))
        assert fbs, "no feedback published"
        first = next(r for r in mine)
        assert any(
            f["kind"] == "pair_feedback"
            and f["value"] == 1.0
            and f["s"] == first["s"]
            and f["a"] == first["commanded"]
            for f in fbs
        ), fbs
    finally:
        stop(p)
        out.close()
        fb_sub.undeclare()
        token.undeclare()
        router.close()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--w", "1.5"], "'w' = 1.5 is out of range"),
        (["--checkpoint-missing"], "cannot be read: no such file"),
        (["--garbage"], "cannot be read"),
        (["--commands-bad-agent"], "agent 5 is unknown"),
        (["--commands-bad-task"], "task 7 is unknown"),
    ],
)
def test_bad_input_one_line_exit_2(checkpoint, tmp_path, args, message):
    ck = str(checkpoint)
    extra = args
    if args == ["--checkpoint-missing"]:
        ck, extra = str(tmp_path / "nope.npz"), []
    elif args == ["--garbage"]:
        (tmp_path / "junk.npz").write_bytes(b"not a checkpoint")
        ck, extra = str(tmp_path / "junk.npz"), []
    elif args[0].startswith("--commands-bad"):
        line = "0 5 1\n" if "agent" in args[0] else "0 0 7\n"
        (tmp_path / "c.txt").write_text(line)
        extra = ["--commands", str(tmp_path / "c.txt")]
    r = subprocess.run(
        [*GPP, "run", "--checkpoint", ck, "--offline", "--pace", "0", *extra],
        capture_output=True, text=True, env=ENV, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gpp: error:") and message in lines[0], lines
