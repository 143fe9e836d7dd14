"""Who may do what on a run's keys: per-run credentials and the router's Zenoh ACL.

Identities (Zenoh usernames) of a run: ``learner`` (publishes snapshots and its stats,
answers the policy queryable), one ``actor<i>`` per actor id ``i`` (publishes only on its
own keys: ``transitions/<i>`` and its ``@adv`` sub-keys, ``stats/actor/<i>``,
``alive/actor/<i>``), ``console`` (the operator: control and human keys; also ``gpp
run``) and ``observer`` (read-only: ``gpp record`` and the launcher's progress line).
Deployments whose actor ids are not known in advance (deploy/: ids are the CRC-32 of a
container's hostname) use one shared ``actor`` identity instead, which may publish under
any actor id (``transitions/*``): the learner's own checks are all that stop one such
actor from forging another's batches, floor or stats.

The router authenticates every client by user/password (``transport/auth/usrpwd``) and
applies a least-privilege ACL: ``default_permission: deny`` plus allow rules per
identity, because Zenoh lets an explicit deny win over any allow, so allow-lists are the
only way to say "only X". A client without valid credentials cannot open a session at
all (anonymous gets nothing); a denied put still returns normally at the client and is
dropped by the router. Zenoh cannot change an ACL while the router runs, so the actor
identities are fixed when the router starts: the router's ACL has one subject per
``actor<i>`` line of the dictionary (plus the shared one if the dictionary has it).

``generate`` writes one 0600 file per identity (``<user>.json``: user, password) and the
router's dictionary (``dictionary.txt``: ``user:password`` lines) into a 0700 folder; the
learner's file names the dictionary. Processes get the path of their own file (never the
password on a command line, where ``ps`` shows it).
"""

from __future__ import annotations

import json
import os
import re
import secrets
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from gpp.params import ParamError

ROLES = ("learner", "actor", "console", "observer")
SHARED_ACTOR = "actor"  # deploy/'s identity for actors whose ids nobody knows in advance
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


def actor_user(actor: int) -> str:
    """The Zenoh username of actor ``actor``'s own identity."""
    return f"actor{int(actor)}"


_ACTOR_USER = re.compile(r"^actor(0|[1-9][0-9]{0,9})$")


def actor_of_user(user: str) -> int | None:
    """The actor id of a per-actor username (``actor7`` -> 7), else None."""
    m = _ACTOR_USER.match(user)
    return None if m is None else int(m.group(1))


def credentials_path(folder: Path, user: str) -> Path:
    return Path(folder) / ACCESS_DIR / f"{user}.json"


def _write_private(path: Path, text: str) -> None:
    # Created 0600 from the start (not chmod after writing): no window where others can read.
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(path, 0o600)  # O_CREAT's mode does not apply to a file that already existed


def generate(
    folder: Path,
    run: str,
    actor_ids: Iterable[int] | None = None,
    *,
    shared_actor: bool = False,
    keep: bool = False,
) -> Path:
    """Fresh random passwords for every identity of ``run``, written under
    ``folder/access``; returns that folder. ``actor_ids``: one ``actor<i>`` identity per
    id (``gpp up``); None: the shared ``actor`` identity only (deploy/, where ids are
    made up at start). ``shared_actor`` adds the shared one to per-actor identities. Each
    `gpp up` makes new ones, so a password that leaked from an earlier run is worthless.
    ``keep``: identities already in the folder's dictionary keep their passwords and
    files, only the missing ones are made (more actors for a deployment; its router reads
    the dictionary when it starts)."""
    d = Path(folder) / ACCESS_DIR
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    actors = [] if actor_ids is None else [actor_user(i) for i in sorted(set(actor_ids))]
    if actor_ids is None or shared_actor:
        actors.insert(0, SHARED_ACTOR)
    old = _dictionary(d / DICTIONARY) if keep and (d / DICTIONARY).is_file() else {}
    users = ["learner", *actors, "console", "observer"]
    new = {u: secrets.token_urlsafe(24) for u in users if u not in old}  # no ':' in it
    passwords = {**old, **new}
    _write_private(d / DICTIONARY, "".join(f"{u}:{p}\n" for u, p in passwords.items()))
    for user, pw in new.items():
        body = {"run": run, "user": user, "password": pw}
        if user == "learner":
            body["dictionary_file"] = DICTIONARY
        _write_private(d / f"{user}.json", json.dumps(body, indent=2) + "\n")
    return d


def _dictionary(path: Path) -> dict[str, str]:
    """user -> password of a router dictionary (``user:password`` lines)."""
    try:
        lines = Path(path).read_text().splitlines()
    except OSError as exc:
        raise ParamError(f"dictionary '{path}' cannot be read: {exc.strerror or exc}") from None
    pairs = (ln.split(":", 1) for ln in lines if ":" in ln)
    return {u.strip(): p.strip() for u, p in pairs}


def dictionary_users(path: Path) -> list[str]:
    """The usernames of a router dictionary."""
    return list(_dictionary(path))


def actor_identities(users: Iterable[str]) -> tuple[list[int], bool]:
    """(per-actor ids, whether the shared ``actor`` identity exists) among ``users``."""
    users = list(users)
    ids = sorted({i for u in users if (i := actor_of_user(u)) is not None})
    return ids, SHARED_ACTOR in users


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


def check_actor(creds: Credentials, actor: int) -> None:
    """Refuse (one line) to run actor ``actor`` as another actor's identity: the router
    would drop every batch, stat and token it sends, and it would wait for acks for ever."""
    mine = actor_of_user(creds.user)
    if mine is not None and mine != int(actor):
        raise ParamError(
            f"credentials file '{creds.path}' is actor {mine}'s identity, not actor {actor}'s: "
            f"the router drops what an actor publishes under another id (use "
            f"{actor_user(actor)}.json)"
        )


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
        ids, shared = actor_identities(dictionary_users(creds.dictionary))
        rules = acl(prefix, actor_ids=ids, shared_actor=shared)
        conf.insert_json5("access_control", json.dumps(rules))
    conf.insert_json5("transport/auth/usrpwd", json.dumps(auth))


