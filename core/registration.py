"""Registration (contract): cross-correlation sigma and the registration graph.

``S_j`` = rows measured by candidate j; ``m_S = max_j |S_j|``;
``sigma_kj = |S_k ∩ S_j| / m_S``; k and j can register when
``sigma_kj >= t_r``. A plan's registration graph has its views as nodes and an
edge per registrable pair; the constraint asks that it be connected.

`RegistrationGraph` is that graph over every candidate, built once per run:
the neighbours of a view (counted on demand, exact), its components, the
connectivity of a selection and, for the flow model only, the full pair list.
Costs, with s samples, v candidates and nnz measurable pairs:

- one view's neighbours: min(Σ of the views of its rows, v·s/64 words);
- components: O(nnz) bookkeeping plus the neighbours of the views expanded,
  32 at a time in one dense product restricted to the unlabelled views; a
  view is expanded only while `need` of its rows are still measured by some
  unlabelled view (in a room: one expansion);
- the pair list: blocked dense products over the rows a block of views
  measures, in a breadth-first order that keeps blocks local; stopped as soon
  as it passes the caller's limit.

No samples x candidates or candidates x candidates array is built.
"""

from __future__ import annotations

import math
import time
from functools import cached_property

import numpy as np

from .errors import PlanCancelled, PlanInputError
from .sparse import SparseBoolMatrix, gather_runs, stable_order

# Labelled candidates whose neighbours are counted together when finding the components.
EXPANSION_BATCH = 32
# Entries of one dense float32 block (the products' operands and result): about 32 MB each.
BLOCK_ENTRIES = 8_000_000


def check_threshold(threshold) -> float:
    t = float(threshold)
    if not np.isfinite(t) or not 0.0 <= t <= 1.0:
        raise PlanInputError(f"registration threshold must be in [0, 1], got {threshold}")
    return t


def normalizer(matrix: SparseBoolMatrix) -> int:
    """m_S: the largest number of samples any candidate measures."""
    counts = matrix.column_counts()
    return int(counts.max()) if len(counts) else 0


def overlap_needed(threshold: float, m_s: int) -> int:
    """The fewest shared samples c with c / m_S >= t_r: the sigma test of the contract, as a count."""
    if m_s <= 0:
        return 0
    c = max(int(math.ceil(threshold * m_s)), 0)
    while c > 0 and (c - 1) / m_s >= threshold:
        c -= 1
    while c / m_s < threshold:
        c += 1
    return c


def overlaps_with(matrix: SparseBoolMatrix, row_csr, j: int) -> np.ndarray:
    """(v,) int64: |S_j ∩ S_k| for every candidate k, from the row-wise transpose (one sparse product)."""
    indptr, cols = row_csr
    rows = matrix.column(j)
    if len(rows) == 0:
        return np.zeros(matrix.n_cols, dtype=np.int64)
    return np.bincount(gather_runs(indptr, cols, rows)[0], minlength=matrix.n_cols)


def local_order(matrix: SparseBoolMatrix, columns) -> np.ndarray:
    """`columns` (n,) in breadth-first order through shared rows (Cuthill-McKee on the bipartite graph).

    Columns that measure the same rows end up close in the order, so a run of
    the order measures few rows. O(nnz).
    """
    columns = np.asarray(columns, dtype=np.int64)
    wanted = np.zeros(matrix.n_cols, dtype=bool)
    wanted[columns] = True
    row_ptr, row_cols = matrix.by_row()
    seen_col = ~wanted
    seen_row = np.zeros(matrix.n_rows, dtype=bool)
    counts = matrix.column_counts()
    out, filled = np.empty(len(columns), dtype=np.int64), 0
    by_count = columns[np.argsort(counts[columns], kind="stable")]
    next_seed = 0
    while filled < len(columns):
        while seen_col[by_count[next_seed]]:
            next_seed += 1
        frontier = by_count[next_seed:next_seed + 1]        # a peripheral start: the fewest rows
        seen_col[frontier] = True
        while len(frontier):
            out[filled:filled + len(frontier)] = frontier
            filled += len(frontier)
            rows = gather_runs(matrix.indptr, matrix.indices, frontier)[0]
            rows = rows[~seen_row[rows]]
            rows = rows[np.sort(np.unique(rows, return_index=True)[1])]
            seen_row[rows] = True
            cols = gather_runs(row_ptr, row_cols, rows)[0]
            cols = cols[~seen_col[cols]]
            cols = cols[np.sort(np.unique(cols, return_index=True)[1])].astype(np.int64)
            seen_col[cols] = True
            frontier = cols
    return out


