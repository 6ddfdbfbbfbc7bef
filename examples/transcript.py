"""Print a whole session with the real model: the questions as worded, the answers as read.

    python examples/transcript.py [--domain dishwasher] [--true "by material and type"]

A scripted person who holds one of the domain's trees gives feedback and answers in free text;
everything goes through the same turns as the service.
"""

from __future__ import annotations

import argparse
import uuid

import inference as inf
from dialogue.sessions import turns
from dialogue.sessions.language import Language
from dialogue.sessions.session import Session, SessionSettings, creation_event

FEATURE_WORDS = {
    "color": "the colour",
    "colour": "the colour",
    "material": "what it's made of",
    "type": "what kind of thing it is",
    "fabric": "the fabric",
    "garment": "the kind of garment",
    "category": "what kind of food it is",
    "packaging": "the packaging",
    "size": "how big it is",
}


def reply_to(session: Session, tree: inf.Tree) -> str:
    domain = session.domain
    if session.pending is not None:
        q = session.pending.question
        value = inf.SimulatedPerson(tree).truthful_value(domain, q)
        if isinstance(q, inf.FeatureQuestion):
            words = [FEATURE_WORDS.get(f, f) for f in q.features if f in value]
            return (
                "none of that, I just like it there"
                if not words
                else "mostly " + " and ".join(words)
            )
        if isinstance(q, inf.LocationQuestion):
            return f"it belongs on the {domain.location(str(value)).label}"
        return "yes, exactly" if value == "yes" else "no, not really"
    assert session.proposal is not None
    obj, robot = session.proposal
    wanted = tree.location_of(domain.object(obj))
    return "looks good" if wanted == robot else f"no, put it on the {domain.location(wanted).label}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--domain", default="dishwasher")
    parser.add_argument("--true", default="by material and type")
    args = parser.parse_args()
    from dialogue.model.torch_backend import load_model

    domain = inf.load_domain(args.domain)
    tree = next(t for t in domain.hypotheses.trees if t.name == args.true)  # type: ignore[union-attr]
    language = Language(load_model())
    first = creation_event(domain, SessionSettings())
    session = Session.replay(uuid.uuid4().hex, [first])
    turn = turns.begin(session)
    while True:
        for event in turn.events:
            if event.type == "answered" and event.payload.get("parse"):
                parse = event.payload["parse"]
                best = max(parse["probabilities"], key=lambda vp: vp[1])
                print(f"        [read as {parse['value']!r}, p = {best[1]:.2f}]")
            if event.type == "corrected":
                print(f"        [correction {event.payload['robot']} -> {event.payload['human']}]")
        for reply in turn.replies:
            print(f"robot:  {reply.text}")
        for event in turn.events:
            if event.type == "asked":
                print(
                    f"        [{event.payload['question']['kind']} question, gain "
                    f"{event.payload['gain']:.2f} nats, worded by {event.payload['path']}]"
                )
        session = turn.session
        if session.done:
            break
        text = reply_to(session, tree)
        print(f"person: {text}")
        turn = turns.chat(session, text, language)
    top = max(session.belief.posterior().items(), key=lambda kv: kv[1])  # type: ignore[attr-defined]
    print(f"belief: {top[0]!r} with p = {top[1]:.3f}; placements {session.placements}")


if __name__ == "__main__":
    main()
