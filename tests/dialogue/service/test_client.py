"""The typed client and the shipped example, against the real server process."""

from __future__ import annotations

import pytest

from dialogue.client import ClarifyAPIError, ClarifyClient
from examples.robot_frontend import run, wanted_location
from tests.server_process import ServerProcess


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    proc = ServerProcess(tmp_path_factory.mktemp("client") / "client.db")
    proc.start()
    yield proc
    proc.stop()


def test_example_drives_a_whole_session(server):
    placements = run(server.url)
    with ClarifyClient(server.url) as api:
        domain = api.sessions()[0]
        assert domain.event_count > 8
    from inference import load_domain

    dishwasher = load_domain("dishwasher")
    for name, loc in placements.items():
        assert loc == wanted_location(dishwasher.object(name).as_dict())
    assert len(placements) == len(dishwasher.objects)


def test_client_methods_and_errors(server):
    with ClarifyClient(server.url) as api:
        turn = api.create_session("pantry", policy="always")
        sid = turn.session.id
        proposal = api.proposal(sid)
        assert proposal.object == turn.session.proposal.object
        assert api.questions(sid)[0].gain >= api.questions(sid)[-1].gain
        other = next(loc.id for loc in turn.session.domain.locations if loc.id != proposal.location)
        turn = api.correct(sid, proposal.object, other)
        assert turn.session.pending_question is not None
        with pytest.raises(ClarifyAPIError) as info:
            api.accept(sid, proposal.object)
        assert info.value.status == 409
        turn = api.answer(sid, text="the size")
        assert sum(b.probability for b in api.belief(sid).bars) == pytest.approx(1.0)
        assert [e.seq for e in api.events(sid)] == list(range(1, turn.session.event_count + 1))
        api.delete(sid)
        with pytest.raises(ClarifyAPIError) as info:
            api.session(sid)
        assert info.value.status == 404
    with ClarifyClient("http://127.0.0.1:9") as dead, pytest.raises(ClarifyAPIError) as info:
        dead.sessions()
    assert info.value.status == 0
