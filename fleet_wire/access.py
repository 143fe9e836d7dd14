"""Who may do what on a run's keys: per-run credentials and the router's Zenoh ACL.

Four identities (Zenoh usernames) share a run: ``learner`` (publishes snapshots and its
stats, answers the policy queryable), ``actor`` (publishes transitions and actor stats),
``console`` (the operator: control and human keys; also ``gpp run``) and ``observer``
(read-only: ``gpp record`` and the launcher's progress line). The router authenticates
every client by user/password (``transport/auth/usrpwd``) and applies a least-privilege
ACL: ``default_permission: deny`` plus allow rules per identity, because Zenoh lets an
explicit deny win over any allow, so allow-lists are the only way to say "only X".
A client without valid credentials cannot open a session at all (anonymous gets
nothing); a denied put still returns normally at the client and is dropped by the router.

``generate`` writes one 0600 file per identity (``<role>.json``: user, password) and the
router's dictionary (``dictionary.txt``: ``user:password`` lines) into a 0700 folder; the
learner's file names the dictionary. Processes get the path of their own file (never the
password on a command line, where ``ps`` shows it).
"""

from __future__ import annotations

import json
import os
import secrets
from dataclasses import dataclass
from pathlib import Path

from gpp.params import ParamError

ROLES = ("learner", "actor", "console", "observer")
ACCESS_DIR = "access"  # inside the run folder
DICTIONARY = "dictionary.txt"

# Zenoh's ACL message types (1.x names).
PUT, SUB, QUERY, REPLY = "put", "declare_subscriber", "query", "reply"
QUERYABLE = "declare_queryable"
TOKEN, LQUERY, LSUB = "liveliness_token", "liveliness_query", "declare_liveliness_subscriber"
IN, OUT = "ingress", "egress"


@dataclass(frozen=True)
class Credentials:
    user: str
    password: str
    path: Path
    dictionary: Path | None = None  # only the learner's file (it runs the router)


def credentials_path(folder: Path, role: str) -> Path:
    return Path(folder) / ACCESS_DIR / f"{role}.json"


def _write_private(path: Path, text: str) -> None:
    # Created 0600 from the start (not chmod after writing): no window where others can read.
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(path, 0o600)  # O_CREAT's mode does not apply to a file that already existed


def generate(folder: Path, run: str) -> Path:
    """Fresh random passwords for every identity of ``run``, written under
    ``folder/access``; returns that folder. Each `gpp up` makes new ones, so a password
    that leaked from an earlier run is worthless."""
    d = Path(folder) / ACCESS_DIR
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    passwords = {role: secrets.token_urlsafe(24) for role in ROLES}  # no ':' in the alphabet
    _write_private(d / DICTIONARY, "".join(f"{r}:{p}\n" for r, p in passwords.items()))
    for role, pw in passwords.items():
        body = {"run": run, "user": role, "password": pw}
        if role == "learner":
            body["dictionary_file"] = DICTIONARY
        _write_private(d / f"{role}.json", json.dumps(body, indent=2) + "\n")
    return d


def remove(folder: Path) -> None:
    """Delete ``folder/access`` (the run is over, or runs without credentials)."""
    import shutil

    shutil.rmtree(Path(folder) / ACCESS_DIR, ignore_errors=True)


