"""What each records version can answer (History.has), and the readers' rules following it, not the version."""

import msgspec
import pytest
from conftest import RECORDINGS

from geomav.analysis.audit import audit
from geomav.analysis.check import check
from geomav.analysis.history import Capabilities, History, load
from geomav.analysis.results import summarize
from geomav.bus.links import Blake2bLinkModel, LinkModel
from geomav.core.geometry import counter_triples, pcg64_triples
from geomav.present.plots import _on_course

pytestmark = pytest.mark.fast

# version: inliers, counter_draws, flights, decision_inputs, exits, message_ids, timing, reply_ids (each
# golden's spawner from 6 on wrote its exits, but v11's, killed)
EXPECTED = {
    1: (False, False, False, False, False, False, False, False),
    2: (True, False, False, False, False, False, False, False),
    3: (True, True, False, False, False, False, False, False),
    4: (True, True, True, True, False, False, False, False),
    5: (True, True, True, True, False, False, False, False),
    6: (True, True, True, True, True, False, False, False),
    7: (True, True, True, True, True, True, False, False),
    8: (True, True, True, True, True, True, False, False),
    9: (True, True, True, True, True, True, False, False),
    10: (True, True, True, True, True, True, True, False),
    11: (True, True, True, True, False, True, True, True),  # recovered: its spawner died before it wrote the exits
}


def golden(version: int) -> History:
    return load(RECORDINGS / f"golden-v{version}.mcap")


def without(history: History, **off: bool) -> History:
    """The history with some capabilities taken away, as if its recording could not answer them."""
    history.has = msgspec.structs.replace(history.has, **dict.fromkeys(off, False))
    return history


@pytest.mark.parametrize("version", sorted(EXPECTED))
def test_each_golden_can_answer_what_its_records_version_recorded(version):
    history = golden(version)
    assert history.records_version == version
    assert msgspec.structs.astuple(history.has) == EXPECTED[version]


def test_a_recording_whose_spawner_wrote_no_exits_does_not_say_how_processes_ended():
    assert not Capabilities.of(9, exits=False).exits and Capabilities.of(9, exits=True).exits
    assert not Capabilities.of(5, exits=True).exits
    history = msgspec.structs.replace(golden(6), exits=[])
    assert not history.has.exits and history.survivors() == {0, 1, 2, 4, 5}  # the agents that finished


def test_survivors_exited_cleanly_where_the_recording_says_how_processes_ended():
    history = golden(6)
    t, first = history.exits[0]
    assert first.agent == 0 and first.code == 0 and 0 in history.survivors()
    failed = msgspec.structs.replace(history, exits=[(t, msgspec.structs.replace(first, code=1)), *history.exits[1:]])
    assert failed.has.exits and 0 not in failed.survivors()


@pytest.mark.parametrize("version", [3, 4])
def test_reached_is_counted_as_the_run_counted_it(version):
    """A MAV wrong at one step but at the destination in the end reached it where MAVs flew; before,
    it was lost."""
    history = golden(version)
    world = history.world
    last, wrong = len(world.steps), (1e6, 1e6)
    adopted = {step: {0: world.waypoints[step], 1: world.waypoints[step]} for step in range(1, last + 1)}
    adopted[1][0] = wrong
    final = {0: world.waypoints[last], 1: world.waypoints[last], 2: wrong}
    expected = {0, 1} if history.has.flights else {1}
    assert history.reached_from(adopted, final) == expected
    assert without(history, flights=True).reached_from(adopted, final) == {1}  # the capability decides, not the version


def test_reached_of_a_recording_without_flights_is_the_agents_right_at_every_step():
    history = golden(3)
    correct = history.correct()
    always = set(range(history.world.n)).intersection(*correct.values())
    assert history.reached() == always and len(history.reached()) == summarize(history).reached
    flown = golden(4)
    assert flown.reached() == {a for a, at in flown.final().items()
                               if flown.world.is_waypoint(len(flown.world.steps), at)}


def test_the_schedule_has_flights_only_where_the_mavs_flew():
    flown = golden(4).schedule(1.0)
    assert any(flown.flights_s) and flown.home_s > 0
    grounded = without(golden(4), flights=True).schedule(1.0)
    assert not any(grounded.flights_s) and grounded.home_s == 0
    assert not any(golden(3).schedule(1.0).flights_s)


@pytest.mark.parametrize("version, model, sampler", [(2, Blake2bLinkModel, pcg64_triples),
                                                     (3, LinkModel, counter_triples)])
def test_the_draws_are_those_the_run_made(version, model, sampler):
    history = golden(version)
    assert type(history.medium(history.params.faults)) is model and history.sampler is sampler


def test_received_records_named_by_id_get_their_messages_back():
    history = golden(7)
    named = [r for _, r in history.received if r.id is not None]
    assert named and all(r.message is not None for r in named)


def test_the_audit_compares_inliers_only_where_the_recording_names_them():
    history = golden(2)
    t, d = history.decisions[0]
    history.decisions[0] = (t, msgspec.structs.replace(d, inliers=d.inliers[1:]))
    assert [f.what for f in audit(history).findings] == ["inliers"]
    assert audit(without(history, inliers=True)).ok


def test_the_audit_checks_a_decisions_inputs_only_where_the_recording_holds_them():
    history = golden(4)
    t, d = history.decisions[0]
    history.decisions[0] = (t, msgspec.structs.replace(d, voter=not d.voter))
    assert [f.what for f in audit(history).findings] == ["voter"]
    assert audit(without(history, decision_inputs=True)).ok


def test_without_flights_every_mav_searched_the_true_area():
    """The checker's agreement and the result's on-course count ask whether MAVs flew, not which version."""
    assert all(s.on_course is None for s in summarize(golden(3)).steps)  # what they searched is not recorded
    assert [s.on_course for s in summarize(golden(4)).steps] == [4, 0]
    assert all(s.on_course is None for s in summarize(without(golden(4), flights=True)).steps)
    assert check(golden(4)).agreement == {1: 1.0, 2: None}  # at step 2 no MAV searched the true area
    assert check(without(golden(4), flights=True)).agreement == {1: 1.0, 2: 0.0}  # every honest MAV counts


def test_the_map_takes_a_mav_off_course_after_a_wrong_waypoint_where_no_area_is_recorded():
    history = golden(4)
    assert 0 not in history.correct()[1]  # agent 0 adopted a wrong waypoint at step 1
    at = next(i for i, (_, d) in enumerate(history.decisions) if (d.agent, d.step) == (0, 2))
    t, d = history.decisions[at]
    history.decisions[at] = (t, msgspec.structs.replace(d, area="true area"))  # and yet searched the true area
    assert _on_course(history)(0, 2)
    assert not _on_course(without(history, flights=True))(0, 2)
    assert _on_course(history)(0, 1) and not _on_course(history)(0, 3)  # the step after the last: the destination
