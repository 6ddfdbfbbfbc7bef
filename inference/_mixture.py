"""Hypothesis answers on the tree family, kept as an exact partition of one subset's trees.

Given a feature subset the leaves are independent a priori, and corrections factorise per leaf.
An answer to "do all of these go to G?" couples the leaves it covers. Its likelihood,
a * [all in G] + b * [some leaf outside G], is split into disjoint events: "every covered leaf in
G" and, for each covered leaf i, "the leaves before i in G, leaf i outside G". Each event is a
*component*: one allowed-location bitmask per touched leaf. The components of a subset partition
its trees, so the posterior is a mixture with disjoint supports and entropies stay exact.

A `Block` holds the components of one subset as arrays: `masks[c, t]` is the allowed-location
bitmask of touched leaf `t` under component `c`, `logw[c]` the component's log-likelihood from the
answers. The budget (`MAX_COMPONENTS` per subset, `MAX_CELLS` mask cells per subset) bounds both
the memory and the time of every update; `split_counts` tells beforehand, exactly, how many
components an answer would leave, so a caller can refuse or prune before building them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
MaskArray = npt.NDArray[np.integer]

# Budget per subset: at most this many components, and at most this many mask cells (components
# x touched leaves). Measured on the 245-object dishwasher family (busy 2-core machine): an
# update at the cap, posterior and entropy included, takes at most about 15 ms, and a block holds
# at most 128 KiB of uint8 masks (1 MiB past 8 locations) plus its float64 log masses.
MAX_COMPONENTS = 1024
MAX_CELLS = 1 << 17


def mask_dtype(n_locations: int) -> np.dtype[np.integer]:
    return np.dtype(np.uint8) if n_locations <= 8 else np.dtype(np.int64)


@dataclass(frozen=True, slots=True, eq=False)
class Block:
    """The components of one subset; an unrestricted subset has no touched leaf, one component."""

    touched: IntArray  # (T,) global leaf ids, sorted
    masks: MaskArray  # (C, T)
    logw: FloatArray  # (C,)

    @property
    def size(self) -> int:
        return int(self.logw.shape[0])

    @property
    def restricted(self) -> bool:
        return bool(self.touched.shape[0] > 0)


def unrestricted(n_locations: int) -> Block:
    return Block(
        np.zeros(0, dtype=np.int64),
        np.zeros((1, 0), dtype=mask_dtype(n_locations)),
        np.zeros(1),
    )


def empty(n_locations: int) -> Block:
    """No component at all (no ghost yet)."""
    return Block(
        np.zeros(0, dtype=np.int64), np.zeros((0, 0), dtype=mask_dtype(n_locations)), np.zeros(0)
    )


def _widen(block: Block, leaves: IntArray, all_mask: int) -> tuple[IntArray, MaskArray, IntArray]:
    """The block's masks over touched | leaves (new columns unrestricted), and leaves' columns."""
    touched = np.union1d(block.touched, leaves).astype(np.int64)
    if touched.shape[0] == block.touched.shape[0]:
        masks = block.masks
    else:
        masks = np.full((block.size, touched.shape[0]), all_mask, dtype=block.masks.dtype)
        masks[:, np.searchsorted(touched, block.touched)] = block.masks
    return touched, masks, np.searchsorted(touched, leaves).astype(np.int64)


def _branch_table(
    masks: MaskArray, cols: IntArray, inside: int, outside: int
) -> npt.NDArray[np.bool_]:
    """valid[c, 0]: component c's true branch is non-empty; valid[c, 1 + i]: its false branch i."""
    covered = masks[:, cols]
    can_in = (covered & inside) != 0
    can_out = (covered & outside) != 0
    before_in = np.logical_and.accumulate(can_in, axis=1)
    prefix = np.concatenate([np.ones((masks.shape[0], 1), dtype=bool), before_in[:, :-1]], axis=1)
    return np.concatenate([before_in[:, -1:], prefix & can_out], axis=1)


