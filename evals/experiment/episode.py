"""One episode: the robot places each object, the person reacts, the policy may ask, the belief
updates; the record logs every step and the episode's metrics."""

from __future__ import annotations

from collections.abc import Hashable, Mapping, Sequence
from functools import partial
from typing import Any, Protocol, overload

import numpy as np

import inference as inf
from inference.codec import answer_value_to_json, question_to_json
from inference.domain import Domain
from inference.evidence import Answer, AnswerValue, Question
from inference.policy import Moment
from inference.questions import QUESTION_KINDS, ScoredQuestion

from ..answer_writer import write_answer
from .config import AnswerForm, CandidateRule, ExperimentConfig, PersonSpec, PolicySpec
from .scenarios import (
    STREAM_ANSWER,
    STREAM_POLICY,
    STREAM_REACT,
    STREAM_WRITER,
    Scenario,
    rng_of,
    stable_id,
)
from .states import BeliefState, ScenarioStates


class _LazyRanking(Sequence[ScoredQuestion]):
    """The ranked candidate questions, computed only when a policy looks at them (and then once
    for every run that reaches the same belief state)."""

    def __init__(self, state: BeliefState, key: Hashable, questions: Sequence[Question]) -> None:
        self._state = state
        self._key = key
        self._questions = questions
        self._ranked: list[ScoredQuestion] | None = None

    @property
    def ranked(self) -> list[ScoredQuestion]:
        if self._ranked is None:
            self._ranked = self._state.ranking(self._key, self._questions)
        return self._ranked

    @property
    def computed(self) -> bool:
        return self._ranked is not None

    @overload
    def __getitem__(self, index: int) -> ScoredQuestion: ...

    @overload
    def __getitem__(self, index: slice) -> Sequence[ScoredQuestion]: ...

    def __getitem__(self, index: int | slice) -> ScoredQuestion | Sequence[ScoredQuestion]:
        return self.ranked[index]

    def __len__(self) -> int:
        return len(self.ranked)


class Reader(Protocol):
    """Turns a person's intended answer into the evidence the robot receives."""

    def __call__(
        self, domain: Domain, question: Question, intended: Answer, rng: np.random.Generator
    ) -> tuple[Answer, dict[str, Any]]: ...


def structured_reader(
    domain: Domain, question: Question, intended: Answer, rng: np.random.Generator
) -> tuple[Answer, dict[str, Any]]:
    return intended, {}


def make_text_reader(form: AnswerForm) -> Reader:
    """Free text: the answer writer phrases the intended answer, the project's parser reads it."""
    from dialogue.parsing import (
        AnswerParser,
        GroundedParser,
        ModelParser,
        ParseContext,
        asked_for,
        to_answer,
    )

    parser: AnswerParser
    if form.parser == "lm":
        # The service's parser: grounding with the fine-tuned model's checks.
        from dialogue.model.torch_backend import load_model, parser_adapter_dir

        parser = ModelParser(load_model(threads=form.threads, adapter=parser_adapter_dir()))
    else:
        parser = GroundedParser()

    def read(
        domain: Domain, question: Question, intended: Answer, rng: np.random.Generator
    ) -> tuple[Answer, dict[str, Any]]:
        written = write_answer(domain, question, intended.value, rng, typo_rate=form.typo_rate)
        obj = domain.object(question.object)
        asked = asked_for(question, domain, question_text(domain, question))
        parsed = parser.parse(written.text, asked, ParseContext.from_domain(domain, obj))
        soft = to_answer(parsed, question)
        answer = soft if form.evidence == "soft" else Answer(question, soft.value)
        log = {
            "text": written.text,
            "style": written.style,
            "parsed": answer_value_to_json(soft.value),
            "parse_ok": _same_reading(intended.value, soft.value),
            "soft": [[answer_value_to_json(val), round(p, 5)] for val, p in soft.soft],
        }
        return answer, log

    return read


def candidate_set(
    domain: Domain,
    name: str,
    order: Sequence[str],
    kinds: Sequence[str],
    rule: CandidateRule,
    placements: Mapping[str, str],
) -> list[Question]:
    """The questions the robot may ask right after the person handled `name`.

    'all': every candidate of `kinds` about `name` (`inference.candidate_questions`).
    'after-feedback': the product's rule, `inference.follow_up_questions` (which the service's
    sessions and the simulator use too).
    """
    if rule == "all":
        return inf.candidate_questions(domain, name, order, kinds)
    return inf.follow_up_questions(domain, name, order, placements, kinds)


def question_text(domain: Domain, question: Question) -> str:
    """The yes/no question as the person hears it ('' for the other kinds: the parser needs no
    wording for them). Hypothesis targets may be location groups ('top rack'), not just ids."""
    labels = {loc.id: loc.label for loc in domain.locations}
    if isinstance(question, inf.StateQuestion):
        return f"Is the {question.object} in the right place at the {labels[question.location]}?"
    if isinstance(question, inf.HypothesisQuestion):
        condition = " ".join(value for _, value in question.condition)
        target = labels.get(question.target, question.target)
        return f"Do {condition} items go to the {target}?"
    return ""