def load(path: str | Path) -> Credentials:
    """Read a credentials file (``generate``'s, or any JSON with user and password);
    errors are one line (ParamError, exit 2)."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
        user, password = data["user"], data["password"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ParamError(f"credentials file '{p}' cannot be used: {exc}") from None
    if not (isinstance(user, str) and isinstance(password, str) and user and password):
        raise ParamError(f"credentials file '{p}' cannot be used: user and password must be text")
    dictionary = data.get("dictionary_file")
    if dictionary is not None:  # checked where used: a learner behind a router needs none
        dictionary = (p.parent / str(dictionary)).resolve()
    return Credentials(user, password, p, dictionary)


def apply(conf, creds: Credentials, *, router: bool, prefix: str) -> None:
    """Put ``creds`` into a ``zenoh.Config``; a router also gets the dictionary of every
    identity and the ACL for the keys under ``prefix`` (``gpp/<run>``)."""
    auth = {"user": creds.user, "password": creds.password}
    if router:
        if creds.dictionary is None:
            raise ParamError(
                f"credentials file '{creds.path}' has no dictionary_file: a router needs the "
                "learner's file (from `gpp up` or fleet_wire.access.generate)"
            )
        if not creds.dictionary.is_file():
            raise ParamError(
                f"credentials file '{creds.path}' names a missing dictionary '{creds.dictionary}'"
            )
        auth["dictionary_file"] = str(creds.dictionary)
        conf.insert_json5("access_control", json.dumps(acl(prefix)))
    conf.insert_json5("transport/auth/usrpwd", json.dumps(auth))


def acl(prefix: str) -> dict:
    """The router's access control for the keys under ``prefix`` (``gpp/<run>``, or
    ``gpp/*`` for a shared router).

    A message crossing the router is checked twice: ``ingress`` with the sender's
    identity, ``egress`` with the receiver's. So "only X publishes K" is put-ingress on K
    for X alone, and "Y may read K" is subscribe-ingress plus put-egress for Y. The
    learner's own session inside its embedded router is not a network face and is not
    filtered; its rules matter when it is a client of a standalone router (deploy/).
    Zenoh's advanced publisher and subscriber (transitions) talk on ``.../@adv/...``
    sub-keys, which wildcards never match (verbatim chunks), hence their own entries.
    """
    k = prefix
    trans = [f"{k}/transitions/*"]
    adv = [f"{k}/transitions/*/@adv/**"]
    policy, latest = f"{k}/policy", f"{k}/policy/latest"
    stats_all, control, human = f"{k}/stats/**", f"{k}/control/**", f"{k}/human/**"
    alive_all = f"{k}/alive/**"
    # Learning where routes are (declarations) tells nobody anything they could change.
    routes = [f"{k}/**", *adv]
    read_policy = [
        ((SUB, QUERY), (IN,), [policy, latest]),
        ((PUT, REPLY, QUERYABLE), (OUT,), [policy, latest]),
    ]
    watch = [
        ((SUB, QUERYABLE, TOKEN), (OUT,), routes),
        ((LSUB, LQUERY), (IN,), [alive_all, *adv]),
    ]
    grants = {
        "learner": [
            ((PUT,), (IN,), [policy, f"{k}/stats/learner/*"]),
            ((QUERYABLE, REPLY), (IN,), [latest]),
            ((QUERY,), (OUT,), [latest]),
            ((TOKEN,), (IN,), [f"{k}/alive/learner/*", *adv]),
            ((SUB,), (IN,), [*trans, control, human]),
            ((PUT,), (OUT,), [*trans, *adv, control, human]),
            ((QUERY,), (IN,), adv),  # history and recovery from the actors' caches
            ((REPLY,), (OUT,), adv),
            *watch,
        ],
        "actor": [
            ((PUT,), (IN,), [*trans, *adv, f"{k}/stats/actor/*"]),  # batches, heartbeats
            ((QUERYABLE, REPLY), (IN,), adv),  # its cache answers the learner
            ((QUERY,), (OUT,), adv),
            ((TOKEN,), (IN,), [f"{k}/alive/actor/*", *adv]),
            ((SUB,), (IN,), [control]),
            ((PUT,), (OUT,), [control]),
            *read_policy,
            *watch,
        ],
        "console": [
            ((PUT,), (IN,), [control, human]),
            ((SUB,), (IN,), [stats_all, control]),  # `gpp run` follows control too
            ((PUT,), (OUT,), [stats_all, control]),
            ((TOKEN,), (IN,), [f"{k}/alive/console/*"]),
            *read_policy,
            *watch,
        ],
        "observer": [
            ((SUB,), (IN,), [stats_all, control, human, *trans]),
            ((PUT,), (OUT,), [stats_all, control, human, *trans]),
            *read_policy,
            *watch,
        ],
    }
    rules, policies = [], []
    for role, entries in grants.items():
        ids = []
        for i, (messages, flows, keys) in enumerate(entries):
            rid = f"{role}-{i}"
            ids.append(rid)
            rules.append(
                {
                    "id": rid,
                    "permission": "allow",
                    "messages": list(messages),
                    "flows": list(flows),
                    "key_exprs": list(keys),
                }
            )
        policies.append({"id": role, "rules": ids, "subjects": [role]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": [{"id": role, "usernames": [role]} for role in ROLES],
        "policies": policies,
    }


def main(argv: list[str] | None = None) -> int:
    """``python -m fleet_wire.access FOLDER``: credentials for a deployment (deploy/);
    ``--acl PREFIX`` prints the router's access_control block instead."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m fleet_wire.access", description=main.__doc__)
    p.add_argument("folder", nargs="?", help="write FOLDER/access/{dictionary.txt,<role>.json}")
    p.add_argument("--run", default="fleet", help="run name recorded in the files")
    p.add_argument("--acl", metavar="PREFIX", help="print the ACL for keys under PREFIX")
    args = p.parse_args(argv)
    if args.acl:
        print(json.dumps(acl(args.acl), indent=2))
        return 0
    if not args.folder:
        p.error("give FOLDER or --acl PREFIX")
    d = generate(Path(args.folder), args.run)
    print(f"credentials for {', '.join(ROLES)} in {d} (0600; the router needs {DICTIONARY})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
