"""The experiment runner: end to end on a reduced grid, the properties that hold whatever the
noise (metrics in range, reproducible with a seed, `never` asks nothing), and config errors."""

from __future__ import annotations

import copy
import json
import math
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import inference as inf
from evals import experiment as ex
from evals.experiment.states import ScenarioStates
from inference.latent import LocationOf

EVALS = resources.files("evals")

# A reduced copy of the quick grid: two domains (one explicit, the family), every policy kind,
# structured and free-text (grounded parser) answers, a second grid with sampled objects.
SMALL: dict[str, Any] = {
    "name": "test",
    "seed": 3,
    "episodes": 3,
    "domains": ["pantry", "dishwasher-all-trees"],
    "hypotheses": {"explicit_size": 12},
    "people": [
        {
            "name": "noisy",
            "correction_beta": 3.0,
            "skip_correction": 0.2,
            "wrong_answer": 0.2,
            "dont_know": 0.2,
        }
    ],
    "policies": [
        {"name": "never"},
        {"name": "always"},
        {"name": "entropy", "threshold": 0.3},
        {"name": "eig", "cost": 0.05},
        {"name": "eig", "cost": 0.5},
        {"name": "random"},
    ],
    "answer_forms": [
        {"name": "structured"},
        {"name": "text-soft", "parser": "grounded"},
        {"name": "text-top", "parser": "grounded", "evidence": "top"},
    ],
    "grids": [
        {"name": "main", "answer_forms": ["structured", "text-soft", "text-top"]},
        {
            "name": "sampled",
            "domains": ["laundry"],
            "objects_per_episode": 5,
            "policies": ["never", "eig@0.05"],
            "answer_forms": ["structured"],
            "question_kinds": ["feature", "state", "location"],
            "candidates": "all",
        },
    ],
}


