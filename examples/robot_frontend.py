"""A robot frontend driving a whole session against a running Clarify server.

    python examples/robot_frontend.py --url http://127.0.0.1:8000

The "person" here is scripted: they want glass items on the top rack and everything else on the
bottom rack, and answer questions in words.
"""

from __future__ import annotations

import argparse

from dialogue.client import ClarifyClient

WANTED = {"glass": "Q1"}  # material -> location; everything else goes to Q3


def wanted_location(features: dict[str, str]) -> str:
    return WANTED.get(features["material"], "Q3")


def run(url: str, api_key: str | None = None) -> dict[str, str]:
    with ClarifyClient(url, api_key=api_key) as api:
        turn = api.create_session("dishwasher")
        sid = turn.session.id
        objects = {o.name: o.features for o in turn.session.domain.objects}
        while not turn.session.done:
            session = turn.session
            if session.pending_question is not None:
                q = session.pending_question
                print(f"robot asks: {q.text}")
                reply = "the material" if q.kind == "feature" else "not sure"
                print(f"person says: {reply}")
                turn = api.answer(sid, text=reply)
                continue
            proposal = session.proposal
            if proposal is None:
                break
            target = wanted_location(objects[proposal.object])
            print(f"robot proposes {proposal.object} -> {proposal.label}")
            if target == proposal.location:
                turn = api.accept(sid, proposal.object)
            else:
                print(f"person moves it to {target}")
                turn = api.correct(sid, proposal.object, target)
        print("final placements:", turn.session.placements)
        return dict(turn.session.placements)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--url", default="http://127.0.0.1:8000")
    parser.add_argument("--api-key", default=None)
    args = parser.parse_args()
    run(args.url, args.api_key)


if __name__ == "__main__":
    main()
