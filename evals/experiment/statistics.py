"""Per-cell statistics: means with 95% intervals, belief and error curves, paired differences
against `never` and between answer forms."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .config import AnswerForm, ExperimentConfig
from .scenarios import scenario_key

EPISODE_METRICS = (
    "corrections",
    "questions",
    "questions_feature",
    "questions_hypothesis",
    "questions_state",
    "questions_location",
    "errors",
    "final_wrong",
    "all_right_after",
    "final_truth_mass",
    "identified",
    "heldout_accuracy",
    "heldout_predictive",
    "effort",
)
RATE_METRICS = frozenset(
    {"final_truth_mass", "identified", "heldout_accuracy", "heldout_predictive"}
)
PAIRED_METRICS = (
    "corrections",
    "questions",
    "errors",
    "effort",
    "heldout_accuracy",
    "final_truth_mass",
)
Z95 = 1.959963984540054


def mean_ci(
    values: Sequence[float], low: float = -math.inf, high: float = math.inf
) -> dict[str, float | None]:
    """Mean, sample standard deviation and the normal 95% interval mean +- 1.96 sd / sqrt(n),
    truncated to the metric's range [low, high] (a rate cannot exceed 1)."""
    x = np.asarray(values, dtype=np.float64)
    n = len(x)
    if n == 0:
        return {"mean": None, "sd": None, "lo": None, "hi": None, "n": 0}
    mean = float(x.mean())
    sd = float(x.std(ddof=1)) if n > 1 else 0.0
    half = Z95 * sd / math.sqrt(n)
    return {
        "mean": round(mean, 6),
        "sd": round(sd, 6),
        "lo": round(max(low, mean - half), 6),
        "hi": round(min(high, mean + half), 6),
        "n": n,
    }


def proportion_ci(successes: int, trials: int) -> dict[str, float | None]:
    """Wilson 95% interval for a pooled proportion (parse accuracy over all answers)."""
    if trials == 0:
        return {"mean": None, "lo": None, "hi": None, "n": 0}
    p = successes / trials
    z2 = Z95 * Z95
    centre = (p + z2 / (2 * trials)) / (1 + z2 / trials)
    half = Z95 * math.sqrt(p * (1 - p) / trials + z2 / (4 * trials * trials)) / (1 + z2 / trials)
    return {
        "mean": round(p, 6),
        "lo": round(max(0.0, centre - half), 6),
        "hi": round(min(1.0, centre + half), 6),
        "n": trials,
    }


def aggregate(
    config: ExperimentConfig,
    episodes: Sequence[dict[str, Any]],
    scenarios: Mapping[str, Sequence[dict[str, Any]]],
) -> list[dict[str, Any]]:
    """Per-cell means with intervals, belief curves, parse accuracy, paired differences."""
    by_cell: dict[tuple[str, str, str, str, str], list[dict[str, Any]]] = {}
    for record in episodes:
        key = (
            record["grid"],
            record["domain"],
            record["person"],
            record["answer_form"],
            record["policy"],
        )
        by_cell.setdefault(key, []).append(record)
    cells = []
    for grid in config.grids:
        for domain in grid.domains:
            skey = scenario_key(domain, grid.objects_per_episode)
            truth_info = [s["truth"] for s in scenarios[skey][: grid.episodes]]
            for person in grid.people:
                for form in grid.answer_forms:
                    base_key = (grid.name, domain, person.name, form.name)
                    never = by_cell.get((*base_key, "never"))
                    for policy in grid.policies:
                        records = by_cell[(*base_key, policy.label)]
                        cell = _cell(base_key, policy.label, records, never, truth_info, form)
                        if len(grid.answer_forms) > 1:
                            # Same episodes, same policy, another answer form: paired.
                            cell["minus_form"] = {
                                other.name: _paired(
                                    records,
                                    by_cell[
                                        (grid.name, domain, person.name, other.name, policy.label)
                                    ],
                                )
                                for other in grid.answer_forms
                                if other.name != form.name
                            }
                        cells.append(cell)
    return cells


def _paired(
    records: Sequence[dict[str, Any]], base_records: Sequence[dict[str, Any]]
) -> dict[str, dict[str, float | None]]:
    """Mean [95% CI] of the per-episode difference `records - base_records` (same episodes)."""
    base = {r["episode"]: r for r in base_records}
    return {
        m: mean_ci(
            [
                float(r["metrics"][m]) - float(base[r["episode"]]["metrics"][m])
                for r in records
                if r["episode"] in base
            ]
        )
        for m in PAIRED_METRICS
    }


def _metric_ci(records: Sequence[dict[str, Any]], metric: str) -> dict[str, float | None]:
    values = [float(r["metrics"][metric]) for r in records]
    if metric in RATE_METRICS:
        return mean_ci(values, 0.0, 1.0)
    return mean_ci(values, 0.0)


def _cell(
    base_key: tuple[str, str, str, str],
    label: str,
    records: Sequence[dict[str, Any]],
    never: Sequence[dict[str, Any]] | None,
    truth_info: Sequence[dict[str, Any]],
    form: AnswerForm,
) -> dict[str, Any]:
    grid, domain, person, form_name = base_key
    metrics = {m: _metric_ci(records, m) for m in EPISODE_METRICS}
    n_steps = max(len(r["steps"]) for r in records)
    curve = []
    for t in range(n_steps + 1):
        values = [
            r["prior_truth_mass"] if t == 0 else r["steps"][t - 1]["truth_mass"]
            for r in records
            if t <= len(r["steps"])
        ]
        curve.append(mean_ci(values, 0.0, 1.0))
    wrong_curve = [
        mean_ci(
            [
                float(r["steps"][t]["robot"] != r["steps"][t]["wanted"])
                for r in records
                if t < len(r["steps"])
            ],
            0.0,
            1.0,
        )
        for t in range(n_steps)
    ]
    cell: dict[str, Any] = {
        "grid": grid,
        "domain": domain,
        "person": person,
        "answer_form": form_name,
        "policy": label,
        "episodes": len(records),
        "metrics": metrics,
        "truth_mass_by_step": curve,
        "wrong_placement_by_step": wrong_curve,
    }
    # Slices by the kind of true preference: hierarchical or flat, and where it came from.
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in records:
        info = truth_info[r["episode"]]
        groups.setdefault("hierarchical" if info["hierarchical"] else "flat", []).append(r)
        groups.setdefault(f"source:{info['source']}", []).append(r)
    cell["by_truth_kind"] = {
        kind: {
            "episodes": len(chosen),
            **{
                m: _metric_ci(chosen, m)
                for m in ("corrections", "questions", "heldout_accuracy", "final_truth_mass")
            },
        }
        for kind, chosen in sorted(groups.items())
    }
    if form.free_text:
        answers = sum(r["metrics"]["questions"] for r in records)
        wrong = sum(r["metrics"]["parse_errors"] for r in records)
        cell["parse_accuracy"] = proportion_ci(answers - wrong, answers)
    if never is not None and label != "never":
        paired = _paired(records, never)
        cell["minus_never"] = paired
        saved = paired["corrections"]["mean"]
        asked = metrics["questions"]["mean"]
        # The answer cost (in corrections) at which asking breaks even on effort.
        cell["break_even_answer_cost"] = (
            round(-saved / asked, 4) if saved is not None and asked else None
        )
    return cell
