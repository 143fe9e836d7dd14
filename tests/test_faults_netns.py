"""A link cut between two hosts, with real processes in Linux network namespaces.

The test makes two namespaces joined by a veth pair with private addresses that exist only
inside them, runs the learner (with its embedded router, listening on its namespace's
address) in one and two actors in the other (`ip netns exec`), sets the link down for
10 s while the actors run, then up again. Then: every batch the learner took was applied
exactly once (contiguous per actor, no gaps, nothing written off), and learning still
reaches the greedy baseline. Needs root and iproute2 (scripts/install-test-deps.sh);
skipped otherwise. The namespaces are removed in a finally block.
"""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from faults import VRP22, read_json, until  # noqa: E402
from procs import GPP, ROOT  # noqa: E402

from gpp.train import checkpoint_episodes  # noqa: E402

RUN = "netns"
EPISODES = 100_000_000  # never reached: the test stops the learner once it has caught up
AFTER_CUT = 100_000  # episodes learned after the link is back before the learner is stopped
CUT_S = 10.0
REPAIR_S = 30.0  # after the link is back, before the learner is stopped


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=20)


def netns_unavailable() -> str | None:
    if os.geteuid() != 0:
        return "needs root (ip netns add)"
    if shutil.which("ip") is None:
        return "needs iproute2's `ip` (sh scripts/install-test-deps.sh)"
    return None


def start_in(procs, ns: str, name: str, *args: str) -> subprocess.Popen:
    """A `gpp` subcommand inside namespace ``ns`` (its pid is the Python process's:
    `ip netns exec` execs it), registered with ``procs`` so that it is stopped by pid."""
    out = open(procs.tmp / f"{name}.log", "w")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen(
        ["ip", "netns", "exec", ns, *GPP, *args], stdout=out, stderr=subprocess.STDOUT, env=env
    )
    p.name, p.logfile = name, out
    procs.procs.append(p)
    return p


