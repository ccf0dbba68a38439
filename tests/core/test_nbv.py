"""Next-best-view planning (`--solver nbv`): Low & Lastra's view metric, checked against brute force.

A room with three pillars planned with the phase-shift TLS preset from a tripod grid, with each ray
caster: the plan meets the target, every view after the first registers with an earlier one (sigma
recomputed here from the dense matrix), the first view maximises h(v) computed by brute force, the same
seed gives the same plan, and the view count is close to `best`'s (within 15% on a floor of small rooms, with
Embree: enough views for 15% to mean something). On hand-made instances the
incrementally kept h(v) is checked against a fresh brute-force sum at every step, with a required
density above the matrix's floor (where the density term is not just coverage).
"""

import numpy as np
import pytest

from core import covering
from core.covering.greedy import registration_greedy
from core.covering.nbv import drop_superseded, nbv, pair_densities
from core.errors import PlanCancelled, PlanInputError
from core.measurability import pair_constraints
from core.mesh import TargetMesh
from core.pipeline import PlanSettings, plan_scan
from core.raycast import make_caster
from core.registration import RegistrationGraph
from core.sensors import preset
from core.sparse import SparseBoolMatrix
from helpers import box, merge
from optional_packages import CORE_BACKENDS, needs_embree

from benchmarks.scenes import floor_of_rooms

T_R = 0.2


def room_with_pillars():
    parts = [box((-4, -2.5, 0), (4, 2.5, 2.6), inward=True)]
    for x, y in ((-2, -0.8), (0, 0.9), (2, -0.8)):
        parts.append(box((x - 0.3, y - 0.3, 0), (x + 0.3, y + 0.3, 2.599)))
    return TargetMesh.from_arrays(*merge(*parts), name="pillars")


def plan(backend, solver="nbv", seed=0):
    mesh = room_with_pillars()
    settings = PlanSettings(sensor=preset("phase-shift-tls"), samples=800, candidates=80, seed=seed, solver=solver,
                            candidate_method="tripod-grid")
    return plan_scan(mesh, settings, make_caster(backend, mesh.vertices, mesh.faces))


@pytest.fixture(scope="module", params=CORE_BACKENDS)
def room(request):
    return request.param, plan(request.param)


def brute_density(result):
    """(s, v) dense s(v, p) where the matrix measures, 0 elsewhere: the contract's formula, pair by pair."""
    m, smp, c = result.matrix, result.samples, result.candidates
    step = result.document["sensor"]["angular_step"]
    dense = np.zeros((m.n_rows, m.n_cols))
    for j in range(m.n_cols):
        for i in m.column(j):
            w = c.position[j] - smp.points[i]
            d = np.linalg.norm(w)
            dense[i, j] = (smp.normals[i] @ w / d) / (step * d)
    return dense


def test_nbv_plan_meets_the_target_and_registers_in_order(room):
    _, result = room
    m, w, cover = result.matrix, result.samples.weights, result.cover
    assert result.document["solver"]["method"] == "nbv"
    assert cover.target_met and cover.message == ""
    dense = m.to_dense()
    covered = dense[:, cover.selected].any(axis=1)
    coverable = dense.any(axis=1)
    assert w[covered].sum() >= w[coverable].sum() * (1 - 1e-12)
    # sigma from the dense matrix: |S_a ∩ S_b| / max_j |S_j|.
    cols = dense[:, cover.selected].astype(float)
    sigma = cols.T @ cols / dense.sum(axis=0).max()
    for i in range(1, len(cover.selected)):
        assert (sigma[i, :i] >= T_R).any(), f"view {i} registers with no earlier view"
    assert result.connected
    assert len(cover.gains) == len(cover.new_points) == len(cover.bridges) == len(cover.selected)
    assert sum(cover.new_points) == covered.sum()
    assert cover.cost == len(cover.selected)
    views = result.document["views"]
    assert all(v["registers_with"] for v in views[1:])


def test_first_view_maximises_the_view_metric(room):
    _, result = room
    m, w = result.matrix, result.samples.weights
    dense = brute_density(result)
    measured = m.to_dense()
    D = dense[measured].min()             # no min_density: the floor of the matrix's densities
    h = (w[:, None] * measured * np.maximum(0.0, np.minimum(dense, D))).sum(axis=0)     # q = 0 at the start
    # The first view is taken in the registration graph's widest component; here the graph is one component.
    assert RegistrationGraph(m, T_R).n_components == 1
    first = result.cover.selected[0]
    assert h[first] >= h.max() * (1 - 1e-6)


