"""A fleet that reaches its episode budget ends by itself, quietly (issue 11).

Real processes on 127.0.0.1: the documented maze command of docs/rerun.md at a small
budget. With batch 32 the actors outrun the learner, so its transitions channel is full
when the budget is reached; the learner used to stop reading it and then hang for good
in the subscriber's undeclare (Zenoh's delivery thread blocked on the full channel).
"""

import time

from procs import free_port

# docs/rerun.md's maze fleet, at a budget the learner reaches in a few seconds here.
MAZE = ["maze", "--learner", "q_lambda", "--policy", "egreedy", "--greedy-prob", "0.5"]
MAZE += ["--alpha", "0.5", "--batch", "32"]
# A healthy run of this measured 3-9 s here (2 cores shared with other work); the hang
# never ends.
BOUND_S = 60


def test_maze_fleet_at_its_budget_exits_by_itself_without_alarms(procs, tmp_path):
    port = free_port()
    t0 = time.monotonic()
    up = procs.start(
        "up",
        "up", *MAZE, "--episodes", "1000", "--port", str(port), "--run", "quiet",
        "--checkpoint-dir", str(tmp_path / "ck"), "--no-record", "--no-progress",
    )  # fmt: skip
    assert procs.wait(up, BOUND_S) == 0, procs.log("up")[-3000:]
    log = procs.log("up")
    wall = time.monotonic() - t0
    assert "gpp up: learner finished" in log and "did not stop" not in log, log[-3000:]
    assert "episodes done" in log  # the learner's own end line: it exited, not killed
    # Normal end, normal start: no alarm, no retry noise.
    assert "unacknowledged" not in log, log[-3000:]
    assert "retrying" not in log and "cannot reach" not in log, log[:3000]
    print(f"maze fleet, 1000 episodes, batch 32: {wall:.1f} s")


def test_undeclare_draining_returns_while_a_publisher_fills_the_channel():
    """The engine-level cause, on two real sessions: an advanced subscriber whose FIFO
    channel is full while a BLOCK publisher keeps sending. Undeclaring its miss listener
    and then it returns with ``undeclare_draining`` (a plain ``undeclare`` of the miss
    listener waits for Zenoh's blocked delivery thread for good)."""
    import json
    import threading

    import zenoh

    from fleet_wire.zsession import advanced_publisher, advanced_subscriber, undeclare_draining

    port = free_port()

    def conf(mode: str, where: str) -> zenoh.Config:
        c = zenoh.Config()
        c.insert_json5("mode", json.dumps(mode))
        c.insert_json5(f"{where}/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        c.insert_json5("scouting/multicast/enabled", "false")
        return c

    router = zenoh.open(conf("router", "listen"))
    client = zenoh.open(conf("client", "connect"))
    stop, sent = threading.Event(), [0]
    pub = advanced_publisher(client, "t/full/1")
    depth = 4
    holder = type("Holder", (), {})()
    holder.sub = advanced_subscriber(router, "t/full/*", zenoh.handlers.FifoChannel(depth))
    holder.miss = holder.sub.sample_miss_listener(zenoh.handlers.FifoChannel(depth))

    def flood():
        while not stop.is_set():
            pub.put(b"x" * 64)
            sent[0] += 1

    flooder = threading.Thread(target=flood, daemon=True)
    flooder.start()
    try:
        deadline = time.monotonic() + 10
        while sent[0] <= depth and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.2)  # the channel is full and the publisher keeps pushing
        assert sent[0] > depth
        done = threading.Event()
        closer = threading.Thread(
            target=lambda: (undeclare_draining(holder, ("miss", "sub"), "sub"), done.set()),
            daemon=True,
        )
        closer.start()
        assert done.wait(10), "undeclare_draining did not return"
    finally:
        stop.set()
        flooder.join(5)
        pub.undeclare()
        client.close()
        router.close()