@pytest.mark.skipif(netns_unavailable() is not None, reason=str(netns_unavailable()))
def test_a_10_s_link_cut_between_namespaces_loses_and_doubles_nothing(procs, tmp_path):
    t0 = time.monotonic()
    tag = f"{os.getpid() % 100000}"
    ns_l, ns_a = f"gppL{tag}", f"gppA{tag}"
    v_l, v_a = f"vl{tag}", f"va{tag}"
    net = f"10.{200 + os.getpid() % 50}.{os.getpid() % 250}"
    addr_l = f"{net}.1"
    made = []
    try:
        for ns in (ns_l, ns_a):
            ip("netns", "add", ns)
            made.append(ns)
        ip("link", "add", v_l, "netns", ns_l, "type", "veth", "peer", "name", v_a, "netns", ns_a)
        for ns, dev, addr in ((ns_l, v_l, addr_l), (ns_a, v_a, f"{net}.2")):
            ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            ip("-n", ns, "link", "set", dev, "up")
            ip("-n", ns, "link", "set", "lo", "up")
        endpoint = f"tcp/{addr_l}:7447"
        learner = start_in(
            procs,
            ns_l,
            "learner",
            "learner",
            "--run",
            RUN,
            "--listen",
            endpoint,
            "--insecure",  # the namespace's own address; nothing outside can reach it
            "--checkpoint-dir",
            str(tmp_path / "ck"),
            "--checkpoint-s",
            "1",
            "--summary",
            str(tmp_path / "learner.json"),
            "--episodes",
            str(EPISODES),
            "--batch",
            "64",
            # The test stops the learner itself and then asks whether it learned: its final
            # policy test must not be cut at the default 2 s after the SIGTERM (it was once,
            # in a loaded CI run, leaving no rows). Nothing here kills a learner after 10 s
            # the way the launcher does.
            "--stop-test-s",
            "60",
            "--quiet",
            *VRP22,
        )
        actors = [
            start_in(
                procs,
                ns_a,
                f"actor{i}",
                "actor",
                "--run",
                RUN,
                "--id",
                str(i),
                "--connect",
                endpoint,
                "--wait-s",
                "60",
                "--cache",  # tiny Zenoh cache: the actors' own re-send has to do the work
                "16",
                "--summary",
                str(tmp_path / f"actor{i}.json"),
            )
            for i in range(2)
        ]
        ck = tmp_path / "ck" / "checkpoint.npz"
        until(
            lambda: (checkpoint_episodes(ck) or 0) > 20_000,
            90,
            "learning across the link",
            log=lambda: procs.log("learner") + procs.log("actor0"),
        )
        ip("-n", ns_a, "link", "set", v_a, "down")
        cut_at = checkpoint_episodes(ck)
        time.sleep(CUT_S)
        ip("-n", ns_a, "link", "set", v_a, "up")
        up_at = time.monotonic()
        assert learner.poll() is None and all(a.poll() is None for a in actors)
        # Stopped by the test, not by an episode budget: a budget reached while the re-sent
        # batches were still on their way left them unapplied below later ones (gaps), on
        # an idle machine. Re-sends go out at reconnection, long before this.
        # ... and time for the refills: an actor that never saw the learner go repairs the
        # hole 512 batches per refill, one refill 2 s after its ack stops moving.
        until(
            lambda: (
                (checkpoint_episodes(ck) or 0) > cut_at + AFTER_CUT
                and time.monotonic() - up_at > REPAIR_S
            ),
            120,
            "learning after the link is back",
            log=lambda: procs.log("learner") + procs.log("actor0"),
        )
        os.kill(learner.pid, signal.SIGTERM)
        for p in [learner, *actors]:
            assert procs.wait(p, 150) == 0, procs.log(p.name)[-3000:]
    finally:
        for p in procs.procs:
            if p.poll() is None:
                os.kill(p.pid, signal.SIGTERM)
        for ns in made:
            ip("netns", "del", ns, check=False)
    got = read_json(tmp_path / "learner.json")
    sent = [read_json(tmp_path / f"actor{i}.json") for i in range(2)]
    for s in sent:
        mine = got["actors"][str(s["actor"])]
        # Every seq up to the last acknowledged one applied once (0 gaps: contiguous from
        # seq 0); never more than were sent. The learner may have applied a few past the
        # last ack the actor heard (its final acks race the end); the rest came after the
        # learner stopped.
        assert s["acked"] + 1 <= mine["batches"] <= s["sent_batches"], (mine, s)
        # Nothing written off: whatever an actor's full re-send buffer dropped (on an idle
        # machine its 128 MB fill within the 10 s cut) had been applied already.
        assert mine["gaps"] == 0 and mine["sender_dropped"] == 0, (mine, s["dropped_unacked"])
    assert got["gaps"] == 0 and got["episodes"] > cut_at + AFTER_CUT
    learned = next(r for r in got["policy_test"] if r["policy"] == "learned")
    assert learned["gap_to_greedy"] <= 0.0, got["policy_test"]
    logs = "".join(procs.log(f"actor{i}") for i in range(2))
    print(
        f"\nlink down {CUT_S:g} s at {cut_at:,} episodes: applied "
        f"{[got['actors'][str(s['actor'])]['batches'] for s in sent]} (acked + 1: "
        f"{[s['acked'] + 1 for s in sent]}), "
        f"sent {[s['sent_batches'] for s in sent]}, re-sent {[s['resent'] for s in sent]}, "
        f"dropped from full re-send buffers {[s['dropped_unacked'] for s in sent]}, "
        f"duplicates {got['duplicates']}, gaps {got['gaps']}, zenoh_missed "
        f"{got['zenoh_missed']}, learner seen leaving: {'learner left' in logs}; learned vs "
        f"greedy {100 * learned['gap_to_greedy']:+.1f}%; {time.monotonic() - t0:.0f} s"
    )