def test_pair_densities_are_the_contract_density(room):
    _, result = room
    m = result.matrix
    got = pair_densities(m, result.samples, result.candidates, preset("phase-shift-tls"))
    assert got.shape == (m.nnz,) and got.dtype == np.float32
    dense = brute_density(result)
    np.testing.assert_allclose(got, dense[m.indices, m.col_of_entry], rtol=1e-6)
    assert (got > 0).all()


def test_same_seed_same_plan(room):
    backend, result = room
    again = plan(backend)
    assert again.cover.selected == result.cover.selected
    assert again.cover.gains == result.cover.gains


def test_view_count_within_15_percent_of_best(room):
    """Within 15% of best's views, or one more (on a handful of views 15% is less than one)."""
    _, result = room
    best = covering.solve("best", result.matrix, result.samples.weights, 1.0, T_R, time_limit=3, seed=0)
    assert best.target_met
    assert len(result.cover.selected) <= max(1.15 * len(best.selected), len(best.selected) + 1)


@needs_embree
def test_view_count_within_15_percent_of_best_on_a_floor_of_rooms():
    """Six small furnished rooms joined by doorways (benchmarks/scenes.py's floor, 3.5-4 m rooms): ~20 views."""
    mesh = floor_of_rooms(seed=0, widths=(4.0, 3.5, 4.0), depths=(3.5, 4.0))
    settings = PlanSettings(sensor=preset("phase-shift-tls"), samples=1500, candidates=200, solver="nbv",
                            candidate_method="tripod-grid")
    result = plan_scan(mesh, settings, make_caster("embree", mesh.vertices, mesh.faces))
    assert result.cover.target_met and result.connected
    best = covering.solve("best", result.matrix, result.samples.weights, 1.0, T_R, time_limit=3, seed=0)
    assert best.target_met and len(best.selected) >= 10
    assert len(result.cover.selected) <= 1.15 * len(best.selected)


def test_density_requirement_from_the_sensor():
    """With min_density set, every measured pair meets it (the matrix's constraint): D = min_density."""
    mesh = room_with_pillars()
    sensor = preset("phase-shift-tls").with_overrides(min_density=600.0)
    settings = PlanSettings(sensor=sensor, samples=500, candidates=60, solver="nbv",
                            candidate_method="tripod-grid")
    result = plan_scan(mesh, settings, make_caster("numpy", mesh.vertices, mesh.faces))
    s = pair_densities(result.matrix, result.samples, result.candidates, sensor)
    assert s.min() >= 600.0 * (1 - 1e-5)
    assert result.cover.target_met and result.connected
    # pair_constraints agrees: the density test is the same formula.
    m, smp, c = result.matrix, result.samples, result.candidates
    cols = m.col_of_entry
    ok = pair_constraints(sensor, smp.points[m.indices], smp.normals[m.indices], c.position[cols],
                          c.direction[cols], c.up[cols])
    assert ok.all()


# --- hand-made instances ----------------------------------------------------------------------------------

def random_instance(seed, rows=60, cols=25, fill=0.25):
    rng = np.random.default_rng(seed)
    dense = rng.random((rows, cols)) < fill
    dense[rng.integers(0, rows, 3)] = False                 # a few uncoverable rows
    m = SparseBoolMatrix.from_dense(dense)
    densities = rng.uniform(50.0, 400.0, m.nnz).astype(np.float32)
    weights = rng.uniform(0.5, 2.0, rows)
    return m, densities, weights


def brute_h(m, densities, weights, q, D):
    dense = np.zeros((m.n_rows, m.n_cols))
    dense[m.indices, m.col_of_entry] = np.minimum(densities, D)
    measured = m.to_dense()
    return (weights[:, None] * measured * np.maximum(0.0, dense - q[:, None])).sum(axis=0), dense


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("D", [None, 150.0, 1000.0])
def test_each_step_maximises_h_among_registrable_views(seed, D):
    m, densities, weights = random_instance(seed)
    result = nbv(m, weights, densities, 1.0, 0.05, required_density=D, prune=False, time_limit=60,
                 replan_rounds=0)
    assert result.target_met
    floor = float(densities.min())
    req = floor if D is None else D
    q = np.zeros(m.n_rows)
    measured = m.to_dense()
    counts = measured.sum(axis=0)
    shared = measured.T.astype(int) @ measured.astype(int)
    register = shared / counts.max() >= 0.05
    for k, j in enumerate(result.selected):
        h, capped = brute_h(m, densities, weights, q, np.float32(req))
        if k == 0:
            allowed = np.ones(m.n_cols, bool)
        else:
            allowed = register[result.selected[:k]].any(axis=0)
            allowed[result.selected[:k]] = False
        if not result.bridges[k]:
            assert h[j] >= h[allowed].max() * (1 - 1e-9) - 1e-12, f"step {k}"
            assert h[j] > 0
        else:
            assert h[allowed].max() <= 1e-9
        if k:
            assert register[j, result.selected[:k]].any()
        q = np.maximum(q, capped[:, j])          # the recorded density: the largest so far (capped at D)


