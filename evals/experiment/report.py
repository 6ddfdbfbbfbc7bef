"""The report: results.json (episodes one per line), results.md (the tables) and the plots."""

from __future__ import annotations

import json
import platform
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from inference.questions import QUESTION_KINDS

from .config import AnswerForm, ExperimentConfig, GridSpec
from .plots import write_plots


def _fmt(stat: Mapping[str, Any], digits: int = 2, percent: bool = False) -> str:
    if not stat or not stat.get("n") or stat.get("mean") is None:
        return "-"
    if percent:
        return f"{stat['mean']:.1%} [{stat['lo']:.1%}, {stat['hi']:.1%}]"
    return f"{stat['mean']:.{digits}f} [{stat['lo']:.{digits}f}, {stat['hi']:.{digits}f}]"


UNSIMULATED = """\
## What this cannot measure

The paper's user-study metrics cannot be simulated: **task completion time** (how long a person
takes to correct, to read and answer a question, to notice a wrong placement) and **user
feedback** (whether questions annoy or reassure). "Effort" here is a configurable cost per
correction and per answer, not a measurement. A user study would need, per step, what
`results.json` logs for the simulation - the object, the robot's placement, the person's final
placement, whether it was a correction, the question and its expected information gain, the
answer (text, parse, probabilities) and the belief on the true preference - plus what only a
study has: timestamps of each placement, correction, question and answer; answer latency;
ratings (e.g. NASA-TLX, a usability scale) and free comments after the session; and the
participant's own statement of their preference, to score the learned one against.
"""


def summary_tables(
    cells: Sequence[dict[str, Any]], grid: GridSpec, person: str, form: str
) -> list[str]:
    """Policy x domain tables (corrections, questions, held-out accuracy) for one grid slice."""
    chosen = {
        (c["policy"], c["domain"]): c
        for c in cells
        if c["grid"] == grid.name and c["person"] == person and c["answer_form"] == form
    }
    lines: list[str] = []
    for title, metric, percent in (
        ("Corrections per episode", "corrections", False),
        ("Questions per episode", "questions", False),
        ("Accuracy on held-out objects", "heldout_accuracy", True),
    ):
        lines += [
            f"**{title}** (grid `{grid.name}`, person `{person}`, answers `{form}`)",
            "",
            "| policy | " + " | ".join(grid.domains) + " |",
            "|---|" + "---|" * len(grid.domains),
        ]
        for policy in grid.policies:
            row = [
                _fmt(chosen[(policy.label, d)]["metrics"][metric], percent=percent)
                for d in grid.domains
            ]
            lines.append(f"| {policy.label} | " + " | ".join(row) + " |")
        lines.append("")
    return lines


def _form_comparison(
    chosen: Sequence[dict[str, Any]], grid: GridSpec, form: AnswerForm
) -> list[str]:
    """Paired per-episode differences of this answer form against the grid's other forms."""
    others = [f.name for f in grid.answer_forms if f.name != form.name]
    header = ["domain", "policy"] + [
        f"{what} vs {o}" for o in others for what in ("d corr", "d truth", "d held-out")
    ]
    lines = [
        f"**`{form.name}` minus the other answer forms** (paired by episode)",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
    ]
    for c in chosen:
        if c["policy"] == "never":
            continue
        row = [c["domain"], c["policy"]]
        for o in others:
            d = c["minus_form"][o]
            row += [
                _fmt(d["corrections"]),
                _fmt(d["final_truth_mass"]),
                _fmt(d["heldout_accuracy"], 3),
            ]
        lines.append("| " + " | ".join(row) + " |")
    return [*lines, ""]


