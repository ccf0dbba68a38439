"""Reader for J. E. Beasley's OR-Library set-covering format.

The format: number of rows m and columns n; the n column costs; then for each
row the number of columns covering it followed by those columns (1-based).
Numbers may wrap across lines freely.
"""

from __future__ import annotations

import numpy as np

from ..errors import PlanInputError
from ..sparse import SparseBoolMatrix


def read_orlib(path):
    """Parse an OR-Library set-covering file.

    Returns
    -------
    matrix : SparseBoolMatrix, rows x columns (0-based columns)
    costs : (n,) float64

    Raises PlanInputError naming the line where a truncated or malformed file broke.
    """
    try:
        with open(path, encoding="ascii") as fh:
            text = fh.read()
    except FileNotFoundError:
        raise PlanInputError(f"no such instance file: {path}") from None
    except UnicodeDecodeError:
        raise PlanInputError(f"{path}: not an OR-Library text file") from None
    tokens, lines = [], []
    for number, line in enumerate(text.splitlines(), start=1):
        for tok in line.split():
            tokens.append(tok)
            lines.append(number)
    last_line = len(text.splitlines())
    pos = 0

    def take(what):
        nonlocal pos
        if pos >= len(tokens):
            raise PlanInputError(f"{path}: line {last_line}: file ends early, expected {what}")
        tok, line = tokens[pos], lines[pos]
        pos += 1
        try:
            value = float(tok) if what.startswith("cost") else int(tok)
        except ValueError:
            raise PlanInputError(f"{path}: line {line}: expected {what}, found '{tok}'") from None
        return value, line

    m, line = take("the number of rows")
    n, _ = take("the number of columns")
    if m <= 0 or n <= 0:
        raise PlanInputError(f"{path}: line {line}: rows and columns must be positive, got {m} {n}")
    costs = np.empty(n)
    for j in range(n):
        costs[j], line = take(f"cost of column {j + 1}")
        if not np.isfinite(costs[j]) or costs[j] < 0:
            raise PlanInputError(f"{path}: line {line}: cost of column {j + 1} must be >= 0, got {costs[j]:g}")
    rows, cols = [], []
    for i in range(m):
        k, line = take(f"the number of columns covering row {i + 1}")
        if k < 0:
            raise PlanInputError(f"{path}: line {line}: row {i + 1} has a negative column count")
        for _ in range(k):
            j, line = take(f"a column of row {i + 1}")
            if not 1 <= j <= n:
                raise PlanInputError(f"{path}: line {line}: column {j} of row {i + 1} is outside 1..{n}")
            rows.append(i)
            cols.append(j - 1)
    if pos != len(tokens):
        raise PlanInputError(f"{path}: line {lines[pos]}: unexpected data after the last row")
    pairs = np.unique(np.column_stack([np.array(rows, dtype=np.int64), np.array(cols, dtype=np.int64)]), axis=0) \
        if rows else np.zeros((0, 2), dtype=np.int64)
    return SparseBoolMatrix.from_pairs(pairs[:, 0], pairs[:, 1], m, n), costs
