"""The grid runner: every cell of every grid, in one process or in a pool of workers; the
result depends on the config (and its seed) only.

The work is cut by world, not by cell: a unit is a run of episodes of one domain (with its
objects per episode), and it plays every grid, person, answer form and policy that uses that
world on each episode's scenario, built once, with its belief states shared (`states.py`). The
records are then put back in the order of the cells.
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import inference as inf

from .config import AnswerForm, ExperimentConfig
from .episode import Reader, make_text_reader, run_one, structured_reader
from .scenarios import make_scenario, scenario_key
from .states import ScenarioStates
from .statistics import aggregate

# Episodes per unit of work: small enough to spread a grid over the workers evenly, large
# enough that sending the config to a worker is nothing beside running the episodes.
EPISODES_PER_UNIT = 10


@dataclass(frozen=True, slots=True)
class _Task:
    """One cell family of the results: a grid's domain, person and answer form (every policy)."""

    grid: int
    domain: str
    person: int
    form: int


@dataclass(frozen=True, slots=True)
class _Unit:
    """What one worker runs: episodes [start, stop) of one world (a domain, and how many
    objects an episode draws), under every grid, person, answer form and policy that uses it.
    The scenario of an episode is built once and its belief states are shared by all of them."""

    domain: str
    objects_per_episode: int | None
    start: int
    stop: int

    @property
    def label(self) -> str:
        return f"{scenario_key(self.domain, self.objects_per_episode)} {self.start}-{self.stop - 1}"


_UnitResult = tuple[_Unit, dict[_Task, list[dict[str, Any]]], list[dict[str, Any]], float]

# Readers are built once per process: the language-model reader loads the model.
_READERS: dict[AnswerForm, Reader] = {}


def _reader(form: AnswerForm) -> Reader:
    if not form.free_text:
        return structured_reader
    if form not in _READERS:
        _READERS[form] = make_text_reader(form)
    return _READERS[form]


def _run_unit(config: ExperimentConfig, unit: _Unit) -> _UnitResult:
    start = time.perf_counter()
    base = inf.load_domain(unit.domain)
    tasks = [
        t
        for t in tasks_of(config)
        if t.domain == unit.domain
        and config.grids[t.grid].objects_per_episode == unit.objects_per_episode
    ]
    records: dict[_Task, list[dict[str, Any]]] = {t: [] for t in tasks}
    scenarios = []
    for episode in range(unit.start, unit.stop):
        scenario = make_scenario(
            base, config.hypotheses, config.seed, episode, unit.objects_per_episode
        )
        states = ScenarioStates(scenario, config.user_model)
        for task in tasks:
            grid = config.grids[task.grid]
            if episode >= grid.episodes:
                continue
            person = grid.people[task.person]
            form = grid.answer_forms[task.form]
            for policy in grid.policies:
                record = run_one(
                    scenario,
                    person,
                    policy,
                    _reader(form),
                    config,
                    episode,
                    grid.question_kinds,
                    grid.candidates,
                    states,
                )
                records[task].append(
                    {
                        "grid": grid.name,
                        "domain": task.domain,
                        "person": person.name,
                        "answer_form": form.name,
                        "policy": policy.label,
                        **record,
                    }
                )
        scenarios.append(scenario.to_json(episode))
    return unit, records, scenarios, time.perf_counter() - start


def _run_unit_star(args: tuple[ExperimentConfig, _Unit]) -> _UnitResult:
    return _run_unit(*args)


def tasks_of(config: ExperimentConfig) -> list[_Task]:
    return [
        _Task(g, d, p, f)
        for g, grid in enumerate(config.grids)
        for d in grid.domains
        for p in range(len(grid.people))
        for f in range(len(grid.answer_forms))
    ]


def units_of(config: ExperimentConfig, chunk: int = EPISODES_PER_UNIT) -> list[_Unit]:
    """The worlds of the config, in the order grids first use them, cut into `chunk` episodes."""
    worlds: dict[tuple[str, int | None], int] = {}
    for grid in config.grids:
        for domain in grid.domains:
            key = (domain, grid.objects_per_episode)
            worlds[key] = max(worlds.get(key, 0), grid.episodes)
    return [
        _Unit(domain, per, start, min(start + chunk, episodes))
        for (domain, per), episodes in worlds.items()
        for start in range(0, episodes, chunk)
    ]


def run_experiment(
    config: ExperimentConfig,
    workers: int = 1,
    progress: Callable[[str], None] | None = None,
    episodes_per_unit: int = EPISODES_PER_UNIT,
) -> dict[str, Any]:
    """Run every cell of every grid; the result depends on the config (and its seed) only, not
    on the workers or the size of the units."""
    units = units_of(config, episodes_per_unit)
    done: dict[_Unit, _UnitResult] = {}

    def finished(result: _UnitResult) -> None:
        unit, records, _, seconds = result
        done[unit] = result
        if progress is not None:
            n = sum(len(r) for r in records.values())
            progress(f"[{len(done)}/{len(units)}] {unit.label}: {n} episodes in {seconds:.1f} s")

    if workers <= 1:
        for unit in units:
            finished(_run_unit(config, unit))
    else:
        context = multiprocessing.get_context("spawn")
        with context.Pool(workers) as pool:
            for result in pool.imap_unordered(_run_unit_star, [(config, u) for u in units]):
                finished(result)
    # The records in the order of the cells, then episodes, then policies.
    episodes = [
        record
        for task in tasks_of(config)
        for unit in units
        if task in done[unit][1]
        for record in done[unit][1][task]
    ]
    scenarios: dict[str, list[dict[str, Any]]] = {}
    for grid in config.grids:
        for name in grid.domains:
            scenarios.setdefault(scenario_key(name, grid.objects_per_episode), [])
    for unit in units:
        scenarios[scenario_key(unit.domain, unit.objects_per_episode)] += done[unit][2]
    return {
        "cells": aggregate(config, episodes, scenarios),
        "scenarios": scenarios,
        "episodes": episodes,
        "unit_seconds": {unit.label: round(done[unit][3], 2) for unit in units},
    }
