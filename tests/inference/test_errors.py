"""Bad domains and bad evidence get clear errors that name the bad value."""

from __future__ import annotations

import json

import pytest

import inference as inf
from tests.conftest import small_domain_json


def test_unknown_object(two_tree_domain):
    belief = inf.initial_belief(two_tree_domain)
    with pytest.raises(inf.EvidenceError, match="unknown object 'green glass'"):
        belief.observe(inf.Correction("green glass", "A", "B"))


def test_unknown_location(two_tree_domain):
    belief = inf.initial_belief(two_tree_domain)
    with pytest.raises(inf.EvidenceError, match="unknown location 'Z'"):
        belief.observe(inf.Correction("red glass", "A", "Z"))
    with pytest.raises(inf.EvidenceError, match="unknown location 'Z'"):
        belief.observe(inf.Acceptance("red glass", "Z"))


def test_correction_to_the_same_location():
    with pytest.raises(inf.EvidenceError, match="both 'A'"):
        inf.Correction("red glass", "A", "A")


def test_feature_answer_naming_an_unoffered_feature():
    q = inf.FeatureQuestion("red glass", ("color",))
    with pytest.raises(inf.EvidenceError, match="did not offer"):
        inf.Answer(q, frozenset({"material"}))


def test_soft_answer_must_be_a_distribution():
    q = inf.StateQuestion("red glass", "A")
    with pytest.raises(inf.EvidenceError, match="sum to 1"):
        inf.Answer(q, None, soft=(("yes", 0.5), ("no", 0.6)))
    with pytest.raises(inf.EvidenceError, match="one of"):
        inf.Answer(q, "maybe")


def test_bad_user_model():
    with pytest.raises(inf.EvidenceError, match="alpha"):
        inf.UserModel(alpha=1.0)
    with pytest.raises(inf.EvidenceError, match="feature_likelihood"):
        inf.UserModel(feature_likelihood="odd")  # type: ignore[arg-type]


def test_errors_share_one_root():
    assert issubclass(inf.DomainError, inf.InferenceError)
    assert issubclass(inf.EvidenceError, inf.InferenceError)


def mutate(path, value):
    data = small_domain_json(
        explicit=[
            {"name": "t", "tree": {"feature": "f0", "branches": {"v00": "L0"}, "default": "L1"}}
        ]
    )
    target = data
    for key in path[:-1]:
        target = target[key]
    if value is KeyError:
        del target[path[-1]]
    else:
        target[path[-1]] = value
    return data


BAD = [
    (("features",), {}, "features", "at least one feature"),
    (("features", "f0"), [], "features.f0", "non-empty list"),
    (("features", "f0"), ["a", "a"], "features.f0", "duplicate values"),
    (("locations",), [{"id": "L0"}], "locations", "2 to 60 locations"),
    (("locations", 1, "id"), "L0", "locations[1].id", "duplicate location id"),
    (("objects", 0, "features", "f0"), "v99", "objects[0].features.f0", "unknown value 'v99'"),
    (("objects", 0, "features", "colour"), "x", "objects[0].features.colour", "unknown feature"),
    (("objects", 1, "name"), "v00 v10 v20", "objects[1].name", "duplicate object name"),
    (
        ("hypotheses", "trees", 0, "tree", "feature"),
        "size",
        "hypotheses.trees[0].tree.feature",
        "unknown feature 'size'",
    ),
    (
        ("hypotheses", "trees", 0, "tree", "default"),
        "L9",
        "hypotheses.trees[0].tree.default",
        "unknown location 'L9'",
    ),
    (
        ("hypotheses", "trees", 0, "tree", "branches"),
        {"v77": "L0"},
        "hypotheses.trees[0].tree.branches.v77",
        "unknown value 'v77'",
    ),
    (
        ("hypotheses", "trees", 0, "tree", "default"),
        KeyError,
        "hypotheses.trees[0].tree",
        "needs a 'default'",
    ),
    (("hypotheses", "trees", 0, "prior"), -1, "hypotheses.trees[0].prior", "positive"),
    (
        ("hypotheses",),
        {"family": "all-trees", "max_features": 9},
        "hypotheses.max_features",
        "from 1 to 3",
    ),
    (("hypotheses",), {"family": "forests"}, "hypotheses.family", "unknown family"),
    (("location_groups",), {"top": ["L7"]}, "location_groups.top[0]", "unknown location"),
    (("colour",), 1, "colour", "unknown key"),
    (("hypotheses",), KeyError, "hypotheses", "must be an object, got nothing (the key is"),
    (("hypotheses",), [], "hypotheses", "must be an object, got an array []"),
    (("locations", 0, "in"), 7, "locations[0].in", "must be a non-empty string, got a number 7"),
    (("locations", 0, "in"), "in the basket", "locations[0].in", "lacks ['place', '0'] of"),
    (("layout",), {"rows": [["L0", "L9"]]}, "layout.rows[0][1]", "unknown location 'L9'"),
    (("layout",), {"rows": [["L0"], ["L0"]]}, "layout.rows[1][0]", "'L0' appears twice"),
    (("layout",), {"rows": [["L0"], []]}, "layout.rows[1]", "non-empty list of location ids"),
    (("layout",), {"order": ["L1"]}, "layout.order", "at least 2 location ids"),
    (("layout",), {"order": ["L0", "L1"], "rows": [["L0"]]}, "layout", "exactly one of"),
    (("layout",), {"grid": [["L0"]]}, "layout.grid", "unknown key 'grid'"),
]


