"""Every `gpp` command written in the README and docs/ still parses as written.

scripts/newcomer.sh runs the README's commands and the docs' main ones at small budgets;
this check covers the rest of what the docs show a user (deploy lines, console and
record invocations, the experiment commands in docs/results): each line is parsed by
the real command-line parser, and its problem parameters are checked against the
problem's own parameter table, so a renamed flag or parameter fails here rather than
in a user's terminal. Lines with placeholders (PORT, ARGS, ..., [optional]) are skipped
and counted, so the check cannot silently cover nothing.
"""

from __future__ import annotations

import argparse
import re
import shlex

import pytest
from procs import ROOT

from cli.main import build_parser, parse
from gpp.config import check_problem, train_config
from gpp.params import ParamError

DOCS = [ROOT / "README.md", ROOT / "deploy" / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
# Words that stand for something the reader fills in.
PLACEHOLDER = re.compile(r"\.\.\.|[\[\]<>{}|]|^[A-Z][A-Z_]*$|=[A-Z][A-Z_]*$|^(i|I|N|R|P|D)$")
CODE = re.compile(r"```(?:bash|sh|console)?\n(.*?)```|`([^`\n]+)`", re.S)


def doc_commands():
    """(file, line) for every gpp command in a code block or code span."""
    for path in DOCS:
        for block, span in CODE.findall(path.read_text()):
            for line in (block or span).replace("\\\n", " ").splitlines():
                line = line.split(" #", 1)[0].strip().lstrip("$ ")
                for part in re.split(r"&&|;|\|", line):
                    part = part.strip().removeprefix("PYTHONPATH=. ")
                    for prefix in ("python -m cli ", "gpp "):
                        if part.startswith(prefix):
                            yield path.relative_to(ROOT), part[len(prefix) :]


def _problem_taking(args: argparse.Namespace) -> bool:
    return hasattr(args, "overrides") and hasattr(args, "config")


# What the docs say is refused: the check makes sure it still is.
REFUSED = {"train vrp n=8 m=8": "more than int64 ids can index"}


def _is_mention(parser: argparse.ArgumentParser, words: list[str]) -> bool:
    """`gpp run` or `gpp up --record-mb` in prose names a command or a flag; it is checked
    to exist, not parsed as a command line."""
    if len(words) > 2 or (len(words) == 2 and not words[1].startswith("--")):
        return False
    sub = parser._subparsers._group_actions[0].choices[words[0]]
    assert len(words) == 1 or words[1] in sub._option_string_actions, words
    return True


def test_docs_gpp_commands_parse_and_their_problem_parameters_exist():
    parser = build_parser()
    commands = parser._subparsers._group_actions[0].choices
    checked, skipped, failures = 0, 0, []
    for where, text in doc_commands():
        try:
            words = shlex.split(text)
        except ValueError:
            skipped += 1
            continue
        if not words or any(PLACEHOLDER.search(w) for w in words):
            skipped += 1
            continue
        if words[0] not in commands:
            skipped += 1  # prose such as "gpp wire protocol", not a subcommand
            continue
        if _is_mention(parser, words):
            checked += 1
            continue
        try:
            args = parse(parser, words)
            config = getattr(args, "config", None)
            if (
                _problem_taking(args)
                and not getattr(args, "resume", False)
                and not (config and not ROOT.joinpath(config).exists())
            ):
                check_problem(train_config(args))
        except SystemExit as exc:
            if exc.code != 0:  # --help exits 0
                failures.append(f"{where}: gpp {text} -> exit {exc.code}")
                continue
        except ParamError as exc:
            if text in REFUSED and REFUSED[text] in str(exc):
                checked += 1
            else:
                failures.append(f"{where}: gpp {text} -> {exc}")
            continue
        if text in REFUSED:
            failures.append(f"{where}: gpp {text} is documented as refused but was accepted")
        checked += 1
    assert not failures, "\n".join(failures)
    # The docs show dozens of commands; if this falls, the extraction broke, not the docs.
    assert checked >= 30, (checked, skipped)


@pytest.mark.parametrize(
    "text",
    ["up vrp m=2 --actors 2", "train vrp-agent n=3 m=5 interrupt=true", "runs prune --keep 3"],
)
def test_the_check_accepts_good_commands(text):
    args = parse(build_parser(), shlex.split(text))
    if _problem_taking(args):
        check_problem(train_config(args))


def test_the_check_catches_a_stale_flag():
    with pytest.raises(SystemExit) as exc:
        parse(build_parser(), shlex.split("up --actorz 2"))
    assert exc.value.code == 2


@pytest.mark.parametrize(
    "text, named",
    [("train vrp mm=2", "mm"), ("up vrp m=-1", "'m'"), ("up maze loiter=maybe", "loiter")],
)
def test_the_check_catches_a_bad_problem_parameter(text, named):
    args = parse(build_parser(), shlex.split(text))
    with pytest.raises(ParamError, match=named):
        check_problem(train_config(args))