def _write_config(path: Path, data: dict[str, Any]) -> Path:
    path.write_text(json.dumps(data), encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def small_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    root = tmp_path_factory.mktemp("experiment")
    config = _write_config(root / "small.json", SMALL)
    out = root / "out"
    assert ex.main(["--config", str(config), "--out", str(out), "--quiet"]) == 0
    return out, json.loads((out / "results.json").read_text(encoding="utf-8"))


def test_shipped_configs_validate_and_cover_the_grid():
    for name in ("quick-experiment.json", "full-experiment.json"):
        config = ex.parse_config(json.loads((EVALS / name).read_text(encoding="utf-8")), name)
        main = config.grids[0]
        assert set(main.domains) == set(inf.shipped_domain_names())
        kinds = [p.kind for p in main.policies]
        assert set(kinds) == set(inf.POLICY_NAMES)
        assert kinds.count("eig") >= 2
        assert any(f.free_text for g in config.grids for f in g.answer_forms)
    full = ex.load_config(Path(str(EVALS / "full-experiment.json")))
    assert all(g.episodes >= 200 for g in full.grids)
    quick = ex.load_config(Path(str(EVALS / "quick-experiment.json")))
    # CI has no language model: the quick grid reads free text with the grounded parser only.
    assert {f.parser for g in quick.grids for f in g.answer_forms} <= {None, "grounded"}
    lm = ex.load_config(Path(str(EVALS / "free-text-lm-experiment.json")))
    (grid,) = lm.grids
    assert {f.parser for f in grid.answer_forms} == {None, "lm"}
    assert {f.evidence for f in grid.answer_forms if f.free_text} == {"soft", "top"}


def test_run_writes_every_file(small_run):
    out, results = small_run
    for name in ("results.json", "results.md", "belief.png", "tradeoff.png", "timing.json"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0
    assert (out / "belief.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    n_cells = 2 * 3 * 6 + 1 * 1 * 2
    assert len(results["cells"]) == n_cells
    assert len(results["episodes"]) == n_cells * 3
    md = (out / "results.md").read_text(encoding="utf-8")
    assert "| pantry | eig@0.05 |" in md and "task completion time" in md


def test_metrics_are_in_range(small_run):
    _, results = small_run
    for record in results["episodes"]:
        m = record["metrics"]
        n = len(record["steps"])
        for key in ("final_truth_mass", "heldout_accuracy", "heldout_predictive"):
            assert 0.0 <= m[key] <= 1.0, key
        assert m["identified"] in (0, 1)
        for key in ("corrections", "errors", "final_wrong", "questions", "effort"):
            assert m[key] >= 0, key
        assert 0 <= m["all_right_after"] <= n
        assert m["corrections"] <= n and m["errors"] <= n and m["final_wrong"] <= n
        assert m["questions"] == sum(m[f"questions_{k}"] for k in inf.questions.QUESTION_KINDS)
        assert m["questions"] <= n
        assert 0 <= m["parse_errors"] <= m["questions"]
        assert 0.0 <= record["prior_truth_mass"] <= 1.0
        for step in record["steps"]:
            assert 0.0 <= step["truth_mass"] <= 1.0
            assert 0.0 <= step["entropy"] <= 1.0
            assert step["corrected"] == (step["final"] != step["robot"]) or not step["corrected"]
        wrong = [t for t, s in enumerate(record["steps"], 1) if s["robot"] != s["wanted"]]
        assert m["all_right_after"] == (wrong[-1] if wrong else 0)
        assert m["errors"] == len(wrong)
    for cell in results["cells"]:
        for stat in cell["metrics"].values():
            assert stat["lo"] <= stat["mean"] <= stat["hi"]
        for point in cell["truth_mass_by_step"]:
            assert 0.0 <= point["lo"] <= point["mean"] <= point["hi"] <= 1.0


def test_never_asks_nothing_and_always_asks_every_step(small_run):
    _, results = small_run
    for record in results["episodes"]:
        if record["policy"] == "never":
            assert record["metrics"]["questions"] == 0
            assert all("question" not in s for s in record["steps"])
        if record["policy"] == "always":
            assert record["metrics"]["questions"] == len(record["steps"])


def test_policies_of_an_episode_share_its_world(small_run):
    """Pairing: every policy and answer form of episode i sees the same truth and order."""
    _, results = small_run
    worlds: dict[tuple[str, str, int], set[tuple[str, ...]]] = {}
    for record in results["episodes"]:
        key = (record["grid"], record["domain"], record["episode"])
        worlds.setdefault(key, set()).add(tuple(s["object"] for s in record["steps"]))
    assert all(len(orders) == 1 for orders in worlds.values())
    never = {
        (r["grid"], r["domain"], r["episode"], r["answer_form"]): r["metrics"]
        for r in results["episodes"]
        if r["policy"] == "never"
    }
    # Without questions the answer form cannot matter.
    for (grid, domain, episode, _), metrics in never.items():
        assert metrics == never[(grid, domain, episode, "structured")]


def test_paired_comparisons(small_run):
    _, results = small_run
    for cell in results["cells"]:
        if cell["grid"] != "main":
            continue
        assert set(cell["minus_form"]) == {"structured", "text-soft", "text-top"} - {
            cell["answer_form"]
        }
        if cell["policy"] == "never":
            # nothing asked, so the answer form cannot matter: every paired difference is 0
            for diffs in cell["minus_form"].values():
                assert all(stat["mean"] == 0.0 for stat in diffs.values())
            assert "minus_never" not in cell
        else:
            saved = cell["minus_never"]["corrections"]["mean"]
            asked = cell["metrics"]["questions"]["mean"]
            if asked:
                assert cell["break_even_answer_cost"] == pytest.approx(-saved / asked, abs=1e-4)


def test_free_text_answers_are_logged_with_their_parse(small_run):
    _, results = small_run
    texts = [
        s["answer"]
        for r in results["episodes"]
        if r["answer_form"] != "structured"
        for s in r["steps"]
        if "answer" in s
    ]
    assert texts
    for answer in texts:
        assert answer["text"] and isinstance(answer["parse_ok"], bool)
        assert math.isclose(sum(p for _, p in answer["soft"]), 1.0, abs_tol=1e-3)


def test_same_seed_same_results_whatever_the_workers(small_run, tmp_path):
    out, _ = small_run
    config = _write_config(tmp_path / "small.json", SMALL)
    again = tmp_path / "again"
    assert ex.main(["--config", str(config), "--out", str(again), "--workers", "2", "--quiet"]) == 0
    assert (again / "results.json").read_bytes() == (out / "results.json").read_bytes()
    assert (again / "results.md").read_bytes() == (out / "results.md").read_bytes()


def test_units_of_any_size_give_the_same_results():
    config = ex.parse_config({**SMALL, "episodes": 2})
    one = ex.run_experiment(config, episodes_per_unit=1)
    whole = ex.run_experiment(config, episodes_per_unit=100)
    for key in ("cells", "scenarios", "episodes"):
        assert one[key] == whole[key], key
    assert len(one["unit_seconds"]) == 2 * len(whole["unit_seconds"])


@pytest.mark.parametrize("name", ["pantry", "dishwasher-all-trees"])
def test_shared_belief_states_change_no_record(name):
    """Every policy and person of an episode on one tree of belief states, against each run on
    its own: the same records, and the shared tree holds fewer states than the runs visit."""
    config = ex.parse_config(SMALL)
    scenario = ex.make_scenario(inf.load_domain(name), config.hypotheses, config.seed, 1)
    shared = ScenarioStates(scenario, config.user_model)
    grid = config.grids[0]
    people = [*grid.people, ex.PersonSpec("exact")]
    visited = 0
    for person in people:
        for policy in grid.policies:
            alone = ex.run_one(scenario, person, policy, ex.structured_reader, config, 1)
            together = ex.run_one(
                scenario, person, policy, ex.structured_reader, config, 1, states=shared
            )
            assert together == alone, (person.name, policy.label)
            visited += 1 + sum(1 + ("answer" in s) for s in alone["steps"])
    assert 1 < shared.size < visited
    other = ex.make_scenario(inf.load_domain(name), config.hypotheses, config.seed, 2)
    reader, policy = ex.structured_reader, grid.policies[0]
    with pytest.raises(ValueError, match="another scenario"):
        ex.run_one(other, people[0], policy, reader, config, 2, states=shared)


def test_another_seed_gives_other_worlds():
    domain = inf.load_domain("laundry")
    spec = ex.HypothesisSpec(explicit_size=30)
    orders = {ex.make_scenario(domain, spec, seed, 0).order for seed in range(5)}
    assert len(orders) > 1


@pytest.mark.parametrize("name", ["dishwasher", "laundry", "dishwasher-all-trees"])
def test_scenarios(name):
    base = inf.load_domain(name)
    spec = ex.HypothesisSpec(explicit_size=40)
    hierarchical = 0
    for episode in range(20):
        s = ex.make_scenario(base, spec, 7, episode)
        assert s == ex.make_scenario(base, spec, 7, episode)
        assert sorted(s.order) == sorted(o.name for o in base.objects)
        seen = {o.features for o in s.domain.objects}
        assert not any(o.features in seen for o in s.heldout)
        assert len(s.heldout) + len(seen) == len(list(base.all_objects()))
        belief = s.initial_belief(inf.UserModel())
        assert 0.0 < s.truth_mass(belief) <= 1.0
        if isinstance(s.domain.hypotheses, inf.ExplicitSpace):
            assert len(s.domain.hypotheses.trees) == 40
            assert s.truth in s.domain.hypotheses.trees
            assert s.equivalent[s.domain.hypotheses.trees.index(s.truth)]
        else:
            assert s.subset_index >= 0  # K = 3 covers every tree over three features
        hierarchical += s.hierarchical
    assert hierarchical > 0


def test_sampled_objects_are_drawn_from_the_pool():
    base = inf.load_domain("pantry")
    s = ex.make_scenario(base, ex.HypothesisSpec(explicit_size=10), 0, 1, objects_per_episode=9)
    assert len(s.order) == 9 == len(set(s.order))
    assert len(s.heldout) == len(list(base.all_objects())) - 9
    with pytest.raises(ex.ConfigError, match="exceeds"):
        ex.make_scenario(base, ex.HypothesisSpec(), 0, 1, objects_per_episode=10_000)


def test_location_table_matches_predict_on_a_coupled_family_belief():
    base = inf.load_domain("dishwasher-all-trees")
    s = ex.make_scenario(base, ex.HypothesisSpec(), 0, 2)
    belief = s.initial_belief(inf.UserModel())
    first = s.order[0]
    hypothesis = [
        q
        for q in inf.candidate_questions(s.domain, first, s.order)
        if isinstance(q, inf.HypothesisQuestion)
    ]
    belief = belief.observe(inf.Correction(first, "Q1", "Q2"))
    belief = belief.observe(inf.Answer(hypothesis[0], "yes")).observe(
        inf.Answer(hypothesis[-1], "no")
    )
    assert isinstance(belief, inf.FamilyBelief) and belief.coupled
    objects = s.heldout[:40]
    expected = np.stack([belief.predict(LocationOf(o)) for o in objects])
    np.testing.assert_allclose(ex.location_table(belief, objects), expected, atol=1e-12)
    np.testing.assert_allclose(s.heldout_table(belief)[:40], expected, atol=1e-12)


def _coupled_family_scenario() -> tuple[ex.Scenario, inf.FamilyBelief]:
    base = inf.load_domain("dishwasher-all-trees")
    s = ex.make_scenario(base, ex.HypothesisSpec(), 0, 2)
    first = s.order[0]
    hypothesis = [
        q
        for q in inf.candidate_questions(s.domain, first, s.order)
        if isinstance(q, inf.HypothesisQuestion)
    ]
    belief = s.initial_belief(inf.UserModel()).observe(inf.Correction(first, "Q1", "Q2"))
    belief = belief.observe(inf.Answer(hypothesis[0], "yes")).observe(
        inf.Answer(hypothesis[-1], "no")
    )
    assert isinstance(belief, inf.FamilyBelief) and belief.coupled
    return s, belief


def test_heldout_table_is_the_engines_table_on_a_coupled_family():
    s, belief = _coupled_family_scenario()
    one_by_one = np.stack([belief.predict(LocationOf(o)) for o in s.heldout])
    np.testing.assert_allclose(ex.location_table(belief, s.heldout), one_by_one, atol=1e-12)
    np.testing.assert_allclose(s.heldout_table(belief), one_by_one, atol=1e-12)


def test_explicit_heldout_table_matches_predict():
    base = inf.load_domain("dishwasher")
    s = ex.make_scenario(base, ex.HypothesisSpec(explicit_size=25), 0, 4)
    belief = s.initial_belief(inf.UserModel()).observe(inf.Correction(s.order[0], "Q1", "Q3"))
    expected = np.stack([belief.predict(LocationOf(o)) for o in s.heldout])
    np.testing.assert_allclose(s.heldout_table(belief), expected, atol=1e-12)


def test_random_trees_are_valid_and_varied():
    domain = inf.load_domain("dishwasher")
    rng = np.random.default_rng(0)
    trees = [ex.random_tree(domain, rng, 3, 0.5, f"t{i}") for i in range(50)]
    for tree in trees:
        parsed = inf.parse_tree(domain, tree.to_json())  # the domain-file rules hold
        assert all(parsed.location_of(o) == tree.location_of(o) for o in domain.all_objects())
    depths = {ex.tree_depth(t.root) for t in trees}
    assert 1 in depths and max(depths) >= 2


def test_prior_trees_split_on_their_subset_everywhere():
    domain = inf.load_domain("dishwasher-all-trees")
    rng = np.random.default_rng(1)
    for _ in range(20):
        tree = ex.prior_tree(domain, rng, "p")
        sets = {tree.relevant_features(o) for o in domain.all_objects()}
        assert len(sets) == 1


def test_after_feedback_never_asks_what_the_person_just_showed():
    domain = inf.load_domain("dishwasher")
    order = [o.name for o in domain.objects]
    placements = {order[0]: "Q1", order[1]: "Q3"}
    after = ex.candidate_set(
        domain, order[1], order, inf.questions.QUESTION_KINDS, "after-feedback", placements
    )
    assert not any(isinstance(q, inf.LocationQuestion) for q in after)
    states = [q for q in after if isinstance(q, inf.StateQuestion)]
    assert states == [inf.StateQuestion(order[0], "Q1")]
    assert all(q.object == order[1] for q in after if not isinstance(q, inf.StateQuestion))
    everything = ex.candidate_set(
        domain, order[1], order, inf.questions.QUESTION_KINDS, "all", placements
    )
    assert everything == inf.candidate_questions(domain, order[1], order)


def test_mean_ci_known_values():
    stat = ex.mean_ci([1.0, 2.0, 3.0])
    assert stat["mean"] == 2.0 and stat["sd"] == 1.0
    assert stat["lo"] == pytest.approx(2 - 1.959964 / math.sqrt(3), abs=1e-5)
    assert ex.mean_ci([0.9, 1.0], 0.0, 1.0)["hi"] == 1.0
    assert ex.mean_ci([])["mean"] is None
    p = ex.proportion_ci(8, 10)
    assert p["lo"] == pytest.approx(0.4902, abs=1e-3) and p["hi"] == pytest.approx(0.9433, abs=1e-3)


def test_top_parse_mode_drops_the_probabilities():
    domain = inf.load_domain("dishwasher")
    question = inf.FeatureQuestion("red glass cup", domain.feature_names)
    intended = inf.Answer(question, frozenset({"material"}))
    rng = np.random.default_rng(0)
    soft, log = ex.make_text_reader(ex.AnswerForm("s", "grounded", "soft"))(
        domain, question, intended, rng
    )
    top, _ = ex.make_text_reader(ex.AnswerForm("t", "grounded", "top"))(
        domain, question, intended, np.random.default_rng(0)
    )
    assert soft.soft and not top.soft and top.value == soft.value
    assert log["text"] and isinstance(log["parse_ok"], bool)


def test_hypothesis_questions_about_location_groups_can_be_read():
    domain = inf.load_domain("dishwasher")
    group_questions = [
        q
        for q in inf.candidate_questions(domain, "red glass cup")
        if isinstance(q, inf.HypothesisQuestion) and q.target not in domain.location_ids
    ]
    assert group_questions
    reader = ex.make_text_reader(ex.AnswerForm("s", "grounded"))
    answer, _ = reader(
        domain, group_questions[0], inf.Answer(group_questions[0], "yes"), np.random.default_rng(0)
    )
    assert answer.question == group_questions[0]


def _bad(path: str, value: Any) -> dict[str, Any]:
    data = copy.deepcopy(SMALL)
    keys = path.split(".")
    node: Any = data
    for key in keys[:-1]:
        node = node[int(key)] if key.isdigit() else node.setdefault(key, {})
    last = keys[-1]
    node[int(last) if last.isdigit() else last] = value
    return data


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        (_bad("episodes", 0), "episodes: must be an integer >= 1, got 0"),
        (_bad("seed", -1), "seed"),
        (_bad("bogus", 1), "bogus: unknown key"),
        (_bad("domains", ["kitchen"]), "domains[0]: must be one of"),
        (_bad("policies.0.name", "sometimes"), "policies[0].name: must be one of"),
        (_bad("policies.3.cost", -1), "policies[3].cost: must be a number >= 0"),
        (_bad("policies.0.cost", 0.1), "policies[0].cost: only the 'eig' policy"),
        (_bad("people.0.skip_correction", 1.5), "people[0].skip_correction"),
        (_bad("people.0.correction_beta", "high"), "people[0].correction_beta"),
        (_bad("answer_forms.1.parser", "gpt"), "answer_forms[1].parser: must be one of"),
        (_bad("answer_forms.0.evidence", "soft"), "answer_forms[0].evidence: needs a 'parser'"),
        (_bad("grids.0.policies", ["eig@9"]), "grids[0].policies[0]: names no policy"),
        (_bad("grids.1.question_kinds", ["why"]), "grids[1].question_kinds[0]"),
        (_bad("grids.1.candidates", "some"), "grids[1].candidates: must be one of"),
        (_bad("grids.1.episodes", 2.5), "grids[1].episodes"),
        (_bad("user_model.alpha", 1.0), "user_model.alpha"),
        (_bad("hypotheses.explicit_size", 1), "hypotheses.explicit_size"),
        ({**SMALL, "effort": {"answer": {"feature": 1.0}}}, "effort.answer: must give a cost"),
        ({**SMALL, "policies": [{"name": "never"}, {"name": "never"}]}, "duplicate name"),
        ({**SMALL, "grids": []}, "grids: must hold at least one grid"),
        ([], "<top>: must be an object"),
    ],
)
def test_config_errors_name_the_key_and_value(data, needle):
    with pytest.raises(ex.ConfigError) as info:
        ex.parse_config(data, "bad.json")
    assert needle in str(info.value)
    assert str(info.value).startswith("bad.json: ")


def test_main_reports_bad_files(tmp_path, capsys):
    broken = tmp_path / "broken.json"
    broken.write_text("{", encoding="utf-8")
    assert ex.main(["--config", str(broken), "--out", str(tmp_path / "o")]) == 2
    assert "invalid JSON" in capsys.readouterr().err
    missing = tmp_path / "missing.json"
    assert ex.main(["--config", str(missing), "--out", str(tmp_path / "o")]) == 2
    assert "cannot read config" in capsys.readouterr().err
    bad = _write_config(tmp_path / "bad.json", _bad("episodes", 0))
    assert ex.main(["--config", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "episodes" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_top_level_defaults_are_checked_even_when_every_grid_overrides_them():
    data = {**SMALL, "episodes": 0, "grids": [{"name": "a", "episodes": 2}]}
    with pytest.raises(ex.ConfigError, match=r"^bad.json: episodes: must be an integer >= 1"):
        ex.parse_config(data, "bad.json")


def test_a_grid_inherits_what_it_leaves_out_and_overrides_what_it_sets():
    data = {
        **SMALL,
        "objects_per_episode": 4,
        "grids": [{"name": "a"}, {"objects_per_episode": None}],
    }
    first, second = ex.parse_config(data).grids
    assert (first.name, first.objects_per_episode, first.episodes) == ("a", 4, 3)
    assert (second.name, second.objects_per_episode) == ("grid1", None)
    assert [p.label for p in first.policies] == [p.label for p in second.policies]
