"""`clarify experiment`: asking versus not asking, measured over a grid of simulated people.

    python -m evals.experiment --config evals/quick-experiment.json --out runs/quick [--workers N]

The seed paper proposes comparing a robot that asks clarification questions with one that does
not, by task efficiency and error states, and reports no results. This runs that comparison with
simulated people over a grid

    grid x domain x person (noise) x answer form x policy x episode

and writes to the output folder:

- `results.json`: the config, every scenario (true preference, object order), per-cell
  aggregates with 95% confidence intervals, paired differences against `never`, per-step
  belief curves, and every episode step by step (object, placement, correction, question,
  answer text and parse, belief on the truth);
- `results.md`: the tables;
- `belief.png` (belief on the true preference over steps, by policy, one panel per domain, as
  the paper's Figures 6 and 8), `errors.png` (P(wrong placement) by step), `tradeoff.png`
  (corrections against questions per policy), all for the first grid's first person and answer
  form, and `answer-forms-<grid>.png` for every grid with several answer forms;
- `timing.json`: wall-clock time (kept out of `results.json`, which a seed fully determines).

`python -m evals.experiment.bench` times the grid (CPU per turn and per episode) on a fraction
of a config's episodes and estimates the whole config's wall time.

Modules: `config` (the specs), `schema` (the config file, pydantic), `scenarios` (each episode's
world), `states` (the belief states every run of a scenario shares), `episode` (one run),
`grid` (the runner and its workers), `statistics`, `report` (results.json, results.md),
`plots`, `cli`, `bench`.

Design choices (documented in evals/RESULTS.md):

- **True preferences.** An explicit domain ships 5-6 trees, too few to draw "many" true
  preferences from. Each episode's hypothesis space is therefore the domain's trees plus random
  trees over its features (seeded), `hypotheses.explicit_size` in all, and the truth is drawn
  uniformly from that space. Random trees always split at the root and split again below with
  `hypotheses.split_probability` per level, on a feature not used above, so different branches
  test different features (hierarchical preferences). On the tree family the truth is drawn from
  the family's own prior (a feature subset by prior, then each leaf's location uniformly) with
  probability `hypotheses.family_prior_share`, else as a random hierarchical tree.
- **Belief on the truth.** Explicit spaces: the posterior mass of every tree that places every
  possible object (the full feature-value pool) where the truth does. The family: the posterior
  of the feature subset the true tree uses (the exact tree's mass is a product over hundreds of
  never-observed leaves, ~0 by construction, and says nothing).
- **Pairing.** Episode i of a domain has the same truth, object order and person noise streams
  under every policy and answer form, so differences between policies are paired.
- **Held-out objects.** Every feature-value combination not among the episode's objects; the
  learned preference is the robot's `best_location` after the episode.
- **Candidate questions.** The robot asks right after the person handled an object. By default
  (`candidates: "after-feedback"`) it follows the product's loop (`dialogue/session.py`): never
  where that object goes or whether it is right where the person just left it, but feature and
  hypothesis questions about it and state questions about the other objects placed so far.
  `candidates: "all"` offers every candidate about the object (`inference.candidate_questions`).
"""

from __future__ import annotations

from .cli import build_arg_parser, main
from .config import (
    AnswerForm,
    ConfigError,
    EffortSpec,
    ExperimentConfig,
    GridSpec,
    HypothesisSpec,
    PersonSpec,
    PolicySpec,
)
from .episode import candidate_set, make_text_reader, question_text, run_one, structured_reader
from .grid import run_experiment, tasks_of
from .plots import write_plots
from .report import summary_tables, write_markdown, write_results
from .scenarios import (
    Scenario,
    location_table,
    make_scenario,
    prior_tree,
    random_tree,
    tree_depth,
)
from .schema import load_config, parse_config
from .statistics import aggregate, mean_ci, proportion_ci

__all__ = [
    "AnswerForm",
    "ConfigError",
    "EffortSpec",
    "ExperimentConfig",
    "GridSpec",
    "HypothesisSpec",
    "PersonSpec",
    "PolicySpec",
    "Scenario",
    "aggregate",
    "build_arg_parser",
    "candidate_set",
    "load_config",
    "location_table",
    "main",
    "make_scenario",
    "make_text_reader",
    "mean_ci",
    "parse_config",
    "prior_tree",
    "proportion_ci",
    "question_text",
    "random_tree",
    "run_experiment",
    "run_one",
    "structured_reader",
    "summary_tables",
    "tasks_of",
    "tree_depth",
    "write_markdown",
    "write_plots",
    "write_results",
]