def test_without_a_density_requirement_nbv_is_coverage_driven():
    """D at the floor: h(v) is D times the uncovered area v measures, so the loop is registration-greedy's."""
    for seed in range(6):
        m, densities, weights = random_instance(seed)
        a = nbv(m, weights, densities, 1.0, 0.05, prune=False, time_limit=60, replan_rounds=0)
        b = registration_greedy(m, weights, 1.0, 0.05)
        assert a.selected == b.selected and a.bridges == b.bridges and a.gains == b.gains


def test_a_higher_requirement_raises_density_and_still_terminates():
    m, densities, weights = random_instance(3, rows=80, cols=40)
    low = nbv(m, weights, densities, 1.0, 0.05, time_limit=60)
    high = nbv(m, weights, densities, 1.0, 0.05, required_density=1e4, time_limit=60)
    assert low.target_met and high.target_met
    dense = np.zeros((m.n_rows, m.n_cols))
    dense[m.indices, m.col_of_entry] = densities

    def mean_density(sel):
        best = dense[:, sel].max(axis=1)
        return float((weights * best).sum() / weights[best > 0].sum())

    assert mean_density(high.selected) >= mean_density(low.selected)
    assert len(set(high.selected)) == len(high.selected)


def test_bridge_from_registration_greedy():
    # Columns: 0 A={0,1,2,3}  1 C={2,3,4,5}  2 B={0,1,4}  3 D={1,4,7,8} (tests/core/test_registration_covering.py)
    columns = [{0, 1, 2, 3}, {2, 3, 4, 5}, {0, 1, 4}, {1, 4, 7, 8}]
    dense = np.zeros((9, 4), bool)
    for j, rows in enumerate(columns):
        dense[list(rows), j] = True
    m = SparseBoolMatrix.from_dense(dense)
    result = nbv(m, np.ones(9), np.full(m.nnz, 100.0, np.float32), threshold=0.5)
    assert result.selected == [0, 1, 2, 3] and result.bridges == [False, False, True, False]
    assert result.target_met


def test_superseded_views_are_dropped_keeping_coverage_and_order():
    for seed in range(6):
        m, densities, weights = random_instance(seed, rows=120, cols=60, fill=0.15)
        full = nbv(m, weights, densities, 1.0, 0.05, prune=False, time_limit=60, replan_rounds=0)
        kept = nbv(m, weights, densities, 1.0, 0.05, time_limit=60, replan_rounds=0)
        assert kept.selected[0] == full.selected[0]
        assert [j for j in full.selected if j in kept.selected] == kept.selected
        dense = m.to_dense()
        assert (dense[:, kept.selected].any(axis=1) == dense[:, full.selected].any(axis=1)).all()
        assert kept.target_met
        assert sum(kept.new_points) == dense[:, kept.selected].any(axis=1).sum()


def test_drop_superseded_keeps_a_view_that_links_a_later_one():
    # 0 and 2 both cover row 0..3; 1 covers rows 3..6 and registers only with 0 (threshold 0.25, m_S 4).
    columns = [{0, 1, 2, 3}, {3, 4, 5, 6}, {0, 1, 2, 3}]
    dense = np.zeros((7, 3), bool)
    for j, rows in enumerate(columns):
        dense[list(rows), j] = True
    m = SparseBoolMatrix.from_dense(dense)
    from core.covering.greedy import _State
    from core.covering.nbv import _Metric
    state = _State(m, np.ones(7))
    metric = _Metric(state, np.full(m.nnz, 10.0, np.float32), None)
    for j in (0, 2, 1):
        state.take(j)
        metric.take(j)
    graph = RegistrationGraph(m, 0.25)
    assert drop_superseded(m, metric, [0, 2, 1], graph, 0.25) == [0, 1]     # 2 is redundant, 1 links to 0
    assert drop_superseded(m, metric, [2, 0, 1], graph, 0.25) == [2, 1]     # the first view is kept


