"""Solve OR-Library set-covering instances with Scan Planner's covering solvers.

    .venv/bin/python benchmarks/orlib.py FILE... [--method greedy|best|exact] [--time-limit S] [--unicost]
                                         [--json OUT] [--optima ../shared/data/orlib/optima.tsv] [--seed N]

Prints a table (instance, rows, columns, known optimum, cost, lower bound, gap, seconds) and, with --json,
writes [{instance, rows, cols, cost, lower_bound, optimal, seconds, columns (1-based)}].
Exit status 2 for a malformed or truncated file (naming the line), an infeasible instance or a bad option.
"""

import argparse
import json
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)     # a benchmark script, not part of the extension: core as a top-level package

from core import covering  # noqa: E402
from core.errors import PlanInputError  # noqa: E402
from core.covering.orlib import read_orlib  # noqa: E402


def known_optima(path, unicost):
    """{instance: value} from optima.tsv (weighted_opt, or unicost_bks with --unicost); {} when absent."""
    if not os.path.isfile(path):
        return {}
    out = {}
    with open(path) as fh:
        header = None
        for line in fh:
            if line.startswith("#") or not line.strip():
                continue
            fields = line.rstrip("\n").split("\t")
            if header is None:
                header = fields
                continue
            row = dict(zip(header, fields))
            value = row.get("unicost_bks" if unicost else "weighted_opt", "")
            if value:
                out[row["instance"]] = float(value)
    return out


def solve_file(path, method, time_limit, unicost, seed):
    matrix, costs = read_orlib(path)
    if unicost:
        costs = np.ones_like(costs)
    uncovered = np.flatnonzero(~matrix.coverable())
    if len(uncovered):
        shown = ", ".join(str(i + 1) for i in uncovered[:10]) + (" ..." if len(uncovered) > 10 else "")
        raise PlanInputError(f"{path}: infeasible: {len(uncovered)} rows are covered by no column (rows {shown})")
    t = time.perf_counter()
    result = covering.solve(method, matrix, np.ones(matrix.n_rows), 1.0, 0.0, costs=costs,
                            time_limit=time_limit, seed=seed)
    seconds = time.perf_counter() - t
    columns = sorted(result.selected)
    cover_count = np.zeros(matrix.n_rows, dtype=int)
    for j in columns:
        cover_count[matrix.column(j)] += 1
    assert cover_count.min() > 0, "internal error: the cover misses a row"
    return {"instance": os.path.splitext(os.path.basename(path))[0], "rows": matrix.n_rows, "cols": matrix.n_cols,
            "cost": float(costs[columns].sum()), "lower_bound": result.lower_bound, "optimal": bool(result.optimal),
            "seconds": seconds, "columns": [j + 1 for j in columns]}


def main(argv=None):
    ap = argparse.ArgumentParser(description="Solve OR-Library set-covering instances.")
    ap.add_argument("files", nargs="+", metavar="FILE")
    ap.add_argument("--method", choices=("greedy", "best", "exact"), default="best")
    ap.add_argument("--time-limit", type=float, default=10.0, metavar="S")
    ap.add_argument("--unicost", action="store_true", help="set every column's cost to 1")
    ap.add_argument("--json", metavar="OUT")
    ap.add_argument("--optima", default=os.path.join(ROOT, "..", "shared", "data", "orlib", "optima.tsv"))
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    try:
        covering.check_time_limit(args.time_limit)
        if args.json and not os.path.isdir(os.path.dirname(os.path.abspath(args.json))):
            raise PlanInputError(f"cannot write --json {args.json}: its folder does not exist")
        optima = known_optima(args.optima, args.unicost)
        print(f"{'instance':<10} {'rows':>5} {'cols':>6} {'known':>7} {'cost':>7} {'bound':>7} {'gap %':>6} "
              f"{'vs known %':>10} {'optimal':>7} {'seconds':>8}")
        results, gaps = [], []
        for path in args.files:
            r = solve_file(path, args.method, args.time_limit, args.unicost, args.seed)
            results.append(r)
            known = optima.get(r["instance"])
            lb = r["lower_bound"]
            gap = 100 * (r["cost"] - lb) / lb if lb else None
            vs = 100 * (r["cost"] - known) / known if known else None
            if vs is not None:
                gaps.append(vs)
            print(f"{r['instance']:<10} {r['rows']:>5} {r['cols']:>6} {known if known is not None else '-':>7} "
                  f"{r['cost']:>7g} {lb if lb is not None else '-':>7} "
                  f"{f'{gap:.2f}' if gap is not None else '-':>6} {f'{vs:.2f}' if vs is not None else '-':>10} "
                  f"{'yes' if r['optimal'] else 'no':>7} {r['seconds']:>8.2f}")
            sys.stdout.flush()
        if gaps:
            print(f"against the known values: mean {np.mean(gaps):.3f}%, max {np.max(gaps):.3f}% over {len(gaps)}")
        if args.json:
            with open(args.json, "w") as fh:
                json.dump(results, fh, indent=1)
    except PlanInputError as exc:
        print(f"orlib: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