def split_counts(block: Block, leaves: IntArray, inside: int, all_mask: int) -> IntArray:
    """Per component, how many components it becomes after the answer (exact)."""
    if leaves.shape[0] == 0:
        return np.ones(block.size, dtype=np.int64)
    covered = _covered(block, leaves, all_mask)
    can_in = (covered & inside) != 0
    can_out = (covered & (all_mask & ~inside)) != 0
    before_in = np.logical_and.accumulate(can_in, axis=1)
    counts = before_in[:, -1].astype(np.int64) + can_out[:, 0]
    counts += (before_in[:, :-1] & can_out[:, 1:]).sum(axis=1)
    return np.asarray(counts, dtype=np.int64)


def fits(block: Block, leaves: IntArray, inside: int, all_mask: int) -> bool:
    """Whether the answer's split stays within the budget without dropping anything."""
    n_leaves = leaves.shape[0]
    if n_leaves == 0:
        return True
    if block.size * (1 + n_leaves) <= capacity(block.touched.shape[0] + n_leaves):
        return True  # the crude bound suffices: no need to count
    width = np.union1d(block.touched, leaves).shape[0]
    total = int(split_counts(block, leaves, inside, all_mask).sum())
    return total <= MAX_COMPONENTS and total * width <= MAX_CELLS


