"""Every default in one place: the training config, the tuned per-problem presets, and the
command-line flags generated from them.

Resolution order, lowest first (each layer names only what it changes):

1. ``TrainConfig``'s field defaults (the library API: ``make_config({})``);
2. ``PRESETS[problem]``: the tuned run of a problem (what ``gpp train``, ``gpp learner``
   and ``gpp up`` run when nothing else is said), learning fields and problem parameters;
3. a TOML experiment file (``--config``);
4. ``name=value`` problem parameters and ``--flag value`` learning flags.

``--help`` prints the value that layers 1-2 give for every flag, per problem where the
presets differ, and ``gpp problems NAME`` prints the problem parameters of layer 2, so
what is shown is what runs. Choices come from the registries (``gpp.problems.names()``,
``gpp.learning.learners.LEARNERS``), so a problem or learner registered there appears here
with no edit.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gpp.learning.learners import LEARNERS
from gpp.params import ParamError, build, describe_range, param, parse_assignments


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run needs (ranges after Table 4.4 of the thesis)."""

    problem: str = param("maze", "problem name for gpp.problems.make")
    overrides: Mapping[str, Any] | None = None  # problem parameters (validated by the problem)
    learner: str = param(
        "q_lambda",
        "learning algorithm (rollout_pi: SMDP-Q on rollout advantages, with policy=lookahead)",
        choices=(*LEARNERS, "rollout_pi"),
    )
    alpha: float = param(0.5, "learning rate alpha", lo=0, hi=1, lo_open=True)
    alpha_d: float = param(
        0.0, "learning decay rate: alpha / (1 + alpha_d n(s,a)); 0 = constant", lo=0, hi=1
    )
    gamma: float = param(0.99, "discount factor gamma", lo=0, hi=1, lo_open=True, hi_open=True)
    lambda_: float = param(0.8, "eligibility trace parameter lambda", lo=0, hi=1)
    traces: str = param("replacing", "trace kind", choices=("replacing", "accumulating"))
    cut: str = param(
        "both",
        "Q(lambda) trace cut: exploratory per actor flag, learner table, or both",
        choices=("actor", "learner", "both"),
    )
    max_trace: int = param(
        128, "max trace entries kept per episode", lo=1, hi=1 << 16, integer=True
    )
    init: float = param(0.0, "initial Q value", lo=-1e6, hi=1e6)
    policy: str = param(
        "egreedy",
        "behaviour policy (lookahead: rollouts over {table, greedy}, with learner=rollout_pi)",
        choices=("egreedy", "linear", "decay", "pi3", "lookahead"),
    )
    lookahead_objective: str = param(
        "length",
        "policy=lookahead on a problem with hidden state (taxi): what a completion is scored "
        "by: length (the makespan, then distance), distance (then the makespan) or sum "
        "(length + distance, in world widths)",
        choices=("length", "distance", "sum"),
    )
    lookahead_crn: bool = param(
        False,
        "policy=lookahead: every action of a decision is simulated on the same sampled "
        "future (common random numbers: hidden taxi destinations, gusts, failures)",
    )
    lookahead_follow: str = param(
        "lookahead",
        "policy=lookahead: what the actors act on while every decision's lookahead scores "
        "train the table: lookahead (the improved policy) or table (the table's own choice, "
        "so it is trained on the states it reaches itself: DAgger)",
        choices=("lookahead", "table"),
    )
    greedy_prob: float = param(
        0.8, "thesis epsilon: probability of the GREEDY action (egreedy, decay)", lo=0, hi=1
    )
    epsilon_min: float = param(0.2, "greedy probability at episode 0 (linear, pi3)", lo=0, hi=1)
    epsilon_max: float = param(0.8, "greedy probability at episode E (linear, pi3)", lo=0, hi=1)
    epsilon_d: float = param(
        1.0, "exploration decay rate: 1 - greedy_prob shrinks by this per episode", lo=0, hi=1
    )
    eta: float = param(0.5, "pi3 seeding weight: heuristic share of non-greedy actions", lo=0, hi=1)
    episodes: int = param(1000, "number of learning episodes E", lo=1, hi=10**9, integer=True)
    batch: int = param(16, "concurrent episodes B", lo=1, hi=1 << 16, integer=True)
    t_max: int = param(
        1000, "learning episode timeout (primitive steps)", lo=1, hi=10**9, integer=True
    )
    sweeping: bool = param(False, "prioritized sweeping on/off (pQ flag)")
    pq_min: float = param(0.0, "priority queue threshold pQ_min", lo=0, hi=1)
    shaping: str = param(
        "none", "reward shaping", choices=("none", "subgoal", "potential", "human_sim")
    )
    bonus: float = param(0.5, "subgoal shaping bonus per task (Eq. 4.15)", lo=-100, hi=100)
    w: float = param(0.0, "human reward weight w (Eq. 5.3)", lo=0, hi=1)
    update_every: int = param(
        1,
        "rollout steps gathered per learner update (1 = fully online)",
        lo=1,
        hi=1 << 16,
        integer=True,
    )
    seed: int = param(0, "random seed", lo=0, hi=2**63 - 1, integer=True)
    table: str = param(
        "auto",
        "value-table backend: dense array, sparse hash (stored entries only), or auto "
        "(dense while it fits table_budget)",
        choices=("auto", "dense", "sparse"),
    )
    table_budget: float = param(
        512.0, "memory budget of a dense table (MiB) for table=auto/dense", lo=1, hi=2**24
    )
    record_every: int = param(
        10, "finished episodes between metric records", lo=1, hi=10**9, integer=True
    )
    intra_option: bool = param(
        False,
        "intra-option learning: also update every abstract state an option passes through "
        "(vrp, continuous time, straight-line agents; smdp_q)",
    )

    def check(self) -> None:
        """Reject combinations the ranges alone cannot catch."""
        if self.epsilon_min > self.epsilon_max:
            raise ParamError(
                f"parameter 'epsilon_min' = {self.epsilon_min} must be <= "
                f"'epsilon_max' = {self.epsilon_max}"
            )
        # Rollout policy iteration is one method: the lookahead behaviour makes the rows
        # (advantages, not transitions) that only its learner reads correctly.
        if (self.learner == "rollout_pi") != (self.policy == "lookahead"):
            raise ParamError(
                f"parameter 'learner' = {self.learner!r} with 'policy' = {self.policy!r}: "
                "learner rollout_pi and policy lookahead go together (use both or neither)"
            )
        if self.lookahead_objective != "length" and self.policy != "lookahead":
            raise ParamError(
                f"parameter 'lookahead_objective' = {self.lookahead_objective!r} needs "
                f"policy=lookahead, not {self.policy!r}: only the lookahead scores futures"
            )
        if self.lookahead_follow != "lookahead" and self.policy != "lookahead":
            raise ParamError(
                f"parameter 'lookahead_follow' = {self.lookahead_follow!r} needs "
                f"policy=lookahead, not {self.policy!r}: only the lookahead scores decisions"
            )
        if self.lookahead_crn and self.policy != "lookahead":
            raise ParamError(
                f"parameter 'lookahead_crn' = true needs policy=lookahead, not "
                f"{self.policy!r}: only the lookahead simulates futures"
            )
        if self.learner == "rollout_pi" and (self.shaping != "none" or self.sweeping):
            raise ParamError(
                "learner rollout_pi learns advantages, not returns: shaping and sweeping "
                "do not apply (set shaping=none, sweeping=false)"
            )
        if self.overrides is not None and not isinstance(self.overrides, Mapping):
            raise ParamError("parameter 'overrides' must be a table of problem parameters")


