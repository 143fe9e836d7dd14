"""Caps on what the learner keeps per publisher, per missed source and per liveliness token.

Forged ids and forged publishers (bench/soak.py's hostile bursts; any fleet identity can
declare publishers and tokens) must not grow the learner's memory or its stats: each
structure keyed by them is capped, and what a cap refuses or forgets is counted under
``capped`` in the stats. Unit tests of the logic with stand-ins for Zenoh's samples; the
live-process soak is bench/soak.py.
"""

from types import SimpleNamespace

import pytest
import zenoh

from fleet_wire.protocol import Keys
from gpp.train import build_learner, make_config, make_problem
from learner_service.dedup import SequenceTracker
from learner_service.ingest import OTHER, SOURCES_PER_ACTOR
from learner_service.service import LearnerService, LearnerSettings

RUN = "caps"
KEYS = Keys(RUN)
MAX_ACTORS = 3


@pytest.fixture
def service():
    config = make_config(
        {"problem": "vrp", "overrides": {"n": 2, "m": 2}, "learner": "smdp_q", "episodes": 10**9}
    )
    problem = make_problem(config.problem, config.overrides)
    learner = build_learner(config, problem, problem.n_states, problem.n_actions)
    settings = LearnerSettings(run=RUN, test_episodes=5, quiet=True, max_actors=MAX_ACTORS)
    return LearnerService(config, problem, learner, settings, session=None)


def source(eid: int) -> SimpleNamespace:
    return SimpleNamespace(zid="forged", eid=eid)


def transition_sample(eid: int, actor: int) -> SimpleNamespace:
    return SimpleNamespace(
        source_info=SimpleNamespace(source_id=source(eid)), key_expr=KEYS.transitions(actor)
    )


class Channel:
    """A handler's try_recv over a fixed list."""

    def __init__(self, items):
        self.items = list(items)

    def try_recv(self):
        return self.items.pop(0) if self.items else None


def token(ident, kind=zenoh.SampleKind.PUT) -> SimpleNamespace:
    return SimpleNamespace(key_expr=KEYS.alive("actor", ident), kind=kind)


def test_publishers_remembered_are_capped_oldest_forgotten(service):
    ingest = service.ingest
    cap = SOURCES_PER_ACTOR * MAX_ACTORS
    assert ingest.max_sources == cap
    for eid in range(5 * cap):  # a new publisher per forged batch, each on a new id
        ingest.note_source(transition_sample(eid, 10**5 + eid))
    assert len(ingest._sources) == cap
    assert ingest.capped["sources_forgotten"] == 4 * cap
    # The newest are kept (a live actor's publisher is the recent one), and still name
    # their actor in miss reports.
    newest = 5 * cap - 1
    assert ingest._sources[f"forged/{newest}"] == str(10**5 + newest)
    assert "forged/0" not in ingest._sources
    ingest.note_source(transition_sample(newest, 10**5 + newest))  # known: nothing forgotten
    assert ingest.capped["sources_forgotten"] == 4 * cap


def test_missed_names_are_capped_and_nothing_missed_goes_uncounted(service):
    ingest = service.ingest
    ingest.note_source(transition_sample(0, 0))  # a real actor's publisher
    total = 0
    for eid in range(40):  # misses from publishers nobody ever saw a sample of
        ingest.count_miss(SimpleNamespace(source=source(1000 + eid), nb=2))
        total += 2
    ingest.count_miss(SimpleNamespace(source=source(0), nb=5))  # the real actor, late
    total += 5
    names = set(ingest.zenoh_missed)
    assert len(names) <= ingest.max_missed_names + 1, names  # + OTHER
    assert OTHER in names
    assert sum(ingest.zenoh_missed.values()) == total
    assert ingest.capped["missed_names"] == 40 + 1 - ingest.max_missed_names
    assert ingest.delivery()["capped"] == dict(ingest.capped)


def test_liveliness_set_is_capped_and_frees_on_leave(service):
    forged = [token(10**6 + i) for i in range(10)]
    service.alive_sub = Channel(forged)
    service._poll_liveliness()
    assert len(service.live) == MAX_ACTORS
    assert service.ingest.capped["live_refused"] == 10 - MAX_ACTORS
    # A token that leaves frees its slot for the next one (a real actor that restarts).
    gone = next(iter(service.live))
    service.alive_sub = Channel([token(gone, zenoh.SampleKind.DELETE), token("0")])
    service._poll_liveliness()
    assert "0" in service.live and gone not in service.live
    assert len(service.live) == MAX_ACTORS
    # Tokens already in the set are not refused again (Zenoh re-delivers on history).
    service.alive_sub = Channel([token("0")])
    service._poll_liveliness()
    assert service.ingest.capped["live_refused"] == 10 - MAX_ACTORS


def test_tracked_actor_ids_are_capped():
    tracker = SequenceTracker(max_actors=MAX_ACTORS)
    verdicts = [tracker.admit(10**5 + a, 0, 0) for a in range(10)]
    assert verdicts.count("new") == MAX_ACTORS
    assert verdicts.count("actor_cap") == 10 - MAX_ACTORS
    assert tracker.tracked_actors == MAX_ACTORS and len(tracker.acks()) == MAX_ACTORS


def test_learner_session_has_no_shared_memory_unless_configured(tmp_path):
    # Zenoh's default maps a 16 MiB pool per peer session in the learner, and kept the
    # pools of SIGKILLed actors (learner_service/cli.py, learner_zenoh_config).
    import argparse
    import json

    from learner_service.cli import _add_args, learner_zenoh_config

    p = argparse.ArgumentParser()
    _add_args(p)
    conf = learner_zenoh_config(p.parse_args(["--run", RUN]))
    assert json.loads(conf.get_json("transport/shared_memory/enabled")) is False
    own = tmp_path / "zenoh.json5"
    own.write_text("{ transport: { shared_memory: { enabled: true } } }")
    conf = learner_zenoh_config(
        p.parse_args(["--run", RUN, "--zenoh-config", str(own), "--insecure"])
    )
    assert json.loads(conf.get_json("transport/shared_memory/enabled")) is True
