#!/bin/sh
# A newcomer's first session, checked: on a fresh clone in a fresh venv (both in a temp
# dir, `pip install .` from the package registries only), every command README.md and
# docs/ show, at small budgets, plus the bad inputs of issue 11; each one's exit code and
# message are checked. About 3-5 minutes here (most of it the install); run by hand or in
# CI with
#
#     sh scripts/newcomer.sh            # fresh clone of HEAD + fresh venv
#     sh scripts/newcomer.sh --here     # this working tree, this python (no install)
#     sh scripts/newcomer.sh --here --fast   # the subset tests/test_newcomer.py runs
#
# Nothing is left behind: the temp dir is removed and every process started is stopped.
# Exit 0 when every check passed, 1 otherwise (the failures are listed at the end).

set -u
REPO=$(cd "$(dirname "$0")/.." && pwd)
HERE=0
FAST=0
for a in "$@"; do
    case "$a" in
    --here) HERE=1 ;;
    --fast) FAST=1 ;;
    *) echo "newcomer.sh: unknown option '$a' (use --here and/or --fast)" >&2; exit 2 ;;
    esac
done

START=$(date +%s)
WORK=$(mktemp -d "${TMPDIR:-/tmp}/gpp-newcomer.XXXXXX")
BG=""
cleanup() {
    for pid in $BG; do
        kill -TERM "$pid" 2>/dev/null
    done
    for pid in $BG; do
        wait "$pid" 2>/dev/null
    done
    rm -rf "$WORK"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

PASS=0
FAILED=""
say() { printf '%s\n' "newcomer: $*"; }

# check CODE NEEDLE CMD...: CMD exits with CODE and its output contains NEEDLE ("" for
# any). A refusal (CODE 2) must also be exactly one line on stderr.
check() {
    want=$1
    needle=$2
    shift 2
    "$@" >"$WORK/out" 2>"$WORK/err"
    got=$?
    ok=1
    [ "$got" -eq "$want" ] || ok=0
    if [ -n "$needle" ] && ! grep -qF -- "$needle" "$WORK/out" "$WORK/err"; then
        ok=0
    fi
    if [ "$want" -eq 2 ] && [ "$(wc -l <"$WORK/err")" -ne 1 ]; then
        ok=0
    fi
    if [ "$ok" -eq 1 ]; then
        PASS=$((PASS + 1))
        say "ok   $*"
    else
        FAILED="$FAILED
  $* (exit $got, wanted $want${needle:+, '$needle'})"
        say "FAIL $* (exit $got, wanted $want${needle:+, '$needle'})"
        tail -n 15 "$WORK/out" "$WORK/err" | sed 's/^/      /'
    fi
}

# The install a newcomer does: a clone of what is committed, a venv, `pip install .`.
if [ "$HERE" -eq 1 ]; then
    SRC=$REPO
    PY=${PYTHON:-python3}
    export PYTHONPATH="$REPO${PYTHONPATH:+:$PYTHONPATH}"
    gpp() { "$PY" -m cli "$@"; }
else
    SRC=$WORK/repo
    say "cloning $REPO and installing it in a fresh venv under $WORK"
    git clone -q "$REPO" "$SRC" || exit 1
    "${PYTHON:-python3}" -m venv "$WORK/venv" || exit 1
    PY=$WORK/venv/bin/python
    t0=$(date +%s)
    "$PY" -m pip install -q --disable-pip-version-check "$SRC" || exit 1
    say "pip install . took $(($(date +%s) - t0)) s"
    gpp() { "$WORK/venv/bin/gpp" "$@"; }
fi
# Run where a user would: the clone's root for README commands, with its own runs/.
RUN=$WORK/cwd
mkdir -p "$RUN"
cp -r "$SRC/README.md" "$SRC/docs" "$RUN/" 2>/dev/null
cd "$RUN" || exit 1
port() { "$PY" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }

# -- what every page shows first --------------------------------------------------------------
check 0 "gpp 0." gpp --version
check 0 "policy-test" gpp --help
check 0 "default" gpp train --help
check 0 "vrp" gpp problems
check 0 "cost_scale" gpp problems vrp
check 2 "no run to continue" gpp up --resume # nothing to resume yet

# -- README: the main job and the trainer, at small budgets -----------------------------------
check 0 "learned_lookahead" gpp up --episodes 300 --port "$(port)" --no-progress
check 0 "vs greedy" gpp up vrp --episodes 20000 --port "$(port)" --no-progress
# taxi's preset (rollout policy iteration on sampled destinations), at a small budget.
check 0 "learned_lookahead" gpp up taxi --episodes 128 --test-episodes 20 --port "$(port)" --no-progress
VRP_RUN=$(basename "$(readlink runs/latest)") # a vrp fleet's run, for gpp run below
check 0 "policy test" gpp train maze --learner q_lambda --episodes 2000 --lambda 0.8 --greedy-prob 0.5
check 0 "policy test" gpp test runs/latest/checkpoint.npz --episodes 20
check 0 "runs" gpp runs
check 0 "would delete" gpp runs prune --keep 1 --dry-run
printf 'problem = "chain"\nepisodes = 300\n' >"$RUN/my_experiment.toml"
check 0 "policy test" gpp train --config my_experiment.toml
check 0 "greedy" gpp policy-test vrp m=2 --episodes 20
# At their defaults (they used to fail: no exact optimum there, now left out and said).
check 0 "no exact optimum" gpp policy-test maze --episodes 20
check 0 "no exact optimum" gpp policy-test taxi --episodes 20
check 0 "" gpp experiment --list
# About 25 s: the fast subset leaves it to tests/test_newcomer.py, which runs the same
# command and checks the files it writes.
[ "$FAST" -eq 1 ] || check 0 "wrote runs/" gpp experiment sweeping --scale 0.01 --no-plots
# The README's Python block, as written but with a smaller budget.
sed -n '/^```python$/,/^```$/p' "$SRC/README.md" | sed '1d;$d' | sed 's/20_000/2_000/' >"$RUN/api.py"
check 0 "learned" "$PY" "$RUN/api.py"

# -- the bad inputs of issue 11: one line, exit 2, nothing started or overwritten -------------
check 2 "parameter 'm' = -1" gpp up m=-1
check 2 "parameter 'm' = -1" gpp up vrp m=-1
check 2 "parameter 'm' = -1" gpp train m=-1
check 2 "loiter" gpp train maze loiter=maybe
check 2 "parameter 'actors' = 0" gpp up --actors 0
: >"$RUN/empty.npz"
check 2 "empty" gpp test empty.npz
head -c 300 runs/latest/checkpoint.npz >"$RUN/truncated.npz"
check 2 "truncated" gpp test truncated.npz
check 2 "not a checkpoint" gpp test README.md
check 2 "directory" gpp test docs
check 2 "unknown problem" gpp train nosuch
check 2 "unknown experiment" gpp experiment nosuch
check 2 "--keep N" gpp runs prune
# Flags before the console's action are its flags (they used to be dropped for defaults).
check 2 "tcp/127.0.0.1:1)]" gpp console --run X --connect tcp/127.0.0.1:1 status
check 2 "already exists" gpp up --run "$(basename "$(readlink runs/latest)")" --port "$(port)"

if [ "$FAST" -eq 0 ]; then
    # -- README and docs at larger steps --------------------------------------------------------
    check 0 "policy test" gpp train vrp m=4 c=4 cost_scale=relative --episodes 2000
    if [ "$HERE" -eq 0 ]; then
        # matplotlib is an extra (40 MB for the PNG figures only): without it the README's
        # experiment says so in one line before training; with it, it runs.
        check 2 "gpp-fleet[plots]" gpp experiment table_4_5 --scale 0.0005
        "$PY" -m pip install -q --disable-pip-version-check "$SRC[plots]" || exit 1
    fi
    check 0 "wrote runs/" gpp experiment table_4_5 --scale 0.0005
    # docs/rerun.md's maze fleet (it used to hang at its budget) and its recording.
    check 0 "learner finished" gpp up maze --learner q_lambda --policy egreedy --greedy-prob 0.5 \
        --alpha 0.5 --batch 32 --episodes 3000 --port "$(port)" --no-progress
    if [ -f runs/latest/run.rrd ]; then
        check 0 "" "$PY" -m rerun rrd verify runs/latest/run.rrd
    fi
    check 0 "resuming" gpp up --resume --episodes 6000 --port "$(port)" --no-progress
    # docs/autonomy.md: a checkpoint's policy run offline.
    check 0 "" gpp run --checkpoint "runs/$VRP_RUN/checkpoint.npz" --offline --pace 0 --episodes 1
    # A fleet running in the background: the console reaches it with no flags, a second
    # fleet on its port is refused, and `gpp console stop` ends it.
    P=$(port)
    gpp up vrp --episodes 100000000 --port "$P" --no-progress >"$WORK/bg.log" 2>&1 &
    BG="$BG $!"
    i=0
    while ! grep -q "learner: run" "$WORK/bg.log" && [ $i -lt 120 ]; do
        sleep 0.5
        i=$((i + 1))
    done
    sleep 2
    check 0 "" gpp console status
    check 2 "in use" gpp up --episodes 1000 --port "$P"
    check 0 "acknowledged" gpp console stop
    for pid in $BG; do wait "$pid"; done
    BG=""
    check 0 "" grep -q "learner finished" "$WORK/bg.log"
fi

echo
say "$(($(date +%s) - START)) s in all"
if [ -z "$FAILED" ]; then
    say "all $PASS checks passed"
    exit 0
fi
say "$PASS checks passed; failed:$FAILED"
exit 1
