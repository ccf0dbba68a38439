"""A sparse boolean matrix stored by column, and the runs of indices the covering and measurability code share.

Rows are samples (or set-covering rows), columns candidates (or sets). The
measurability matrix, OR-Library instances and sub-instances are all this type.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np


@dataclass
class SparseBoolMatrix:
    """Sparse boolean matrix by column.

    Attributes
    ----------
    indptr : (v + 1,) int64
    indices : (nnz,) int32, sorted within each column
    n_rows : int, number of samples
    stats : dict, counts and seconds per stage
    """

    indptr: np.ndarray
    indices: np.ndarray
    n_rows: int
    stats: dict = field(default_factory=dict)

    @property
    def n_cols(self) -> int:
        return len(self.indptr) - 1

    @property
    def nnz(self) -> int:
        return int(self.indptr[-1])

    def column(self, j: int) -> np.ndarray:
        return self.indices[self.indptr[j]:self.indptr[j + 1]]

    def column_counts(self) -> np.ndarray:
        """(v,) number of samples each candidate measures."""
        return np.diff(self.indptr)

    @cached_property
    def col_of_entry(self) -> np.ndarray:
        """(nnz,) int32: the column of each stored entry (computed once; the matrix is not changed after)."""
        return np.repeat(np.arange(self.n_cols, dtype=np.int32), self.column_counts())

    @cached_property
    def _transpose(self):
        order = stable_order(self.indices, self.n_rows)
        indptr = np.zeros(self.n_rows + 1, dtype=np.int64)
        np.cumsum(np.bincount(self.indices, minlength=self.n_rows), out=indptr[1:])
        return indptr, self.col_of_entry[order]

    def by_row(self):
        """The transpose: (indptr (s + 1,), indices (nnz,) int32) listing the columns that measure each row.

        Computed once per matrix.
        """
        return self._transpose

    def coverable(self) -> np.ndarray:
        """(s,) bool: rows some candidate measures."""
        out = np.zeros(self.n_rows, dtype=bool)
        out[self.indices] = True
        return out

    def to_dense(self) -> np.ndarray:
        """(s, v) bool, one byte an entry: for tests and small problems only (the local search's dense gains)."""
        dense = np.zeros((self.n_rows, self.n_cols), dtype=bool)
        dense[self.indices, self.col_of_entry] = True
        return dense

    @classmethod
    def from_pairs(cls, rows, cols, n_rows, n_cols, stats=None) -> "SparseBoolMatrix":
        """From (row, column) pairs in any order; duplicates are not expected."""
        key = np.asarray(cols, dtype=np.int64) * int(n_rows) + np.asarray(rows, dtype=np.int64)
        key.sort()
        indptr = np.zeros(n_cols + 1, dtype=np.int64)
        np.cumsum(np.bincount(key // max(int(n_rows), 1), minlength=n_cols), out=indptr[1:])
        return cls(indptr, (key % max(int(n_rows), 1)).astype(np.int32), int(n_rows), stats or {})

    @classmethod
    def from_dense(cls, dense) -> "SparseBoolMatrix":
        dense = np.asarray(dense, dtype=bool)
        rows, cols = np.nonzero(dense)
        return cls.from_pairs(rows, cols, dense.shape[0], dense.shape[1])


def run_indices(start, count) -> np.ndarray:
    """(count.sum(),) int64 the runs start[k], ..., start[k] + count[k] - 1 for each k (n,), concatenated."""
    # One repeat: entry e of run k sits at start[k] + (e - first entry of run k in the output).
    shift = np.repeat(np.asarray(start, dtype=np.int64) - (np.cumsum(count) - count), count)
    return np.arange(len(shift)) + shift


def gather_runs(ptr, values, which):
    """The runs values[ptr[k]:ptr[k + 1]] for each k of `which` (n,), concatenated, and their lengths (n,)."""
    starts = ptr[which]
    lengths = ptr[which + 1] - starts
    return values[run_indices(starts, lengths)], lengths


def stable_order(keys, bound: int) -> np.ndarray:
    """(n,) the stable sorting permutation of int `keys` (n,) in [0, bound): radix passes of 16 bits, O(n)."""
    keys = np.asarray(keys)
    if bound <= 1 << 16:
        return np.argsort(keys.astype(np.uint16), kind="stable")
    if bound <= 1 << 32:
        low = np.argsort((keys & 0xFFFF).astype(np.uint16), kind="stable")
        return low[np.argsort((keys[low] >> 16).astype(np.uint16), kind="stable")]
    return np.argsort(keys, kind="stable")


# Stats that describe the problem or the run rather than count work: hstack keeps the first part's.
SHARED_STATS = ("samples", "patches", "workers", "view_cells")


def hstack(*parts: SparseBoolMatrix) -> SparseBoolMatrix:
    """The columns of each part in turn (the same rows), in one pass: O(total columns + entries).

    The stats add up the work of all (pairs tested, rays cast, seconds: a part's may count columns evaluated
    and then left out), the first part's other entries (and SHARED_STATS) kept; the counts of the result are
    its own.
    """
    if not parts:
        raise ValueError("hstack of no matrices")
    shift = np.cumsum([0] + [int(m.indptr[-1]) for m in parts[:-1]])
    indptr = np.concatenate([parts[0].indptr[:1]] + [m.indptr[1:] + k for m, k in zip(parts, shift)])
    stats = dict(parts[0].stats)
    for m in parts[1:]:
        for key, value in m.stats.items():
            if key not in stats:
                stats[key] = value                  # work only a later part did (its probes, say)
            elif isinstance(value, (int, float)) and key not in SHARED_STATS:
                stats[key] = stats[key] + value
    stats["candidates"] = len(indptr) - 1
    stats["pairs_measurable"] = int(indptr[-1])
    return SparseBoolMatrix(indptr, np.concatenate([m.indices for m in parts]), parts[0].n_rows, stats)