def test_time_limit_cuts_the_plan_short_with_a_message():
    m, densities, weights = random_instance(1, rows=200, cols=80, fill=0.1)
    result = nbv(m, weights, densities, 1.0, 0.05, time_limit=1e-9)
    assert len(result.selected) == 1 and not result.target_met
    assert "time limit of 1e-09 s reached after 1 view," in result.message


def test_costs_divide_the_metric():
    dense = np.array([[1, 1], [1, 0], [0, 1]], bool)
    m = SparseBoolMatrix.from_dense(dense)
    d = np.full(m.nnz, 100.0, np.float32)
    w = np.array([1.0, 3.0, 1.0])
    assert nbv(m, w, d, threshold=0.0).selected[0] == 0
    assert nbv(m, w, d, threshold=0.0, costs=np.array([4.0, 1.0])).selected[0] == 1


def test_errors_and_cancel():
    m, densities, weights = random_instance(0)
    with pytest.raises(PlanInputError, match="needs the sampling density"):
        covering.solve("nbv", m, weights)
    with pytest.raises(PlanInputError, match="densities given"):
        nbv(m, weights, densities[:-1])
    with pytest.raises(PlanInputError, match="required density"):
        nbv(m, weights, densities, required_density=-1.0)
    with pytest.raises(PlanCancelled):
        nbv(m, weights, densities, should_cancel=lambda: True)
    assert "nbv" in covering.SOLVERS
    empty = SparseBoolMatrix.from_dense(np.zeros((4, 3), bool))
    nothing = nbv(empty, np.ones(4), np.zeros(0, np.float32))
    assert nothing.selected == [] and nothing.target_met       # nothing coverable: nothing to plan


def test_time_limit_stops_a_bridge_search(monkeypatch):
    import time

    import core.covering.greedy as greedy_module
    columns = [{0, 1, 2, 3}, {2, 3, 4, 5}, {0, 1, 4}, {1, 4, 7, 8}]     # 2 is a bridge at t_r = 0.5
    dense = np.zeros((9, 4), bool)
    for j, rows in enumerate(columns):
        dense[list(rows), j] = True
    m = SparseBoolMatrix.from_dense(dense)
    bridge = greedy_module._bridge

    def slow_bridge(state, frontier, graph, poll):
        time.sleep(0.6)            # the search outlasts the limit; its next poll stops it
        poll()
        return bridge(state, frontier, graph, poll)

    monkeypatch.setattr(greedy_module, "_bridge", slow_bridge)
    result = nbv(m, np.ones(9), np.full(m.nnz, 100.0, np.float32), threshold=0.5, time_limit=0.5)
    assert result.selected == [0, 1] and not result.target_met
    assert result.message.startswith("time limit of 0.5 s reached after 2 views, 75.00% of the coverable area")


def test_replanning_rounds_need_no_more_views_and_keep_the_session_valid():
    """Re-planning from seeded parts of the session: never more views than the plain session, fewer on some of
    these instances, every view after the first registering with an earlier one, the target met, the same
    plan from the same seed."""
    fewer = 0
    for seed in range(8):
        m, densities, weights = random_instance(seed, rows=160, cols=70, fill=0.12)
        plain = nbv(m, weights, densities, 1.0, 0.05, time_limit=60, replan_rounds=0)
        replanned = nbv(m, weights, densities, 1.0, 0.05, time_limit=60, seed=3)
        assert replanned.target_met and replanned.replan_rounds > 0
        assert len(replanned.selected) <= len(plain.selected)
        fewer += len(replanned.selected) < len(plain.selected)
        measured = m.to_dense()
        assert (measured[:, replanned.selected].any(axis=1) == measured.any(axis=1)).all()
        shared = measured.T.astype(int) @ measured.astype(int)
        register = shared / measured.sum(axis=0).max() >= 0.05
        for k in range(1, len(replanned.selected)):
            assert register[replanned.selected[k], replanned.selected[:k]].any()
        again = nbv(m, weights, densities, 1.0, 0.05, time_limit=60, seed=3)
        assert again.selected == replanned.selected
    assert fewer >= 2