def _same_reading(intended: AnswerValue | None, parsed: AnswerValue | None) -> bool:
    """A parse is right when it reads the intended value; 'unsure' and unclear both say nothing."""
    blank = (None, "unsure")
    if intended in blank or parsed in blank:
        return intended in blank and parsed in blank
    return intended == parsed


def run_one(
    scenario: Scenario,
    person_spec: PersonSpec,
    policy_spec: PolicySpec,
    reader: Reader,
    config: ExperimentConfig,
    episode: int,
    question_kinds: Sequence[str] = QUESTION_KINDS,
    candidates: CandidateRule = "after-feedback",
    states: ScenarioStates | None = None,
) -> dict[str, Any]:
    """One pass over the scenario's objects; returns the episode's record (steps and metrics).

    `states`, the scenario's belief states, may be shared by every run of the scenario: the
    record does not depend on it, only the time it takes.
    """
    if states is None:
        states = ScenarioStates(scenario, config.user_model)
    elif states.scenario is not scenario or states.user_model != config.user_model:
        raise ValueError("the belief states belong to another scenario or user model")
    domain, truth = scenario.domain, scenario.truth
    person = person_spec.person(truth)
    policy = policy_spec.policy()
    pid = stable_id(person_spec.name)
    did = stable_id(domain.name)
    react_rng = rng_of(config.seed, STREAM_REACT, did, episode, pid)
    answer_rng = rng_of(config.seed, STREAM_ANSWER, did, episode, pid)
    writer_rng = rng_of(config.seed, STREAM_WRITER, did, episode, pid)
    policy_rng = rng_of(config.seed, STREAM_POLICY, did, episode, pid)
    state = states.root
    prior_mass = state.truth_mass()
    steps: list[dict[str, Any]] = []
    placements: dict[str, str] = {}
    counts = dict.fromkeys(QUESTION_KINDS, 0)
    corrections = errors = final_wrong = last_wrong = parse_errors = dropped = 0
    effort = 0.0
    for t, name in enumerate(scenario.order, 1):
        obj = domain.object(name)
        wanted = states.wanted[name]
        robot = state.best_location(obj)
        reaction = person.react(domain, obj, robot, react_rng)
        state = state.observe(reaction)
        corrected = isinstance(reaction, inf.Correction)
        moment: Moment = "correction" if corrected else "acceptance"
        final = reaction.human if isinstance(reaction, inf.Correction) else robot
        if corrected:
            corrections += 1
            effort += config.effort.correction
        if robot != wanted:
            errors += 1
            last_wrong = t
        if final != wanted:
            final_wrong += 1
        placements[name] = final
        rule = (name, tuple(question_kinds), candidates, tuple(placements.items()))
        offered = states.candidates(
            rule,
            partial(
                candidate_set, domain, name, scenario.order, question_kinds, candidates, placements
            ),
        )
        ranked = _LazyRanking(state, rule, offered)
        question = policy.choose(state.belief, ranked, moment, policy_rng)
        step: dict[str, Any] = {
            "object": name,
            "wanted": wanted,
            "robot": robot,
            "final": final,
            "corrected": corrected,
        }
        if question is not None:
            gain = next((s.gain for s in ranked if s.question == question), None)
            intended = person.answer(domain, question, answer_rng)
            answer, log = reader(domain, question, intended, writer_rng)
            exact_before = state.belief.dropped_mass_bound() == 0.0
            state = state.observe(answer)
            if exact_before and state.belief.dropped_mass_bound() > 0.0:
                # Past its budget the family engine absorbs an answer approximately and bounds
                # the mass it dropped; the ranking never offers such a question, so this counts
                # answers to questions the policy chose off the ranking. Counted, never silent.
                dropped += 1
                log = {**log, "dropped": True}
            counts[question.kind] += 1
            effort += config.effort.answer_cost(question.kind)
            if log and not log["parse_ok"]:
                parse_errors += 1
            step["question"] = question_to_json(question)
            step["gain"] = None if gain is None else round(gain, 6)
            step["answer"] = {
                "intended": answer_value_to_json(intended.value),
                "truthful": answer_value_to_json(person.truthful_value(domain, question)),
                **log,
            }
        step["entropy"] = round(state.normalized_entropy(), 6)
        step["truth_mass"] = round(state.truth_mass(), 6)
        steps.append(step)
    correct, predictive = state.heldout_scores()
    n_heldout = max(len(scenario.heldout), 1)
    questions = sum(counts.values())
    metrics: dict[str, Any] = {
        "corrections": corrections,
        "questions": questions,
        **{f"questions_{k}": counts[k] for k in QUESTION_KINDS},
        "errors": errors,
        "final_wrong": final_wrong,
        "all_right_after": last_wrong,
        "final_truth_mass": round(state.truth_mass(), 6),
        "identified": int(state.identified()),
        "heldout_accuracy": round(correct / n_heldout, 6),
        "heldout_predictive": round(predictive / n_heldout, 6),
        "effort": round(effort, 6),
        "parse_errors": parse_errors,
        "dropped_answers": dropped,
    }
    return {
        "episode": episode,
        "prior_truth_mass": round(prior_mass, 6),
        "steps": steps,
        "metrics": metrics,
    }
