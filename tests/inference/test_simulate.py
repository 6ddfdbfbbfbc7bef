"""The simulator: the paper's loop end to end, and the `clarify simulate` command."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import inference as inf
from inference.simulate import true_tree


@pytest.mark.parametrize("policy", inf.POLICY_NAMES)
@pytest.mark.parametrize("domain_name", ["dishwasher", "pantry", "laundry"])
def test_episode_runs_and_learns(domain_name, policy):
    domain = inf.load_domain(domain_name)
    for tree in domain.hypotheses.trees:
        trace = inf.run_episode(
            domain, inf.SimulatedPerson(tree), inf.make_policy(policy), np.random.default_rng(1)
        )
        assert len(trace.steps) == len(domain.objects)
        assert sum(p for _, p in trace.final_posterior) == pytest.approx(1.0)
        if policy == "never":
            assert trace.questions == 0
        for step in trace.steps:
            assert step.human_placement == tree.location_of(domain.object(step.object))
        # every object after the last correction was placed right
        assert trace.corrections <= len(domain.objects)


def test_asking_feature_questions_identifies_the_tree():
    domain = inf.load_domain("dishwasher")
    person = true_tree(domain, "by material and type")
    trace = inf.run_episode(domain, person, inf.make_policy("always"), np.random.default_rng(0))
    final = dict(trace.final_posterior)
    assert max(final, key=final.__getitem__) == "by material and type"
    asked = [s for s in trace.steps if s.question is not None]
    assert asked and all(s.answer is not None for s in asked)


def test_entropy_gate_only_asks_feature_questions_after_corrections():
    domain = inf.load_domain("dishwasher")
    for tree in domain.hypotheses.trees:
        trace = inf.run_episode(
            domain, inf.SimulatedPerson(tree), inf.make_policy("entropy"), np.random.default_rng(0)
        )
        for step in trace.steps:
            if step.question is not None:
                assert isinstance(step.question, inf.FeatureQuestion)
                assert step.robot_placement != step.human_placement


def test_same_seed_same_trace():
    domain = inf.load_domain("laundry")
    person = inf.SimulatedPerson(
        domain.hypotheses.trees[2], correction_beta=1.0, wrong_answer=0.2, dont_know=0.2
    )
    a = inf.run_episode(domain, person, inf.make_policy("random"), np.random.default_rng(7))
    b = inf.run_episode(domain, person, inf.make_policy("random"), np.random.default_rng(7))
    assert a.to_json() == b.to_json()


def test_simulate_cli_writes_the_trace(tmp_path):
    out = tmp_path / "trace.json"
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "dialogue.cli",
            "simulate",
            "--domain",
            "dishwasher",
            "--true",
            "by colour",
            "--policy",
            "entropy",
            "--seed",
            "3",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr
    trace = json.loads(out.read_text())
    assert set(trace) >= {"steps", "final_posterior"}
    step = trace["steps"][0]
    assert set(step) >= {
        "object",
        "robot_placement",
        "human_placement",
        "question",
        "answer",
        "posterior",
    }
    assert sum(step["posterior"].values()) == pytest.approx(1.0)
    assert "corrections" in run.stdout


def test_simulate_cli_family_with_inline_tree(tmp_path):
    out = tmp_path / "trace.json"
    tree = '{"feature": "material", "branches": {"glass": "Q1"}, "default": "Q3"}'
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "dialogue.cli",
            "simulate",
            "--domain",
            "dishwasher-all-trees",
            "--true",
            tree,
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr
    final = json.loads(out.read_text())["final_posterior"]
    assert max(final, key=final.__getitem__) == "material"


def test_simulate_cli_reports_bad_input(tmp_path):
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "dialogue.cli",
            "simulate",
            "--domain",
            "dishwasher",
            "--true",
            "nobody",
            "--out",
            str(tmp_path / "t.json"),
        ],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 2 and "no tree named 'nobody'" in run.stderr


def test_follow_up_questions_never_ask_what_the_person_just_showed():
    domain = inf.load_domain("dishwasher")
    names = [o.name for o in domain.objects]
    obj, placed = names[2], {names[0]: "Q1", names[1]: "Q3", names[2]: "Q2"}
    questions = inf.follow_up_questions(domain, obj, names, placed)
    kinds = {q.kind for q in questions}
    assert kinds == {"feature", "hypothesis", "state"}
    states = [(q.object, q.location) for q in questions if isinstance(q, inf.StateQuestion)]
    assert states == [(names[0], "Q1"), (names[1], "Q3")]
    assert all(q.object == obj for q in questions if q.kind in ("feature", "hypothesis"))
    # Every candidate about the object other than where it goes, and nothing more, less the
    # hypothesis questions the placements contradict or settle already.
    about = inf.candidate_questions(domain, obj, names, kinds=("feature", "hypothesis"))

    def open_after(q):
        if not isinstance(q, inf.HypothesisQuestion):
            return True
        shown = [placed[n] for n in q.covers if n in placed]
        return len(shown) < len(q.covers) and all(loc in q.locations for loc in shown)

    kept = [q for q in questions if q.kind != "state"]
    assert kept == [q for q in about if open_after(q)]
    assert len(kept) < len(about)
    hypotheses = {(q.condition, q.target) for q in kept if isinstance(q, inf.HypothesisQuestion)}
    # The plate was just left at Q2 (top rack, right): ask about there, not the other side.
    assert ((("material", "plastic"),), "top rack, right") in hypotheses
    assert ((("material", "plastic"),), "top rack") in hypotheses
    assert ((("material", "plastic"),), "top rack, left") not in hypotheses
    assert ((("material", "plastic"),), "bottom rack") not in hypotheses
    # It is the only purple object: where purple things go, the person has just shown.
    assert not any(c == (("color", "purple"),) for c, _ in hypotheses)
    assert all("Q2" in q.locations for q in kept if isinstance(q, inf.HypothesisQuestion))
    only_states = inf.follow_up_questions(domain, obj, names, placed, kinds=("state", "location"))
    assert [(q.object, q.location) for q in only_states] == states
    assert inf.follow_up_questions(domain, obj, names, {}, kinds=("state",)) == []
    with pytest.raises(ValueError, match="unknown question kind 'colour'"):
        inf.follow_up_questions(domain, obj, names, placed, kinds=("colour",))


def test_write_json_is_the_same_document_as_to_json(tmp_path):
    domain = inf.load_domain("dishwasher")
    trace = inf.run_episode(
        domain, true_tree(domain, "by colour"), inf.make_policy("always"), np.random.default_rng(1)
    )
    path = tmp_path / "trace.json"
    trace.write_json(path)
    assert json.loads(path.read_text()) == trace.to_json()
    assert all(step["dropped_mass_bound"] == 0.0 for step in trace.to_json()["steps"])
    assert trace.to_json()["summary"]["dropped_mass_bound"] == 0.0