def capacity(width: int) -> int:
    return max(1, min(MAX_COMPONENTS, MAX_CELLS // max(width, 1)))


def split(
    block: Block, leaves: IntArray, inside: int, all_mask: int, log_true: float, log_false: float
) -> Block:
    """The block after the answer, exactly (callers keep it within budget beforehand)."""
    if leaves.shape[0] == 0:
        return Block(block.touched, block.masks, block.logw + log_true)
    touched, masks, cols = _widen(block, leaves, all_mask)
    outside = all_mask & ~inside
    valid = _branch_table(masks, cols, inside, outside)
    n_leaves = cols.shape[0]
    # pattern[b] is ANDed into a component's masks for branch b (0: true, 1 + i: false i).
    pattern = np.full((1 + n_leaves, touched.shape[0]), all_mask, dtype=masks.dtype)
    pattern[0, cols] = inside
    lower = np.tril(np.ones((n_leaves, n_leaves), dtype=bool), k=-1)
    rows, cols_in = np.nonzero(lower)
    pattern[1 + rows, cols[cols_in]] = inside
    pattern[1 + np.arange(n_leaves), cols] = outside
    comp, branch = np.nonzero(valid)
    new_masks = masks[comp] & pattern[branch]
    new_logw = block.logw[comp] + np.where(branch == 0, log_true, log_false)
    return Block(touched, np.ascontiguousarray(new_masks), new_logw)


def keep(block: Block, chosen: IntArray) -> Block:
    return Block(block.touched, block.masks[chosen], block.logw[chosen])


def merge_into(
    ghosts: Block, extra: Block, cap: int, all_mask: int, leaf_probabilities: FloatArray
) -> Block:
    """`ghosts` plus `extra` (both only bound dropped mass), merged down to at most `cap` rows.

    Past the cap the rows go down to half of it, so that merging is rare: the more probable
    half of those is kept as is, the other rows are sorted by their masks and OR-ed in runs of
    neighbours: the union of restrictions is a superset of each event, so a
    merged row's mass stays an upper bound under every later per-leaf likelihood.
    """
    touched = np.union1d(ghosts.touched, extra.touched).astype(np.int64)
    masks = np.full((ghosts.size + extra.size, touched.shape[0]), all_mask, ghosts.masks.dtype)
    masks[: ghosts.size, np.searchsorted(touched, ghosts.touched)] = ghosts.masks
    masks[ghosts.size :, np.searchsorted(touched, extra.touched)] = extra.masks
    merged = Block(touched, masks, np.concatenate([ghosts.logw, extra.logw]))
    if merged.size <= cap:
        return merged
    evidence, _ = log_evidence(merged, leaf_probabilities)
    order = np.argsort(-evidence, kind="stable")
    target = max(2, cap // 2)
    n_top = target // 2
    top, rest = order[:n_top], order[n_top:]
    rest = rest[np.lexsort(merged.masks[rest].T[::-1])] if merged.masks.shape[1] else rest
    starts = np.linspace(0, rest.shape[0], target - n_top, endpoint=False).astype(np.int64)
    starts = np.unique(starts)
    unions = np.bitwise_or.reduceat(merged.masks[rest], starts, axis=0)
    shift = float(merged.logw[rest].max())
    logw = shift + np.log(np.add.reduceat(np.exp(merged.logw[rest] - shift), starts))
    return Block(
        touched,
        np.concatenate([merged.masks[top], unions]),
        np.concatenate([merged.logw[top], logw]),
    )


def _tables(p: FloatArray, masks: MaskArray) -> tuple[FloatArray, FloatArray, IntArray]:
    """0/1 location rows of the masks in use, the mass of each leaf under each, cell indices."""
    n_locations = p.shape[1]
    if masks.dtype == np.uint8:
        uniq = np.arange(1 << n_locations)
        index = masks.astype(np.int64)
    else:
        uniq, inverse = np.unique(masks, return_inverse=True)
        index = inverse.reshape(masks.shape).astype(np.int64)
    bits = ((uniq.astype(np.int64)[:, None] >> np.arange(n_locations)) & 1).astype(np.float64)
    return bits, p @ bits.T, index


def gather(table: FloatArray, index: IntArray) -> FloatArray:
    """out[c, t] = table[t, index[c, t]]: one flat `take`, faster than fancy indexing."""
    n_touched, width = table.shape
    flat = index + (np.arange(n_touched, dtype=np.int64) * width)[None, :]
    return np.asarray(np.take(table.ravel(), flat), dtype=np.float64)


def log_evidence(block: Block, leaf_probabilities: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Per component, log(weight x restricted mass of its touched leaves); and the (C, T) log
    masses themselves."""
    p = leaf_probabilities[block.touched]
    _, mass_by_mask, index = _tables(p, block.masks)
    with np.errstate(divide="ignore"):
        log_table = np.log(mass_by_mask)
    if index.size:
        log_mass = gather(log_table, index)
    else:
        log_mass = np.zeros(index.shape)
    return np.asarray(block.logw + log_mass.sum(axis=1), dtype=np.float64), log_mass


@dataclass(frozen=True, slots=True, eq=False)
class BlockEvidence:
    component_log_evidence: FloatArray  # (C,)
    log_mix: float  # log sum of the above: the subset's evidence factor from the answers
    responsibilities: FloatArray  # (C,)
    log_mass: FloatArray  # (C, T)


def block_evidence(block: Block, leaf_probabilities: FloatArray) -> BlockEvidence:
    comp, log_mass = log_evidence(block, leaf_probabilities)
    top = float(np.max(comp))
    weights = np.exp(comp - top)
    total = float(weights.sum())
    return BlockEvidence(comp, top + math.log(total), weights / total, log_mass)


@dataclass(frozen=True, slots=True, eq=False)
class BlockStats:
    marginals: FloatArray  # (T, L) location posterior of each touched leaf
    entropy: float  # H(components) + sum_c r_c (change in touched-leaf entropy)


def block_stats(block: Block, ev: BlockEvidence, leaf_probabilities: FloatArray) -> BlockStats:
    p = leaf_probabilities[block.touched]  # (T, L)
    n_touched = p.shape[0]
    bits, mass_by_mask, index = _tables(p, block.masks)
    r = ev.responsibilities
    # Per (touched leaf, mask): the responsibility sitting on that restriction.
    n_masks = bits.shape[0]
    keys = (np.arange(n_touched)[None, :] * n_masks + index).ravel()
    on_mask = np.bincount(
        keys, weights=np.repeat(r, n_touched), minlength=n_touched * n_masks
    ).reshape(n_touched, n_masks)
    positive = mass_by_mask > 0
    safe = np.where(positive, mass_by_mask, 1.0)
    marginals = p * (np.where(positive, on_mask / safe, 0.0) @ bits)
    with np.errstate(divide="ignore"):
        log_p = np.where(p > 0, np.log(np.where(p > 0, p, 1.0)), 0.0)
    # Entropy of each leaf restricted to each mask: log M - sum_allowed p log p / M.
    restricted_h = np.where(positive, np.log(safe) - ((p * log_p) @ bits.T) / safe, 0.0)
    base_h = -(p * log_p).sum(axis=1)
    nz = r[r > 0]
    h_components = float(-(nz * np.log(nz)).sum())
    delta = float((on_mask * (restricted_h - base_h[:, None])).sum())
    return BlockStats(marginals, h_components + delta)


def block_all_in(
    block: Block,
    ev: BlockEvidence,
    leaf_probabilities: FloatArray,
    selection: npt.NDArray[np.float64],
    location_mask: int,
) -> FloatArray:
    """P(every selected touched leaf lies in `location_mask` | subset), one per selection row.

    selection: (groups, T) 0/1 over the block's touched leaves.
    """
    p = leaf_probabilities[block.touched]
    _, mass_by_mask, index = _tables(p, block.masks & location_mask)
    with np.errstate(divide="ignore"):
        log_table = np.log(mass_by_mask)
    log_inside = gather(log_table, index)
    # Components of zero mass have zero responsibility; their ratio is irrelevant.
    log_ratio = np.where(np.isfinite(ev.log_mass), log_inside - ev.log_mass, 0.0)
    finite = np.where(np.isfinite(log_ratio), log_ratio, 0.0)
    impossible = (~np.isfinite(log_ratio)).astype(np.float64) @ selection.T
    with np.errstate(divide="ignore"):
        log_r = np.log(ev.responsibilities)
    values = np.where(impossible > 0, -np.inf, finite @ selection.T + log_r[:, None])
    return np.asarray(np.exp(values).sum(axis=0), dtype=np.float64)


def _covered(block: Block, leaves: IntArray, all_mask: int) -> MaskArray:
    """(C, |leaves|) masks of the given leaves under each component (unrestricted if untouched)."""
    pos = np.searchsorted(block.touched, leaves)
    pos = np.minimum(pos, max(block.touched.shape[0] - 1, 0))
    present = (
        block.touched[pos] == leaves if block.touched.shape[0] else np.zeros(len(leaves), bool)
    )
    covered = np.full((block.size, leaves.shape[0]), all_mask, dtype=block.masks.dtype)
    covered[:, present] = block.masks[:, pos[present]]
    return covered


def log_answer_factor(
    block: Block,
    leaf_probabilities: FloatArray,
    leaves: IntArray,
    inside: int,
    all_mask: int,
    log_true: float,
    log_false: float,
) -> FloatArray:
    """Per component c, log E[answer likelihood | c] = log(a P(all in G | c) + b (1 - P)), exact."""
    covered = _covered(block, leaves, all_mask)
    p = leaf_probabilities[leaves]
    _, mass_all, index_all = _tables(p, covered)
    _, mass_in, index_in = _tables(p, covered & inside)
    with np.errstate(divide="ignore"):
        log_in = np.log(gather(mass_in, index_in)).sum(axis=1)
        log_all = np.log(gather(mass_all, index_all)).sum(axis=1)
        p_true = np.where(np.isfinite(log_all), np.exp(log_in - log_all), 0.0)
    p_true = np.clip(p_true, 0.0, 1.0)
    with np.errstate(divide="ignore"):
        return np.asarray(
            np.logaddexp(log_true + np.log(p_true), log_false + np.log1p(-p_true)),
            dtype=np.float64,
        )


def ghost_factor(
    ghost: Block, leaves: IntArray, inside: int, all_mask: int, log_true: float, log_false: float
) -> FloatArray:
    """An upper bound on the answer's log-likelihood over each ghost component: exact where the
    component's restrictions settle the statement, the larger of the two otherwise."""
    covered = _covered(ghost, leaves, all_mask)
    surely_true = ((covered & (all_mask & ~inside)) == 0).all(axis=1)
    surely_false = ((covered & inside) == 0).any(axis=1)
    return np.where(
        surely_true, log_true, np.where(surely_false, log_false, max(log_true, log_false))
    )
