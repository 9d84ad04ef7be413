"""Small array helpers that several rooms use (NumPy only)."""

from __future__ import annotations

import numpy as np


def runs(mask) -> tuple[np.ndarray, np.ndarray]:
    """(starts, stops) of the contiguous runs of True in ``mask`` (``mask[start:stop]`` True)."""
    edges = np.diff(np.concatenate(([0], np.asarray(mask).astype(np.int8), [0])))
    return np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)


def transitions(stick) -> tuple[np.ndarray, np.ndarray]:
    """(breakaways, onsets) of a stick mask: the first slip sample after each stick phase and
    the first stick sample after each slip phase."""
    change = np.diff(np.asarray(stick).astype(np.int8))
    return np.nonzero(change == -1)[0] + 1, np.nonzero(change == 1)[0] + 1


def robust_std(x) -> float:
    """The normal-consistent robust standard deviation ``1.4826 MAD`` of ``x``."""
    x = np.asarray(x)
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def group_sums(index, values, groups: int) -> np.ndarray:
    """``np.add.at(zeros((groups, k)), index, values)`` for (n, k) values, by np.bincount a
    column: the same additions in the same order (so the same bits), about 5x faster."""
    values = np.asarray(values, dtype=float)
    out = np.empty((groups, values.shape[1]))
    for j in range(values.shape[1]):
        out[:, j] = np.bincount(index, weights=values[:, j], minlength=groups)
    return out


def in_halves(n: int, run, errors) -> list:
    """Call ``run(rows)`` on the rows ``0 .. n-1`` at once, and where it raises one of
    ``errors`` on each half in turn, down to single rows; returns ``[(row, error), ...]`` of
    the single rows that failed, in row order. The batch's realizations do not depend on the
    call they are in, so this only isolates the failures: k of them cost about 2 k log2(n)
    calls instead of the n of one call a row (each 150x a batched one on the NumPy kernel)."""
    failed, todo = [], [np.arange(n)]
    while todo:
        rows = todo.pop()
        try:
            run(rows)
        except errors as err:
            if rows.size == 1:
                failed.append((int(rows[0]), err))
            else:
                half = rows.size // 2
                todo += [rows[half:], rows[:half]]
    return failed
