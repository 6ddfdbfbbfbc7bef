"""The grid runner: every cell of every grid, in one process or in a pool of workers; the
result depends on the config (and its seed) only."""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import inference as inf

from .config import ExperimentConfig
from .episode import Reader, make_text_reader, run_one, structured_reader
from .scenarios import make_scenario, scenario_key
from .statistics import aggregate


@dataclass(frozen=True, slots=True)
class _Task:
    grid: int
    domain: str
    person: int
    form: int


def _run_task(config: ExperimentConfig, task: _Task) -> tuple[_Task, list[dict[str, Any]], float]:
    start = time.perf_counter()
    grid = config.grids[task.grid]
    person = grid.people[task.person]
    form = grid.answer_forms[task.form]
    reader: Reader = make_text_reader(form) if form.free_text else structured_reader
    base = inf.load_domain(task.domain)
    records = []
    for episode in range(grid.episodes):
        scenario = make_scenario(
            base, config.hypotheses, config.seed, episode, grid.objects_per_episode
        )
        for policy in grid.policies:
            record = run_one(
                scenario,
                person,
                policy,
                reader,
                config,
                episode,
                grid.question_kinds,
                grid.candidates,
            )
            records.append(
                {
                    "grid": grid.name,
                    "domain": task.domain,
                    "person": person.name,
                    "answer_form": form.name,
                    "policy": policy.label,
                    **record,
                }
            )
    return task, records, time.perf_counter() - start


def _run_task_star(
    args: tuple[ExperimentConfig, _Task],
) -> tuple[_Task, list[dict[str, Any]], float]:
    return _run_task(*args)


def tasks_of(config: ExperimentConfig) -> list[_Task]:
    return [
        _Task(g, d, p, f)
        for g, grid in enumerate(config.grids)
        for d in grid.domains
        for p in range(len(grid.people))
        for f in range(len(grid.answer_forms))
    ]


def run_experiment(
    config: ExperimentConfig,
    workers: int = 1,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run every cell of every grid; the result depends on the config (and its seed) only."""
    tasks = tasks_of(config)
    results: dict[_Task, list[dict[str, Any]]] = {}
    timings: dict[_Task, float] = {}

    def done(task: _Task, records: list[dict[str, Any]], seconds: float) -> None:
        results[task] = records
        timings[task] = seconds
        if progress is not None:
            grid = config.grids[task.grid]
            progress(
                f"[{len(results)}/{len(tasks)}] {grid.name} {task.domain} "
                f"{grid.people[task.person].name} {grid.answer_forms[task.form].name}: "
                f"{len(records)} episodes in {seconds:.1f} s"
            )

    if workers <= 1:
        for task in tasks:
            done(*_run_task(config, task))
    else:
        context = multiprocessing.get_context("spawn")
        with context.Pool(workers) as pool:
            for item in pool.imap_unordered(_run_task_star, [(config, t) for t in tasks]):
                done(*item)
    episodes = [r for t in tasks for r in results[t]]
    scenarios: dict[str, list[dict[str, Any]]] = {}
    for grid in config.grids:
        for name in grid.domains:
            base = inf.load_domain(name)
            listed = scenarios.setdefault(scenario_key(name, grid.objects_per_episode), [])
            for episode in range(len(listed), grid.episodes):
                scenario = make_scenario(
                    base, config.hypotheses, config.seed, episode, grid.objects_per_episode
                )
                listed.append(scenario.to_json(episode))
    return {
        "cells": aggregate(config, episodes, scenarios),
        "scenarios": scenarios,
        "episodes": episodes,
        "task_seconds": {
            f"{config.grids[t.grid].name}/{t.domain}/{config.grids[t.grid].people[t.person].name}/"
            f"{config.grids[t.grid].answer_forms[t.form].name}": round(s, 2)
            for t, s in timings.items()
        },
    }
