"""The beliefs one scenario reaches, shared by every run of it.

Every run of an episode (each policy, person, answer form and grid on the same world) starts
from the same prior and takes in evidence one item at a time, and runs that have taken in the
same evidence hold the same belief: the policies walk one path until the first of them asks,
`always` and the cheap `eig` gates keep asking the same questions, and the people share the
first steps. A `BeliefState` is one node of that tree of evidence sequences; it computes what a
run asks of its belief (the robot's placement, the ranked questions, the entropy, the mass on
the truth, the held-out scores) once, for every run that passes through it.

Only pure functions of the belief are shared: each run still draws its reactions, answers and
policy choices from its own seeded streams, so a run's record is the one it has alone.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Sequence

import numpy as np

from inference.belief import Belief, FloatArray
from inference.domain import DomainObject
from inference.evidence import Evidence, Question, UserModel
from inference.questions import ScoredQuestion, rank_questions

from .scenarios import Scenario


class _Overflow:
    """Marks evidence the engine could not absorb within its size cap (an OverflowError)."""


_OVERFLOW = _Overflow()


class BeliefState:
    """One belief of a scenario, reached by one sequence of evidence from the prior."""

    __slots__ = (
        "belief",
        "tree",
        "_best",
        "_children",
        "_entropy",
        "_heldout",
        "_identified",
        "_rankings",
        "_truth_mass",
    )

    def __init__(self, belief: Belief, tree: ScenarioStates) -> None:
        self.belief = belief
        self.tree = tree
        self._children: dict[Evidence, BeliefState | _Overflow] = {}
        self._best: dict[str, str] = {}
        self._rankings: dict[Hashable, list[ScoredQuestion]] = {}
        self._entropy: float | None = None
        self._truth_mass: float | None = None
        self._identified: bool | None = None
        self._heldout: tuple[int, float] | None = None

    def observe(self, evidence: Evidence) -> BeliefState:
        """The state after `evidence`; raises OverflowError where `Belief.observe` does."""
        child = self._children.get(evidence)
        if child is None:
            try:
                child = BeliefState(self.belief.observe(evidence), self.tree)
                self.tree.size += 1
            except OverflowError:
                self._children[evidence] = _OVERFLOW
                raise
            self._children[evidence] = child
        if isinstance(child, _Overflow):
            raise OverflowError("the engine could not absorb this evidence (size cap)")
        return child

    def best_location(self, obj: DomainObject) -> str:
        best = self._best.get(obj.name)
        if best is None:
            best = self._best[obj.name] = self.belief.best_location(obj)
        return best

    def ranking(self, key: Hashable, questions: Sequence[Question]) -> list[ScoredQuestion]:
        """`questions` ranked; `key` names them (the same key, the same questions)."""
        ranked = self._rankings.get(key)
        if ranked is None:
            ranked = self._rankings[key] = rank_questions(self.belief, questions)
        return ranked

    def normalized_entropy(self) -> float:
        if self._entropy is None:
            self._entropy = self.belief.normalized_entropy()
        return self._entropy

    def truth_mass(self) -> float:
        if self._truth_mass is None:
            self._truth_mass = self.tree.scenario.truth_mass(self.belief)
        return self._truth_mass

    def identified(self) -> bool:
        if self._identified is None:
            self._identified = self.tree.scenario.identified(self.belief)
        return self._identified

    def heldout_scores(self) -> tuple[int, float]:
        """How many held-out objects the belief places where the truth does, and the sum of the
        probabilities it gives the truth's locations (in held-out order)."""
        if self._heldout is None:
            self._heldout = self.tree.score_heldout(self.tree.scenario.heldout_table(self.belief))
        return self._heldout


class ScenarioStates:
    """The tree of beliefs of one scenario, from its prior, and what every run of it shares."""

    def __init__(self, scenario: Scenario, user_model: UserModel) -> None:
        self.scenario = scenario
        self.user_model = user_model
        self._candidates: dict[Hashable, list[Question]] = {}
        self.size = 1  # belief states reached so far, the prior included
        truth, domain = scenario.truth, scenario.domain
        self.root = BeliefState(scenario.initial_belief(user_model), self)
        self.wanted = {name: truth.location_of(domain.object(name)) for name in scenario.order}
        ids = domain.location_ids
        self._heldout_truth = np.asarray(
            [ids.index(truth.location_of(o)) for o in scenario.heldout], dtype=np.int64
        )

    def candidates(self, key: Hashable, make: Callable[[], list[Question]]) -> list[Question]:
        """The candidate questions `key` names (`make` computes them once): a rule, the object
        just handled and the placements so far, all the rules look at."""
        questions = self._candidates.get(key)
        if questions is None:
            questions = self._candidates[key] = make()
        return questions

    def score_heldout(self, table: FloatArray) -> tuple[int, float]:
        if not len(table):
            return 0, 0.0
        # Belief.best_location's rule: the first location within 1e-12 of the best.
        best = np.argmax(table >= table.max(axis=1, keepdims=True) - 1e-12, axis=1)
        correct = int(np.count_nonzero(best == self._heldout_truth))
        predictive = 0.0
        # summed one by one, in held-out order, as the record always has been
        for p in table[np.arange(len(table)), self._heldout_truth].tolist():
            predictive += p
        return correct, predictive