@pytest.mark.parametrize(("path", "value", "where", "problem"), BAD, ids=[b[2] for b in BAD])
def test_malformed_domain_names_file_path_and_problem(tmp_path, path, value, where, problem):
    file = tmp_path / "broken.json"
    file.write_text(json.dumps(mutate(path, value)))
    with pytest.raises(inf.DomainError) as info:
        inf.load_domain(file)
    message = str(info.value)
    assert str(file) in message
    assert f"at {where}:" in message
    assert problem in message


def test_invalid_json_names_line_and_column(tmp_path):
    file = tmp_path / "bad.json"
    file.write_text('{"name": "x",\n  "features": {,}}')
    with pytest.raises(inf.DomainError, match=r"bad\.json: at line 2 column 16: invalid JSON"):
        inf.load_domain(file)


def test_unknown_domain_lists_shipped_ones():
    with pytest.raises(inf.DomainError, match="shipped domains are: .*dishwasher"):
        inf.load_domain("kitchen-sink")


@pytest.mark.parametrize("name", inf.shipped_domain_names())
def test_shipped_domains_load_and_round_trip(name):
    domain = inf.load_domain(name)
    assert inf.parse_domain(inf.domain_to_json(domain)) == domain
    assert len(domain.objects) >= 6


def test_at_least_three_kinds_of_domain_ship():
    assert {"dishwasher", "pantry", "laundry"} <= set(inf.shipped_domain_names())


# ---------------------------------------------------------------- issue 12: no bare Python errors


def test_state_question_with_an_unknown_location_is_a_question_error():
    domain = inf.load_domain("dishwasher")
    belief = inf.initial_belief(domain)
    bad = inf.StateQuestion(domain.objects[0].name, "Q9")
    with pytest.raises(inf.QuestionError, match="unknown location 'Q9'"):
        inf.rank_questions(belief, [bad])
    with pytest.raises(inf.QuestionError, match="unknown location 'Q9'"):
        inf.expected_information_gain(belief, [bad])


def test_a_domain_file_that_is_not_utf8_names_the_file(tmp_path):
    path = tmp_path / "latin1.json"
    text = json.dumps(small_domain_json()).replace('"small"', '"caf\u00e9"')
    path.write_bytes(text.encode("latin-1"))
    with pytest.raises(inf.DomainError, match="latin1.json.*not UTF-8"):
        inf.load_domain(path)


def test_deeply_nested_json_is_a_domain_error(tmp_path):
    path = tmp_path / "deep.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(inf.DomainError, match="deep.json.*nested too deeply"):
        inf.load_domain(path)


def test_the_cli_prints_a_clean_error_for_deep_json(tmp_path, capsys):
    from dialogue import cli

    path = tmp_path / "deep.json"
    path.write_text('{"a":' * 100_000 + "1" + "}" * 100_000)
    out = str(tmp_path / "t.json")
    code = cli.main(["simulate", "--domain", str(path), "--true", "x", "--out", out])
    err = capsys.readouterr().err
    assert code == 2 and "nested too deeply" in err and "Traceback" not in err
    code = cli.main(
        ["simulate", "--domain", "dishwasher-all-trees", "--true", "[" * 100_000, "--out", out]
    )
    err = capsys.readouterr().err
    assert code == 2 and "--true" in err and "Traceback" not in err


def test_a_hand_built_object_with_a_bad_value_is_an_evidence_error():
    for name in ("dishwasher", "dishwasher-all-trees"):
        belief = inf.initial_belief(inf.load_domain(name))
        bad = inf.DomainObject(
            "odd cup", (("color", "plaid"), ("material", "glass"), ("type", "cup"))
        )
        with pytest.raises(inf.EvidenceError, match="'plaid'.*'color'"):
            belief.location_distribution(bad)
        missing = inf.DomainObject("odd cup", (("color", "red"),))
        with pytest.raises(inf.EvidenceError, match="features"):
            belief.best_location(missing)
        shaped = inf.DomainObject("odd cup", {"color": "red"})  # type: ignore[arg-type]
        with pytest.raises(inf.EvidenceError, match="pairs"):
            belief.location_distribution(shaped)


def test_an_unknown_question_kind_is_a_question_error():
    domain = inf.load_domain("dishwasher")
    with pytest.raises(inf.QuestionError, match="unknown question kind 'colour'"):
        inf.candidate_questions(domain, domain.objects[0].name, kinds=("colour",))


def test_too_many_trees_are_refused_before_building(monkeypatch, tmp_path):
    from inference import domain as domain_module

    data = small_domain_json(explicit=[{"name": f"t{i}", "tree": "L0"} for i in range(12)])
    monkeypatch.setattr(domain_module, "MAX_TREES", 10)
    with pytest.raises(inf.DomainError, match=r"hypotheses.trees: at most 10 trees, got 12"):
        inf.parse_domain(data, source="many.json")
    path = tmp_path / "many.json"
    path.write_text(json.dumps(data))
    monkeypatch.setattr(domain_module, "MAX_DOMAIN_BYTES", 100)
    with pytest.raises(inf.DomainError, match="many.json.*more than the limit 100"):
        inf.load_domain(path)


def test_the_tree_limit_is_the_stated_one():
    from inference import domain as domain_module

    assert domain_module.MAX_TREES == 100_000


def test_a_family_too_big_for_the_leaf_budget_is_refused():
    data = small_domain_json(n_values=(2, 2))
    data["features"] = {f"f{i}": [f"v{i}{j}" for j in range(100)] for i in range(4)}
    data["objects"] = [
        {"name": "one", "features": {f"f{i}": f"v{i}0" for i in range(4)}},
    ]
    data["hypotheses"] = {"family": "all-trees", "max_features": 4}
    with pytest.raises(inf.DomainError, match="wide.json.*104060400 leaves.*max_features"):
        inf.parse_domain(data, source="wide.json")