# The problem the commands run when none is named.
DEFAULT_PROBLEM = "vrp"
# ... except `gpp up`, the main job: the problem where the fleet's learned policy gains
# most over greedy within about a minute here (docs/results/fleet_main_job.md).
UP_DEFAULT_PROBLEM = "vrp-agent"


@dataclass(frozen=True)
class Preset:
    """A problem's tuned run: learning fields and problem parameters over the defaults."""

    train: Mapping[str, Any]
    problem: Mapping[str, Any]


PRESETS: dict[str, Preset] = {
    # The 2-agent 3-task routing policy with SMDP-Q, seeded by the greedy heuristic (pi_3),
    # on the cost state that keeps the comparisons an allocation needs (relative bins,
    # time-only reward; see docs/results/table_4_5).
    "vrp": Preset(
        train={
            "learner": "smdp_q",
            "policy": "pi3",
            "alpha": 0.5,
            "alpha_d": 0.05,
            "gamma": 0.99,
            "eta": 0.5,
            "epsilon_min": 0.2,
            "epsilon_max": 0.9,
            "episodes": 1_000_000,
            "batch": 1024,
            "record_every": 10_000,
        },
        problem={
            "n": 2,
            "m": 3,
            "c": 5,
            "cost_scale": "relative",
            "r_nloiter": 0.0,
            "r_ndualalloc": 0.0,
        },
    ),
    # Rollout policy iteration on the agent-centric view (docs/results/scaling.md): the
    # actors simulate every slot of every decision to the end with {table, greedy} and
    # send the advantages; SMDP-Q with alpha = alpha_d = 1 (the step 1 / (1 + n): the
    # sample mean) averages them per canonical state. The order-aware view (the makespan
    # of a greedy list schedule per slot) has 87.6M states x 3 slots whatever n and m, so
    # the table is sparse. The actors act on the table's own choice (lookahead_follow),
    # so it is trained on the states it reaches itself, while every decision's lookahead
    # scores stay the training rows (DAgger). On the main job, 3x3 with interruption,
    # this took the table alone from +8.1% to +3.0-3.5% above the exact bound (500 test
    # episodes, 32,000 episodes); since the view is compiled, 64,000 episodes fit in about
    # a minute and give +2.6-2.7% (docs/results/fleet_main_job.md).
    "vrp-agent": Preset(
        train={
            "learner": "rollout_pi",
            "policy": "lookahead",
            "lookahead_follow": "table",
            "alpha": 1.0,
            "alpha_d": 1.0,
            "episodes": 64000,
            "batch": 64,
            "table": "sparse",
            "record_every": 100,
        },
        problem={"n": 3, "m": 3, "interrupt": True, "features": "order"},
    ),
    # Rollout policy iteration on taxi's joint view (docs/results/taxi.md): action 0 is
    # the route plan's option (greedy_first with reference=route, gpp/learning/taxi_route.py),
    # so the advantages are taken against the plan and the table keeps it wherever no
    # deviation measured better. The actors' rollouts plan on draws of every waiting
    # fare's hidden destination, never on the true one. Without the preset the fleet ran
    # q_lambda's defaults, 75% longer than greedy; with greedy as action 0 the table was
    # level with greedy.
    "taxi": Preset(
        train={
            "learner": "rollout_pi",
            "policy": "lookahead",
            "alpha": 0.5,
            "alpha_d": 0.05,
            "episodes": 1000,
            "batch": 64,
            "table": "dense",
            "record_every": 100,
        },
        problem={"greedy_first": True, "reference": "route"},
    ),
}