def acl(prefix: str, actor_ids: Iterable[int] = (), *, shared_actor: bool = True) -> dict:
    """The router's access control for the keys under ``prefix`` (``gpp/<run>``, or
    ``gpp/*`` for a shared router), with one ``actor<i>`` identity per id in
    ``actor_ids`` and, if ``shared_actor``, the shared ``actor`` identity.

    A message crossing the router is checked twice: ``ingress`` with the sender's
    identity, ``egress`` with the receiver's. So "only X publishes K" is put-ingress on K
    for X alone, and "Y may read K" is subscribe-ingress plus put-egress for Y. The
    learner's own session inside its embedded router is not a network face and is not
    filtered; its rules matter when it is a client of a standalone router (deploy/).
    Zenoh's advanced publisher and subscriber (transitions) talk on ``.../@adv/...``
    sub-keys, which wildcards never match (verbatim chunks), hence their own entries.
    A rule applies to a message only if one of its key expressions includes the
    message's key (an overlap is not enough), so actor i's rules on ``transitions/i``
    never admit a put on ``transitions/j``.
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

    def own(x: str) -> list:
        """What only actor ``x`` (an id, or ``*`` for the shared identity) may send."""
        mine = f"{k}/transitions/{x}/@adv/**"
        return [
            ((PUT,), (IN,), [f"{k}/transitions/{x}", mine, f"{k}/stats/actor/{x}"]),
            ((QUERYABLE,), (IN,), [mine]),  # its cache answers the learner
            ((REPLY,), (IN,), [f"{k}/transitions/{x}", mine]),
            ((TOKEN,), (IN,), [f"{k}/alive/actor/{x}", mine]),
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
            ((REPLY,), (OUT,), [*trans, *adv]),
            *watch,
        ],
        # Every actor identity, whichever its id: the learner's queries, control, policy.
        "actors": [
            ((QUERY,), (OUT,), adv),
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
    actors = [actor_user(i) for i in sorted(set(map(int, actor_ids)))]
    actors = [SHARED_ACTOR, *actors] if shared_actor else actors
    for user in actors:
        grants[user] = own("*" if user == SHARED_ACTOR else str(actor_of_user(user)))
    users = ["learner", *actors, "console", "observer"]
    rules, policies = [], []
    for name, entries in grants.items():
        subjects = actors if name == "actors" else [name]
        if not subjects:
            continue
        ids = []
        for i, (messages, flows, keys) in enumerate(entries):
            rid = f"{name}-{i}"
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
        policies.append({"id": name, "rules": ids, "subjects": subjects})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": [{"id": u, "usernames": [u]} for u in users],
        "policies": policies,
    }


def parse_ids(text: str) -> list[int]:
    """Actor ids written as ``0-7,12`` (ranges inclusive); one-line errors."""
    from fleet_wire.keys import check_actor_id

    ids: set[int] = set()
    try:
        for part in text.split(","):
            lo, _, hi = part.strip().partition("-")
            a, b = int(lo), int(hi or lo)
            if b < a or b - a >= 1 << 16:
                raise ValueError(part)
            ids.update(check_actor_id(i) for i in (a, b))
            ids.update(range(a, b + 1))
    except ValueError:
        raise ParamError(
            f"parameter 'actor-ids' = {text!r} is not allowed: give ids and ranges such as "
            "0-7,12 (at most 65,536 per range, each in [0, 2**32))"
        ) from None
    return sorted(ids)


def main(argv: list[str] | None = None) -> int:
    """``python -m fleet_wire.access FOLDER``: credentials for a deployment (deploy/);
    ``--acl PREFIX`` prints the router's access_control block instead. Both take
    ``--actor-ids 0-7,12`` for one identity per actor id (the router's ACL then lets
    actor i publish on its own keys only) instead of the shared ``actor`` identity;
    ``--shared-actor`` keeps the shared one besides; ``--add`` adds identities to FOLDER
    without changing the ones it has."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m fleet_wire.access", description=main.__doc__)
    p.add_argument("folder", nargs="?", help="write FOLDER/access/{dictionary.txt,<user>.json}")
    p.add_argument("--run", default="fleet", help="run name recorded in the files")
    p.add_argument("--acl", metavar="PREFIX", help="print the ACL for keys under PREFIX")
    p.add_argument("--actor-ids", metavar="IDS", help="one identity per actor id (0-7,12)")
    p.add_argument("--shared-actor", action="store_true", help="the shared actor identity too")
    p.add_argument(
        "--add",
        action="store_true",
        help="keep the identities FOLDER already has (their passwords and files) and add "
        "the missing ones; restart the router (a learner: with --resume) to admit them",
    )
    args = p.parse_args(argv)
    try:
        ids = None if args.actor_ids is None else parse_ids(args.actor_ids)
    except ParamError as exc:
        p.error(str(exc))
    shared = ids is None or args.shared_actor
    if args.acl:
        print(json.dumps(acl(args.acl, ids or (), shared_actor=shared), indent=2))
        return 0
    if not args.folder:
        p.error("give FOLDER or --acl PREFIX")
    d = generate(Path(args.folder), args.run, ids, shared_actor=shared, keep=args.add)
    who = ", ".join(sorted(p.stem for p in d.glob("*.json")))
    print(f"credentials for {who} in {d} (0600; the router needs {DICTIONARY})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