def overlapping_pairs(matrix: SparseBoolMatrix, need: int, limit: int | None = None, progress=None,
                      should_cancel=None):
    """Every pair of candidates sharing at least `need` (> 0) rows, with its count.

    With `limit`, returns None as soon as more than `limit` pairs are found.

    Returns
    -------
    pairs : (p, 2) int32, k < j, sorted by (k, j)
    shared : (p,) int32, |S_k ∩ S_j|
    stats : dict, the work done (blocks, products' multiply-adds, seconds)

    Only candidates measuring at least `need` rows can have an edge. They are
    taken in `local_order`, in blocks; a block's overlaps with every later
    candidate are one dense product over the rows the block measures, so a
    pair sharing no row is never counted and no pair is counted twice.
    """
    t0 = time.perf_counter()
    counts = matrix.column_counts()
    eligible = np.flatnonzero(counts >= max(int(need), 1))
    order = local_order(matrix, eligible)
    n = len(order)
    position = np.full(matrix.n_cols, -1, dtype=np.int64)
    position[order] = np.arange(n)
    row_ptr, row_cols = matrix.by_row()
    block = int(np.clip(BLOCK_ENTRIES // max(n, 1), 256, 4096))
    out_k, out_j, out_c = [], [], []
    madds = found = 0
    for b0 in range(0, n, block):
        if should_cancel is not None and should_cancel():
            raise PlanCancelled("covering cancelled")
        if progress is not None:
            progress(b0 / max(n, 1), f"registration graph {b0}/{n} candidates")
        members = order[b0:b0 + block]
        others, shared, work = block_overlaps(matrix, members, position >= b0)
        madds += work
        a, c = np.nonzero(shared >= need)
        k_pos, j_pos = a + b0, position[others[c]]
        upper = j_pos > k_pos
        out_k.append(order[k_pos[upper]])
        out_j.append(order[j_pos[upper]])
        out_c.append(shared[a[upper], c[upper]].astype(np.int32))
        found += int(upper.sum())
        if limit is not None and found > limit:
            return None
    k = np.concatenate(out_k) if out_k else np.zeros(0, dtype=np.int64)
    j = np.concatenate(out_j) if out_j else np.zeros(0, dtype=np.int64)
    c = np.concatenate(out_c) if out_c else np.zeros(0, dtype=np.int32)
    lo_, hi_ = np.minimum(k, j), np.maximum(k, j)
    sort = np.lexsort((hi_, lo_))
    pairs = np.column_stack([lo_[sort], hi_[sort]]).astype(np.int32)
    stats = dict(candidates_with_edges_possible=n, blocks=-(-n // block) if n else 0, multiply_adds=madds,
                 pairs=len(pairs), seconds=time.perf_counter() - t0)
    return pairs, c[sort], stats


class UnreachedRows:
    """For each row, how many candidates not yet reached measure it: who can still register with one.

    A reached candidate k can register with an unreached j only if at least
    `need` of k's rows are measured by some unreached candidate, since j must
    share that many with k. Kept current as candidates are reached, O(nnz) in
    all; once every candidate that can register at all is reached, no longer.
    """

    def __init__(self, graph: "RegistrationGraph", reached):
        m = graph.matrix
        self.matrix, self.need = m, graph.need
        self.able = m.column_counts() >= graph.need          # fewer rows than `need`: registers with nobody
        waiting = np.flatnonzero(~np.asarray(reached, dtype=bool) & self.able)
        self.left = len(waiting)
        self.count = np.bincount(gather_runs(m.indptr, m.indices, waiting)[0], minlength=m.n_rows)

    def reach(self, nodes):
        """Mark `nodes` (unreached until now) as reached."""
        live = nodes[self.able[nodes]]
        self.left -= len(live)
        if self.left > 0 and len(live):
            m = self.matrix
            self.count -= np.bincount(gather_runs(m.indptr, m.indices, live)[0], minlength=m.n_rows)

    def open_rows(self, k: int) -> int:
        """How many of k's rows some unreached candidate measures (0 once none is left)."""
        return int(np.count_nonzero(self.count[self.matrix.column(k)])) if self.left > 0 else 0

    def may_reach(self, k: int) -> bool:
        return self.open_rows(k) >= self.need


def block_overlaps(matrix: SparseBoolMatrix, members, among):
    """|S_k ∩ S_j| for each k of `members` (b,) and each column j of the `among` mask (v,) sharing a row.

    One dense float32 product over the rows the members measure, in chunks of
    rows, so nothing larger than about BLOCK_ENTRIES entries is made. Exact
    (counts stay far below 2^24).

    Returns
    -------
    others : (w,) int64, the columns of `among` that measure any of those rows, ascending
    shared : (b, w) float32, the overlap counts
    multiply_adds : int, the products' work
    """
    members = np.asarray(members, dtype=np.int64)
    row_ptr, row_cols = matrix.by_row()
    own_rows = gather_runs(matrix.indptr, matrix.indices, members)
    rows = _distinct(own_rows[0], matrix.n_rows)
    row_slot = np.zeros(matrix.n_rows, dtype=np.int64)
    row_slot[rows] = np.arange(len(rows))
    # The members' own entries by row: (local row, member).
    own_row = row_slot[own_rows[0]]
    own_member = np.repeat(np.arange(len(members)), own_rows[1])
    by_row = stable_order(own_row, len(rows))
    own_row, own_member = own_row[by_row], own_member[by_row]
    # The entries of those rows in `among` columns; sorted by row, so a run of rows is a run of entries.
    cols, lengths = gather_runs(row_ptr, row_cols, rows)
    local_row = np.repeat(np.arange(len(rows)), lengths)
    keep = among[cols]
    cols, local_row = cols[keep], local_row[keep]
    others = _distinct(cols, matrix.n_cols)
    col_slot = np.zeros(matrix.n_cols, dtype=np.int64)
    col_slot[others] = np.arange(len(others))
    other_index = col_slot[cols]
    width = len(others)
    shared = np.zeros((len(members), width), dtype=np.float32)
    chunk = max(1, BLOCK_ENTRIES // max(width + len(members), 1))
    bounds = np.arange(0, len(rows) + chunk, chunk)
    row_start = np.searchsorted(local_row, bounds)
    own_start = np.searchsorted(own_row, bounds)
    for r, r0 in enumerate(range(0, len(rows), chunk)):
        lo, hi = row_start[r], row_start[r + 1]
        nr = min(chunk, len(rows) - r0)
        dense = np.zeros((nr, width), dtype=np.float32)
        dense[local_row[lo:hi] - r0, other_index[lo:hi]] = 1.0
        mine = np.zeros((nr, len(members)), dtype=np.float32)
        o0, o1 = own_start[r], own_start[r + 1]
        mine[own_row[o0:o1] - r0, own_member[o0:o1]] = 1.0
        shared += mine.T @ dense
    return others, shared, len(rows) * len(members) * width


def _distinct(values, size: int) -> np.ndarray:
    """The distinct values (ints in [0, size)) of `values`, ascending, without sorting them."""
    mark = np.zeros(size, dtype=bool)
    mark[values] = True
    return np.flatnonzero(mark)


class RegistrationGraph:
    """The registration graph of all candidates of a matrix at threshold t_r (contract sigma).

    Built once per run and shared by every solver. A candidate's neighbours
    (the candidates it registers with) are counted when first asked for and
    kept; the components are found by expanding as few candidates as the
    bound below allows; the full edge list is counted only when asked for
    (`pairs`, by blocked products).

    Attributes
    ----------
    matrix : SparseBoolMatrix
    threshold : float, t_r
    m_s : int, the normalizer
    need : int, the fewest shared samples that register (sigma >= t_r)
    complete : bool, every pair registers (t_r = 0, or nothing is measured)
    stats : dict, rows counted, expansions, seconds
    """

    def __init__(self, matrix: SparseBoolMatrix, threshold: float, progress=None, should_cancel=None):
        self.matrix = matrix
        self.threshold = check_threshold(threshold)
        self.m_s = normalizer(matrix)
        self.need = overlap_needed(self.threshold, self.m_s)
        self.complete = self.threshold <= 0 or self.m_s == 0
        self.progress, self.should_cancel = progress, should_cancel
        self._neighbours = {}
        self._packed = None
        self.stats = dict(rows_counted=0, rows_by_bits=0, expansions=0, seconds_rows=0.0, seconds_components=0.0)

    @property
    def n_nodes(self) -> int:
        return self.matrix.n_cols

    # -- one candidate's overlaps ------------------------------------------------------------------------
    def overlaps(self, j: int, by_bits: bool | None = None) -> np.ndarray:
        """(v,) int64 |S_j ∩ S_k| for every candidate k.

        By the cheaper of two exact counts (or as `by_bits` says): the sparse
        product over the views of each of j's rows (Σ of their degrees), or AND
        and popcount of bit-packed columns (v x s / 64 words, about 12 passes).
        """
        t = time.perf_counter()
        m = self.matrix
        rows = m.column(j)
        row_ptr, row_cols = m.by_row()
        if by_bits is None:
            sparse_cost = int((row_ptr[rows + 1] - row_ptr[rows]).sum())
            by_bits = sparse_cost > 12 * m.n_cols * ((m.n_rows + 63) // 64)
        if by_bits:
            packed = self._bits()
            out = _popcount(packed & packed[j]).sum(axis=1, dtype=np.int64)
            self.stats["rows_by_bits"] += 1
        else:
            out = overlaps_with(m, (row_ptr, row_cols), j)
        self.stats["rows_counted"] += 1
        self.stats["seconds_rows"] += time.perf_counter() - t
        return out

    def _bits(self) -> np.ndarray:
        """(v, ceil(s / 64)) uint64: each candidate's rows as bits (s x v / 8 bytes), built once."""
        if self._packed is None:
            m = self.matrix
            words = (m.n_rows + 63) // 64
            packed = np.zeros(m.n_cols * words * 8, dtype=np.uint8)
            # Entries are sorted by row within a column, so the entries of one byte are a run.
            key = m.col_of_entry.astype(np.int64) * (words * 8) + m.indices // 8
            bits = (1 << (m.indices % 8)).astype(np.uint8)
            if len(key):
                start = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
                packed[key[start]] = np.bitwise_or.reduceat(bits, start)
            self._packed = packed.reshape(m.n_cols, words * 8).view(np.uint64)
        return self._packed

    def neighbours_of(self, j: int) -> np.ndarray:
        """(d,) int64 the candidates that register with candidate j, ascending (all others when complete)."""
        j = int(j)
        if self.complete:
            return np.delete(np.arange(self.n_nodes), j)
        found = self._neighbours.get(j)
        if found is None:
            found = np.flatnonzero(self.overlaps(j) >= self.need)
            found = found[found != j]
            self._neighbours[j] = found
        return found

    # -- the whole graph ---------------------------------------------------------------------------------
    @cached_property
    def labels(self) -> np.ndarray:
        """(v,) int64 component of each candidate, numbered in order of each component's lowest index.

        Breadth of a search without its cost: a labelled candidate k is expanded
        (its neighbours counted) only while at least `need` of its rows are
        measured by some unlabelled candidate, since an edge to an unlabelled j
        needs that many rows shared with j. When no labelled candidate passes,
        the component is complete. The candidate with the most such rows is
        expanded first (a lazy queue: the count only falls).
        """
        import heapq

        t = time.perf_counter()
        v = self.n_nodes
        if self.complete:
            return np.zeros(v, dtype=np.int64)
        m = self.matrix
        counts = m.column_counts()
        label = np.full(v, -1, dtype=np.int64)
        # Candidates measuring fewer than `need` rows register with nobody.
        isolated = counts < self.need
        state = {"rows": None}          # UnreachedRows, made when first needed (a room needs none)
        label_count = 0
        done = 0

        def mark(nodes, current):
            label[nodes] = current
            if state["rows"] is not None:
                state["rows"].reach(nodes)

        def unreached():
            if state["rows"] is None:
                state["rows"] = UnreachedRows(self, label >= 0)
            return state["rows"]

        for seed in range(v):
            if label[seed] >= 0:
                continue
            mark(np.array([seed]), label_count)
            heap = [] if isolated[seed] else [(-int(counts[seed]), seed)]
            first = True                            # the seed is expanded without a score, on its own
            while heap and (state["rows"] is None or state["rows"].left > 0):
                batch = []
                while heap and len(batch) < (1 if first else EXPANSION_BATCH):
                    _, k = heapq.heappop(heap)
                    if not first:
                        score = unreached().open_rows(k)
                        if score < self.need:
                            continue                # no unlabelled candidate can register with k
                        if heap and score < -heap[0][0]:
                            heapq.heappush(heap, (-score, k))
                            continue
                    batch.append(k)
                if not batch:
                    break
                self.stats["expansions"] += len(batch)
                if self.should_cancel is not None and self.should_cancel():
                    raise PlanCancelled("covering cancelled")
                if first:
                    fresh = self.neighbours_of(batch[0])
                    fresh = fresh[label[fresh] < 0]
                else:
                    # Their overlaps with the unlabelled candidates only, in one product.
                    others, shared, _ = block_overlaps(m, batch, (label < 0) & ~isolated)
                    fresh = others[(shared >= self.need).any(axis=0)]
                first = False
                if len(fresh):
                    mark(fresh, label_count)
                    done += len(fresh)
                    for j in fresh[~isolated[fresh]].tolist():
                        heapq.heappush(heap, (-int(counts[j]), j))
                if self.progress is not None:
                    self.progress(done / v, f"registration graph {done}/{v} candidates")
            label_count += 1
        self.stats["seconds_components"] = time.perf_counter() - t
        self.stats["components"] = label_count
        return label

    @property
    def n_components(self) -> int:
        return int(self.labels.max()) + 1 if self.n_nodes else 0

    def pairs(self, limit: int | None = None):
        """(p, 2) int32 every registrable pair k < j, sorted; None when there are more than `limit`.

        Counted in full by `overlapping_pairs` (never for a complete graph, which lists none).
        """
        if self.complete:
            raise ValueError("a complete registration graph (t_r = 0) does not list its pairs")
        found = overlapping_pairs(self.matrix, self.need, limit, should_cancel=self.should_cancel)
        return None if found is None else found[0]

    def connected(self, columns) -> bool:
        """Whether the registration graph of `columns` is connected (one view is), from their exact sigma."""
        columns = list(dict.fromkeys(int(c) for c in columns))
        if not columns:
            return False
        if self.complete or len(columns) == 1:
            return True
        return is_connected(len(columns), registration_edges(self.sigma(columns), self.threshold))

    def sigma(self, views) -> np.ndarray:
        """(k, k) float sigma between the given candidates (diagonal = |S_j| / m_S), exact."""
        return sigma_matrix(self.matrix, views, self.m_s)


_M1, _M2, _M4, _H01 = (np.uint64(x) for x in (0x5555555555555555, 0x3333333333333333, 0x0F0F0F0F0F0F0F0F,
                                              0x0101010101010101))


def widest_reach(matrix: SparseBoolMatrix, label, weights):
    """The component whose candidates measure the most weight, and the rows it measures.

    Returns
    -------
    best : int, its label (the lowest on ties)
    reached : (s,) bool, rows some candidate of it measures
    reach : (n_labels,) float, the weight each component measures
    """
    n_labels = int(label.max()) + 1 if len(label) else 0
    reach = np.zeros(max(n_labels, 1))
    if n_labels <= 1:
        reached = matrix.coverable()
        reach[0] = float(weights[reached].sum())
        return 0, reached, reach
    entry_label = label[matrix.col_of_entry]
    dtype = np.int16 if n_labels < 2 ** 15 else np.int64     # a 16-bit stable sort is a radix sort
    order = np.argsort(entry_label.astype(dtype), kind="stable")
    rows = matrix.indices[order]
    bounds = np.searchsorted(entry_label[order], np.arange(n_labels + 1))
    mark = np.zeros(matrix.n_rows, dtype=bool)
    for c in range(n_labels):
        run = rows[bounds[c]:bounds[c + 1]]
        if len(run):
            mark[run] = True
            distinct = np.flatnonzero(mark) if 16 * len(run) > matrix.n_rows else np.unique(run)
            reach[c] = float(weights[distinct].sum())
            mark[run] = False
    best = int(np.argmax(reach))
    reached = np.zeros(matrix.n_rows, dtype=bool)
    reached[rows[bounds[best]:bounds[best + 1]]] = True
    return best, reached, reach


def _popcount(x: np.ndarray) -> np.ndarray:
    """Bits set in each uint64 (the SWAR count), as uint64."""
    x = x - ((x >> np.uint64(1)) & _M1)
    x = (x & _M2) + ((x >> np.uint64(2)) & _M2)
    x = (x + (x >> np.uint64(4))) & _M4
    return (x * _H01) >> np.uint64(56)


def connected_roots(n: int, a, b) -> np.ndarray:
    """(n,) int64 the lowest node of each node's component in the graph with edges a[i]-b[i].

    Vectorized union-find: hook the larger root under the smaller, then halve
    paths until every node points at its root; O(edges) per round, few rounds.
    """
    parent = np.arange(n, dtype=np.int64)
    a = np.asarray(a, dtype=np.int64)
    b = np.asarray(b, dtype=np.int64)
    while True:
        ra, rb = parent[a], parent[b]
        differ = ra != rb
        if not differ.any():
            return parent
        a, b = a[differ], b[differ]
        np.minimum.at(parent, np.maximum(ra[differ], rb[differ]), np.minimum(ra[differ], rb[differ]))
        while True:
            grand = parent[parent]
            if np.array_equal(grand, parent):
                break
            parent = grand


def sigma_matrix(matrix: SparseBoolMatrix, views, m_s: int | None = None) -> np.ndarray:
    """(k, k) float sigma between the given candidate columns (diagonal = |S_j| / m_S)."""
    views = list(views)
    m_s = normalizer(matrix) if m_s is None else m_s
    k = len(views)
    out = np.zeros((k, k))
    if m_s == 0 or k == 0:
        return out
    member = np.zeros((k, matrix.n_rows), dtype=np.float32)
    for i, j in enumerate(views):
        member[i, matrix.column(j)] = 1.0
    counts = (member @ member.T).astype(np.float64)
    return counts / m_s


def registration_edges(sigma: np.ndarray, threshold: float):
    """Every registrable pair [a, b, sigma] with a < b, sorted by (a, b)."""
    a, b = np.nonzero(np.triu(sigma >= threshold, k=1))
    return [[int(i), int(j), float(sigma[i, j])] for i, j in zip(a, b)]


def is_connected(n_nodes: int, edges) -> bool:
    """Whether the graph on nodes 0..n-1 with the given [a, b, ...] edges is connected (one node is)."""
    if n_nodes == 0:
        return False
    ends = np.asarray([e[:2] for e in edges], dtype=np.int64).reshape(-1, 2)
    root = connected_roots(n_nodes, ends[:, 0], ends[:, 1])
    return bool(np.all(root == root[0]))
