"""The plots (matplotlib, loaded only here): belief on the truth, error states and the
corrections/questions trade-off by policy, and answer forms per grid."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .config import ExperimentConfig

STYLES = ("-", "--", "-.", ":")


def write_plots(config: ExperimentConfig, cells: Sequence[dict[str, Any]], out: Path) -> list[str]:
    """belief.png and tradeoff.png for the first grid's first person and answer form."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = config.grids[0]
    person, form = grid.people[0].name, grid.answer_forms[0].name
    chosen = [
        c
        for c in cells
        if c["grid"] == grid.name and c["person"] == person and c["answer_form"] == form
    ]
    domains = list(grid.domains)
    colours = plt.get_cmap("tab10")
    labels = [p.label for p in grid.policies]
    written = []

    fig, axes = plt.subplots(1, len(domains), figsize=(4.2 * len(domains), 3.6), squeeze=False)
    for ax, domain in zip(axes[0], domains, strict=True):
        for i, label in enumerate(labels):
            cell = next(c for c in chosen if c["domain"] == domain and c["policy"] == label)
            curve = cell["truth_mass_by_step"]
            steps = np.arange(len(curve))
            mean = np.asarray([s["mean"] for s in curve])
            ax.plot(steps, mean, label=label, color=colours(i % 10), lw=1.6, ls=STYLES[i % 4])
            ax.fill_between(
                steps,
                [s["lo"] for s in curve],
                [s["hi"] for s in curve],
                color=colours(i % 10),
                alpha=0.12,
                lw=0,
            )
        family = "all-trees" in domain
        ax.set_title(domain)
        ax.set_xlabel("objects placed")
        ax.set_ylabel("P(true feature set)" if family else "P(true preference)")
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7, loc="upper left")
    fig.suptitle(f"Belief on the true preference by policy ({person}, {form} answers)")
    fig.tight_layout()
    fig.savefig(out / "belief.png", dpi=120)
    plt.close(fig)
    written.append("belief.png")

    fig, axes = plt.subplots(1, len(domains), figsize=(4.2 * len(domains), 3.6), squeeze=False)
    for ax, domain in zip(axes[0], domains, strict=True):
        for i, label in enumerate(labels):
            cell = next(c for c in chosen if c["domain"] == domain and c["policy"] == label)
            q, corr = cell["metrics"]["questions"], cell["metrics"]["corrections"]
            ax.errorbar(
                q["mean"],
                corr["mean"],
                xerr=[[q["mean"] - q["lo"]], [q["hi"] - q["mean"]]],
                yerr=[[corr["mean"] - corr["lo"]], [corr["hi"] - corr["mean"]]],
                fmt="o",
                color=colours(i % 10),
                label=label,
                capsize=2,
            )
        ax.set_title(domain)
        ax.set_xlabel("questions per episode")
        ax.set_ylabel("corrections per episode")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"Corrections against questions ({person}, {form} answers)")
    fig.tight_layout()
    fig.savefig(out / "tradeoff.png", dpi=120)
    plt.close(fig)
    written.append("tradeoff.png")

    fig, axes = plt.subplots(1, len(domains), figsize=(4.2 * len(domains), 3.6), squeeze=False)
    for ax, domain in zip(axes[0], domains, strict=True):
        for i, label in enumerate(labels):
            cell = next(c for c in chosen if c["domain"] == domain and c["policy"] == label)
            curve = cell["wrong_placement_by_step"]
            steps = np.arange(1, len(curve) + 1)
            ax.plot(
                steps,
                [s["mean"] for s in curve],
                label=label,
                color=colours(i % 10),
                lw=1.6,
                ls=STYLES[i % 4],
            )
        ax.set_title(domain)
        ax.set_xlabel("object number")
        ax.set_ylabel("P(robot's placement is wrong)")
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"Error states by step ({person}, {form} answers)")
    fig.tight_layout()
    fig.savefig(out / "errors.png", dpi=120)
    plt.close(fig)
    written.append("errors.png")

    for grid_spec in config.grids:
        if len(grid_spec.answer_forms) < 2:
            continue
        name = f"answer-forms-{grid_spec.name}.png"
        doms = list(grid_spec.domains)
        fig, axes = plt.subplots(
            1,
            len(doms),
            figsize=(max(4.2, 1.2 * len(grid_spec.policies)) * len(doms), 3.6),
            squeeze=False,
        )
        person0 = grid_spec.people[0].name
        width = 0.8 / len(grid_spec.answer_forms)
        for ax, domain in zip(axes[0], doms, strict=True):
            for j, answer_form in enumerate(grid_spec.answer_forms):
                means, errs = [], []
                for policy in grid_spec.policies:
                    cell = next(
                        c
                        for c in cells
                        if c["grid"] == grid_spec.name
                        and c["domain"] == domain
                        and c["person"] == person0
                        and c["answer_form"] == answer_form.name
                        and c["policy"] == policy.label
                    )
                    stat = cell["metrics"]["final_truth_mass"]
                    means.append(stat["mean"])
                    errs.append([stat["mean"] - stat["lo"], stat["hi"] - stat["mean"]])
                x = (
                    np.arange(len(grid_spec.policies))
                    + (j - (len(grid_spec.answer_forms) - 1) / 2) * width
                )
                ax.bar(
                    x,
                    means,
                    width,
                    yerr=np.asarray(errs).T,
                    capsize=2,
                    label=answer_form.name,
                    color=colours(j % 10),
                )
            ax.set_xticks(np.arange(len(grid_spec.policies)))
            ax.set_xticklabels([p.label for p in grid_spec.policies], rotation=30, fontsize=7)
            ax.set_title(domain)
            ax.set_ylabel("final P(true preference)")
            ax.set_ylim(0, 1)
            ax.grid(alpha=0.3, axis="y")
        axes[0][0].legend(fontsize=7)
        fig.suptitle(f"Answer forms, grid {grid_spec.name} ({person0})")
        fig.tight_layout()
        fig.savefig(out / name, dpi=120)
        plt.close(fig)
        written.append(name)
    return written
