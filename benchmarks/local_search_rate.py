"""Steps a second of the covering local search, with and without the dense gain path.

For each OR-Library file it runs RWLS (unit costs) from the greedy cover for a fixed number of steps twice in
the same process: once as the planner does (gains of one row's columns from the uncovered rows and a dense
0/1 matrix where that pays) and once with the dense matrix turned off (the gather over every row the
candidate columns measure: the baseline). It prints both rates, their ratio and whether both runs returned
the same cover (they should: with unit weights the gains are exact integers either way).

    .venv/bin/python benchmarks/local_search_rate.py [--data ../shared/data] [--steps 20000] [FILE ...]
"""

import argparse
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)     # a benchmark script, not part of the extension: core as a top-level package

from core import local_search  # noqa: E402
from core.covering.orlib import read_orlib  # noqa: E402
from core.covering.instance import CoverInstance, complete, drop_redundant  # noqa: E402

DEFAULT_FILES = ("scp41", "scpb1", "scpd1", "scpnre1", "scpnrf1", "scpnrg1", "scpnrh1")


def rate(inst, start, steps, dense: bool):
    saved = local_search.DENSE_ENTRIES
    local_search.DENSE_ENTRIES = saved if dense else 0
    try:
        t = time.perf_counter()
        cover = local_search.row_weighting_search(inst, start, steps, time.perf_counter() + 1e9, seed=0)
        return steps / (time.perf_counter() - t), sorted(cover)
    finally:
        local_search.DENSE_ENTRIES = saved


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*")
    ap.add_argument("--data", default=os.path.join(ROOT, "..", "shared", "data"))
    ap.add_argument("--steps", type=int, default=20_000)
    args = ap.parse_args(argv)
    files = args.files or [os.path.join(args.data, "orlib", f"{name}.txt") for name in DEFAULT_FILES]
    print(f"{'instance':10s} {'rows':>5s} {'cols':>6s} {'dense':>5s} {'steps/s':>8s} {'baseline':>8s} {'ratio':>6s} same")
    for path in files:
        matrix, _ = read_orlib(path)
        inst = CoverInstance(matrix, np.ones(matrix.n_cols), np.ones(matrix.n_rows))
        start = drop_redundant(inst, complete(inst, []))
        used = local_search.dense_gain_rows(inst) > 0
        fast, cover = rate(inst, start, args.steps, True)
        slow, baseline_cover = rate(inst, start, args.steps, False)
        name = os.path.splitext(os.path.basename(path))[0]
        print(f"{name:10s} {matrix.n_rows:5d} {matrix.n_cols:6d} {'yes' if used else 'no':>5s} {fast:8.0f} {slow:8.0f} "
              f"{fast / slow:5.2f}x {'yes' if cover == baseline_cover else 'NO'}", flush=True)


if __name__ == "__main__":
    main()