def write_markdown(config: ExperimentConfig, cells: Sequence[dict[str, Any]], path: Path) -> None:
    lines = [
        f"# Experiment `{config.name}`",
        "",
        config.description or "",
        "",
        f"Seed {config.seed}. Each cell: mean [95% CI] over its episodes (normal interval, "
        "mean +- 1.96 sd/sqrt(n)). *corr*: corrections per episode; *q*: questions per episode; "
        "*err*: wrong placements before correction (error states); *right after*: the step "
        "after which every placement was right; *truth*: final posterior mass on the true "
        "preference (explicit spaces) or on its feature set (tree family); *held-out*: accuracy "
        "of the learned preference on objects never seen in the episode; *effort*: "
        f"{config.effort.correction:g} per correction + "
        + ", ".join(f"{c:g} per {k} answer" for k, c in config.effort.answer)
        + "; *d corr*: paired difference in corrections against `never`; *break-even*: the "
        "cost of one answer, in corrections, at which asking saves as much effort as it costs "
        "(corrections saved / questions asked).",
        "",
    ]
    for grid in config.grids:
        for person in grid.people:
            for form in grid.answer_forms:
                chosen = [
                    c
                    for c in cells
                    if c["grid"] == grid.name
                    and c["person"] == person.name
                    and c["answer_form"] == form.name
                ]
                lines += [
                    f"## Grid `{grid.name}`, person `{person.name}`, answers `{form.name}`",
                    "",
                    f"{grid.episodes} episodes per cell. Person: "
                    + ", ".join(f"{k} {v}" for k, v in person.to_json().items() if k != "name")
                    + f". Answers: {json.dumps(form.to_json())}. Objects per episode: "
                    + (
                        "the domain's own"
                        if grid.objects_per_episode is None
                        else f"{grid.objects_per_episode} drawn from the feature-value pool"
                    )
                    + f". Question kinds: {', '.join(grid.question_kinds)}"
                    + f" (candidates: {grid.candidates}).",
                    "",
                    *summary_tables(cells, grid, person.name, form.name),
                    "**All metrics**",
                    "",
                ]
                header = [
                    "domain",
                    "policy",
                    "corr",
                    "q",
                    "err",
                    "right after",
                    "truth",
                    "held-out",
                    "effort",
                    "d corr",
                    "break-even",
                ]
                if form.free_text:
                    header.append("parse acc")
                lines.append("| " + " | ".join(header) + " |")
                lines.append("|" + "---|" * len(header))
                for c in chosen:
                    m = c["metrics"]
                    row = [
                        c["domain"],
                        c["policy"],
                        _fmt(m["corrections"]),
                        _fmt(m["questions"]),
                        _fmt(m["errors"]),
                        _fmt(m["all_right_after"]),
                        _fmt(m["final_truth_mass"]),
                        _fmt(m["heldout_accuracy"], percent=True),
                        _fmt(m["effort"]),
                        _fmt(c.get("minus_never", {}).get("corrections", {})),
                        "-"
                        if c.get("break_even_answer_cost") is None
                        else f"{c['break_even_answer_cost']:.2f}",
                    ]
                    if form.free_text:
                        row.append(_fmt(c["parse_accuracy"], percent=True))
                    lines.append("| " + " | ".join(row) + " |")
                lines.append("")
                if form.free_text and len(grid.answer_forms) > 1:
                    lines += _form_comparison(chosen, grid, form)
    lines += [
        "## Questions by kind",
        "",
        "| grid | domain | person | answers | policy | feature | hypothesis | state | location |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for c in cells:
        m = c["metrics"]
        lines.append(
            f"| {c['grid']} | {c['domain']} | {c['person']} | {c['answer_form']} | "
            f"{c['policy']} | "
            + " | ".join(f"{m[f'questions_{k}']['mean']:.2f}" for k in QUESTION_KINDS)
            + " |"
        )
    lines += ["", UNSIMULATED]
    path.write_text("\n".join(lines).rstrip() + "\n", encoding="utf-8")


def write_results(config: ExperimentConfig, result: Mapping[str, Any], out: Path) -> None:
    """results.json (episodes one per line), results.md and the plots."""
    out.mkdir(parents=True, exist_ok=True)
    head = {
        "experiment": config.name,
        "config": config.to_json(),
        "environment": {
            "python": platform.python_version(),
            "numpy": np.__version__,
        },
        "not_simulated": ["task completion time", "user feedback"],
        "cells": result["cells"],
        "scenarios": result["scenarios"],
    }
    text = json.dumps(head, indent=1, allow_nan=False)
    episodes = ",\n".join(
        json.dumps(e, separators=(",", ":"), allow_nan=False) for e in result["episodes"]
    )
    (out / "results.json").write_text(
        text[:-2] + ',\n "episodes": [\n' + episodes + "\n ]\n}\n", encoding="utf-8"
    )
    write_markdown(config, result["cells"], out / "results.md")
    write_plots(config, result["cells"], out)