# Policy test after training (gpp train, gpp learner, gpp up).
TEST_EPISODES = 100
TEST_SEED = 12345


def make_config(overrides: Mapping[str, Any] | None = None, *, where: str = "") -> TrainConfig:
    """A validated TrainConfig from the field defaults plus ``overrides``."""
    return build(TrainConfig, overrides, where=where)


def run_defaults(problem: str) -> dict[str, Any]:
    """What the commands run for ``problem`` before a file or flag says otherwise."""
    preset = PRESETS.get(problem, Preset({}, {}))
    return {"problem": problem, **preset.train, "overrides": dict(preset.problem)}


def with_given(base: dict[str, Any], given: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` (a problem's ``run_defaults``) with the fields a file, flag or caller gave.

    A preset's ``lookahead_follow`` belongs to its lookahead: a run that names another
    policy and not ``lookahead_follow`` gets the field's default, not a refusal of a
    setting it never made (`gpp train vrp-agent --learner smdp_q --policy pi3`)."""
    out = {**base, **given}
    if "lookahead_follow" not in given and out.get("policy") != "lookahead":
        out.pop("lookahead_follow", None)
    return out


def read_experiment(path: str | os.PathLike) -> dict[str, Any]:
    """The fields a TOML experiment file sets (top level or ``[train]``, plus ``[overrides]``),
    as given: nothing filled in."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ParamError(f"cannot read experiment file {path}: {e}") from None
    if "train" in data:
        train = dict(data.pop("train"))
        if "overrides" in data:
            train["overrides"] = data.pop("overrides")
        data = {**data, **train}
    if "lambda" in data:  # TOML users write the thesis name
        data["lambda_"] = data.pop("lambda")
    return data


def load_experiment(path: str | os.PathLike) -> TrainConfig:
    """A TOML experiment file on TrainConfig's field defaults; errors name the field."""
    return make_config(read_experiment(path), where=f" in {path}")


# -- command-line flags generated from the config ---------------------------------------------
def learning_fields() -> list[dataclasses.Field]:
    """The TrainConfig fields that are command-line flags (all but problem and overrides)."""
    return [f for f in dataclasses.fields(TrainConfig) if f.name not in ("problem", "overrides")]


def flag_name(field: str) -> str:
    return "--" + field.rstrip("_").replace("_", "-")


def _shown(value: Any) -> str:
    return str(value).lower() if isinstance(value, bool) else str(value)


def shown_default(field: str, default_problem: str = DEFAULT_PROBLEM) -> str:
    """``X`` or ``X; maze, taxi: Y``: the default problem's value first, then the others."""
    from gpp.problems import names

    def value(problem: str) -> Any:
        d = run_defaults(problem)
        return d[field] if field in d else TrainConfig.__dataclass_fields__[field].default

    first = value(default_problem)
    others: dict[str, list[str]] = {}
    for name in names():
        v = value(name)
        if name != default_problem and v != first:
            others.setdefault(_shown(v), []).append(name)
    return "; ".join([_shown(first)] + [f"{', '.join(ps)}: {v}" for v, ps in others.items()])


def add_problem_args(parser: argparse.ArgumentParser, default: str | None = DEFAULT_PROBLEM):
    """``[problem] [name=value ...]``; a name=value in the problem's place is a parameter."""
    from gpp.problems import names

    parser.add_argument(
        "problem",
        nargs="?",
        default=None,
        help=f"problem: one of {', '.join(names())} (default {default or DEFAULT_PROBLEM})",
    )
    parser.add_argument(
        "overrides",
        nargs="*",
        metavar="name=value",
        help="problem parameters, e.g. m=2 (see `gpp problems NAME` for ranges and defaults)",
    )
    parser.set_defaults(_problem_default=default)


def problem_args(args: argparse.Namespace) -> tuple[str | None, list[str]]:
    """(problem or None, name=value list), with a leading name=value moved to the list."""
    problem, overrides = args.problem, list(args.overrides or [])
    if problem is not None and "=" in problem:
        problem, overrides = None, [problem, *overrides]
    return problem, overrides


def make_problem_from_args(args: argparse.Namespace):
    """The problem the ``[problem] [name=value ...]`` arguments name, on its own defaults."""
    from gpp.problems import make

    problem, overrides = problem_args(args)
    return make(problem or args._problem_default, **parse_assignments(overrides))


def add_train_args(
    parser: argparse.ArgumentParser,
    *,
    local: tuple[str, ...] = (),
    follows: str | None = None,
    default_problem: str = DEFAULT_PROBLEM,
) -> None:
    """The problem, ``--config`` and one flag per learning field, with truthful defaults.

    Flags named in ``local`` are the caller's own business and documented by it. A command
    whose run config comes from elsewhere (an actor takes the learner's) names that source
    in ``follows``: its flags are then checks, and their help says so.
    """
    add_problem_args(parser, default_problem)
    parser.add_argument(
        "--config",
        help="TOML experiment file: its fields replace the defaults of its problem, flags "
        "replace both",
    )
    for f in learning_fields():
        if f.name in local:
            continue
        parser.add_argument(
            flag_name(f.name),
            dest=f"cfg_{f.name}",
            default=None,
            metavar="X" if f.metadata.get("choices") is None else None,
            choices=_cli_choices(f),
            help=f"{f.metadata['help']}; {_allowed(f)} "
            + (
                f"(must agree with {follows})"
                if follows
                else f"(default {shown_default(f.name, default_problem)})"
            ),
        )


def _allowed(f: dataclasses.Field) -> str:
    return "true or false" if isinstance(f.default, bool) else describe_range(f.metadata)


def _cli_choices(f: dataclasses.Field):
    choices = f.metadata.get("choices")
    return None if choices is None else [_shown(c) for c in choices]


def given_learning_flags(args: argparse.Namespace) -> dict[str, Any]:
    """The learning flags given on the command line, parsed (``{}`` when none)."""
    given = {
        f.name: getattr(args, f"cfg_{f.name}")
        for f in learning_fields()
        if getattr(args, f"cfg_{f.name}", None) is not None
    }
    return parse_assignments([f"{k}={v}" for k, v in given.items()])


def train_config(args: argparse.Namespace) -> TrainConfig:
    """The config that ``add_train_args`` flags describe, resolved as the module says.

    A problem named on the command line replaces the file's; the file's learning fields
    still apply, its problem parameters (meant for its own problem) do not.
    """
    problem, overrides = problem_args(args)
    where = f" in {args.config}" if args.config else ""
    data = read_experiment(args.config) if args.config else {}
    file_problem = data.pop("problem", None)
    file_overrides = data.pop("overrides", None) or {}
    if file_problem is not None and not isinstance(file_problem, str):
        raise ParamError(f"parameter 'problem' = {file_problem!r}{where} must be a name")
    if not isinstance(file_overrides, Mapping):
        raise ParamError(f"parameter 'overrides'{where} must be a table of problem parameters")
    name = problem or file_problem or getattr(args, "_problem_default", None) or DEFAULT_PROBLEM
    base = run_defaults(name)
    if file_problem in (None, name):
        base["overrides"].update(file_overrides)
    base["overrides"].update(parse_assignments(overrides))
    return make_config(with_given(base, {**data, **given_learning_flags(args)}), where=where)


def resolved_problem(args: argparse.Namespace) -> str:
    """The problem the ``add_train_args`` arguments run: named, else the file's, else the
    command's default."""
    problem, _ = problem_args(args)
    if problem:
        return problem
    if args.config:
        named = read_experiment(args.config).get("problem")
        if isinstance(named, str):
            return named
    return getattr(args, "_problem_default", None) or DEFAULT_PROBLEM


def check_problem(config: TrainConfig) -> None:
    """Validate the config's problem parameters without building the problem (cheap: a
    launcher checks them before it starts any process)."""
    from gpp.problems import params_class

    build(params_class(config.problem), config.overrides, where=f" for problem '{config.problem}'")


def learning_argv(args: argparse.Namespace) -> list[str]:
    """The problem, file and learning flags given, as argv for another ``gpp`` command."""
    problem, overrides = problem_args(args)
    if problem is None:
        # A command whose default problem is not the others' (gpp up) names it for them.
        problem = resolved_problem(args)
        problem = None if problem == DEFAULT_PROBLEM else problem
    out = ([problem] if problem else []) + overrides
    if args.config:
        out += ["--config", args.config]
    for name, value in given_learning_flags(args).items():
        out += [flag_name(name), _shown(value)]
    return out


def add_test_args(parser: argparse.ArgumentParser) -> None:
    """The policy test run after training."""
    parser.add_argument(
        "--test-episodes",
        type=int,
        default=TEST_EPISODES,
        help=f"policy-test episodes after training (default {TEST_EPISODES})",
    )
    parser.add_argument(
        "--test-seed",
        type=int,
        default=TEST_SEED,
        help=f"seed of the policy-test episodes (default {TEST_SEED})",
    )
