"""``gpp console``: the operator console (interactive UI, or one scriptable subcommand).

Bad input (a non-finite or out-of-bound reward, w outside [0, 1], an unknown actor, a
console without a router or learner) is one line on stderr and exit code 2; nothing is
sent.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from gpp import runs
from operator_console.commands import SAFE_NOTE, ConsoleError


def _common(p: argparse.ArgumentParser) -> None:
    from fleet_wire.zsession import add_zenoh_args

    p.add_argument(
        "--run", default=None, help="run name (default: runs/latest and its port, else fleet)"
    )
    p.add_argument("--bound", type=float, default=None, help="largest |reward| to send")
    p.add_argument("--no-wait", action="store_true", help="do not wait for the learner's ack")
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the ack")
    add_zenoh_args(p, role="console")


def _client(args: argparse.Namespace):
    from fleet_wire.protocol import check_run
    from fleet_wire.zsession import zenoh_config
    from operator_console.client import ConsoleClient

    runs.resolve_client(args)
    check_run(args.run)
    client = ConsoleClient(
        zenoh_config(args, role="console"),
        args.run,
        value_bound=args.bound,
        ack_timeout=args.timeout,
    )
    return client


def _report(rec: dict, note: str | None = None) -> int:
    if rec.get("refused"):
        print(f"console: {rec['kind']} #{rec['seq']} refused by the learner: {rec['refused']}",
              file=sys.stderr)  # fmt: skip
        return 1
    acked = "acknowledged by the learner" if rec["acked"] else "sent (no acknowledgement yet)"
    if rec["acked"] is None:
        acked = "sent"
    print(f"console: {rec['kind']} #{rec['seq']} {acked}" + (f"; {note}" if note else ""))
    return 0


def cmd_console(args: argparse.Namespace) -> int:
    action = getattr(args, "console_action", None)
    if action is None:
        from operator_console.tui import run_tui

        return run_tui(_client(args), watch=args.watch)
    client = _client(args)
    try:
        # status is the learner's figures: worth the ack timeout (a loaded learner's first
        # stats wait for its first policy test); other actions need them only for acks.
        _learner_stats(client, args.timeout if action == "status" else 1.0)
        wait = not args.no_wait
        rc = 0
        if action == "reward":
            rec = client.reward(
                args.actor,
                args.value,
                args.window,
                seconds=args.seconds,
                decay=args.decay,
                wait=wait,
            )
            rc = _report(rec, SAFE_NOTE["feedback"])
        elif action == "advise":
            near = tuple(args.near) if args.near else None
            rec = client.advise(
                states=args.states,
                values=args.values,
                near=near,
                frobenius=args.frobenius,
                scale=args.scale,
                clear=args.clear,
                wait=wait,
            )
            rc = _report(rec, SAFE_NOTE["potential"])
        elif action == "autonomy":
            rc = _report(client.autonomy(args.w, wait=wait))
        elif action in ("pause", "resume", "stop"):
            rc = _report(getattr(client, action)(wait=wait))
        elif action == "explore":
            rc = _report(client.explore(args.greedy_prob, args.eta, wait=wait))
        elif action == "test":
            from operator_console.client import TEST_WAIT_S

            rec = client.policy_test(wait=True)
            rc = _report(rec)
            if rc == 0 and rec["acked"] and rec.get("result") is None:
                print(f"console: no policy test result within {TEST_WAIT_S:g} s of the "
                      "acknowledgement", file=sys.stderr)  # fmt: skip
                rc = 1
            elif rc == 0 and rec["acked"]:
                print(json.dumps(rec["result"]))
        elif action == "status":
            print(json.dumps(client.status(), indent=None if args.json else 2, default=str))
        elif action == "script":
            return _script(client, args)
        return rc
    finally:
        client.close()


def _learner_stats(client, timeout: float) -> None:
    """Wait briefly for the learner's first stats (they carry its bound and acks)."""
    deadline = time.monotonic() + timeout
    while not client.learner and time.monotonic() < deadline:
        time.sleep(0.02)


def _script(client, args: argparse.Namespace) -> int:
    from operator_console import scripted

    if args.simulated:
        human = scripted.SimulatedHuman(client, args.actor)
        sent = human.run(args.period, args.duration)
        print(f"console: simulated human sent {sent} rewards")
        return 0
    if not args.file:
        raise ConsoleError("script needs a FILE or --simulated")
    failed = scripted.replay(client, scripted.load_events(args.file))
    return 2 if failed else 0


def register(sub) -> None:
    p = sub.add_parser("console", help="operator console: human reward, autonomy, fleet control")
    _common(p)
    p.add_argument("--watch", type=int, default=None, help="actor to watch first (TUI)")
    p.set_defaults(func=cmd_console, console_action=None)
    cs = p.add_subparsers(dest="console_action", metavar="ACTION")

    def action(name: str, help_: str) -> argparse.ArgumentParser:
        a = cs.add_parser(name, help=help_)
        _common(a)
        # The common flags work before the action too (`gpp console --run X --connect Y
        # status`): without this the action's own defaults replaced them, and the console
        # talked to the default fleet, so `stop` could stop the wrong one.
        for opt in a._actions:
            if opt.option_strings and opt.dest != "help":
                opt.default = argparse.SUPPRESS
        return a

    a = action("reward", "credit VALUE to an actor's recent decisions (NOT policy-invariant)")
    a.add_argument("--actor", type=int, required=True, help="actor id (see `gpp console status`)")
    a.add_argument("value", help="reward value (finite, within the learner's bound)")
    a.add_argument("--window", type=int, default=1, help="credit window in decisions")
    a.add_argument("--seconds", type=float, default=None, help="... limited to the last S s")
    a.add_argument("--decay", type=float, default=1.0, help="weight decay**i for the i-th newest")
    a = action("advise", "potential advice over abstract states (policy-invariant)")
    a.add_argument("--states", type=int, nargs="+", default=None, help="state ids")
    a.add_argument("--values", type=float, nargs="+", default=None, help="Phi of those states")
    a.add_argument("--near", type=int, nargs=2, metavar=("AGENT", "TASK"), default=None)
    a.add_argument("--frobenius", action="store_true", help="Phi = -scale ||J(s)||_F (Eq. 5.4)")
    a.add_argument("--scale", type=float, default=1.0, help="scale of a named feature")
    a.add_argument("--clear", action="store_true", help="remove the advice")
    a = action("autonomy", "set the human weight w in [0, 1] (Eq. 5.3)")
    a.add_argument("w", help="0 = autonomous, 1 = manual")
    action("pause", "pause the actors (they flush and idle)")
    action("resume", "resume the actors")
    action("stop", "stop the run (learner and actors)")
    a = action("explore", "change the actors' behaviour policy")
    a.add_argument("--greedy-prob", default=None, help="greedy probability (thesis epsilon)")
    a.add_argument("--eta", default=None, help="pi3 seeding weight eta")
    action("test", "run a policy test now (learned vs greedy)")
    a = action("status", "print the run's status")
    a.add_argument("--json", action="store_true", help="one line of JSON")
    a = action("script", "replay a file of timed commands, or run the simulated human")
    a.add_argument("file", nargs="?", default=None, help="JSON lines or TOML events")
    a.add_argument("--simulated", action="store_true", help="the simulated human (Eq. 5.4-5.6)")
    a.add_argument("--actor", type=int, default=0, help="actor the simulated human watches")
    a.add_argument("--period", type=float, default=0.5, help="seconds between its rewards")
    a.add_argument("--duration", type=float, default=10.0, help="how long it runs")
