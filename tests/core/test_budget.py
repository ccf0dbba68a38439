"""The memory estimate of a run (core/budget.py): its terms, the pilot's fill bound, refusals and the running check.

Nothing here allocates what it estimates: oversized runs are refused by arithmetic and a pilot of a few
thousand pairs, against an `Available` given by the test (or the process's own limits in a subprocess).
"""

import inspect
import os
import subprocess
import sys
import time

import pytest

from core import budget, measurability, pipeline, sampling
from core.candidates import generate
from core.errors import PlanInputError, PlanTooLarge
from core.mesh import TargetMesh
from core.pipeline import PlanSettings, plan_scan
from core.raycast import NumpyRayCaster
from core.sensors import preset
from helpers import box, merge

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
GB = 1e9


@pytest.fixture(scope="module")
def blocks():
    mesh = TargetMesh.from_arrays(*merge(box((-0.05, -0.05, 0.0), (0.05, 0.05, 0.06)),
                                         box((-0.02, -0.02, 0.06), (0.03, 0.02, 0.1))), name="blocks")
    return mesh, NumpyRayCaster(mesh.vertices, mesh.faces)


def settings(samples=300, candidates=150, **kw):
    return PlanSettings(sensor=preset("desktop-triangulation"), samples=samples, candidates=candidates, seed=1,
                        **kw).validated()


def available(n_bytes, source="available memory"):
    return budget.Available(float(n_bytes), source, {source: float(n_bytes)})


SHAPE = budget.Shape(method="normal-offset", solver="registration-greedy", threshold=0.2)


def test_the_sampling_term_is_the_samplers_own_oversampling():
    assert budget.OVERSAMPLE == inspect.signature(sampling.sample_surface).parameters["oversample"].default == 16
    small, large = (budget.stage_bytes(SHAPE, s, 1000, 500, 0)["sampling"] for s in (1000, 2000))
    assert large - small == pytest.approx(1000 * budget.OVERSAMPLE * budget.DENSE_POINT_BYTES)


def test_the_matrix_terms_grow_with_the_pairs():
    a = budget.stage_bytes(SHAPE, 10_000, 10_000, 70_000, 1e7)
    b = budget.stage_bytes(SHAPE, 10_000, 10_000, 70_000, 2e7)
    assert b["measurability"] - a["measurability"] == pytest.approx(1e7 * budget.ASSEMBLY_PAIR_BYTES)
    assert b["covering"] > a["covering"] and b["outputs"] > a["outputs"]
    assert b["sampling"] == a["sampling"] and b["candidates"] == a["candidates"]


def test_the_hierarchical_proofs_count_where_the_bvh_tree_takes_them():
    """measurability.auto_method takes the proofs on Blender's BVH tree from 10 M pairs on, or 2 M with the
    compiled kernels; the estimate counts their memory exactly where it takes them."""
    bvh = budget.Shape(method="normal-offset", solver="registration-greedy", threshold=0.2, caster="bvh")
    embree = budget.Shape(method="normal-offset", solver="registration-greedy", threshold=0.2, caster="embree")
    for s, v, numpy_proofs, compiled_proofs in ((1000, 1000, False, False), (2000, 1000, False, True),
                                                (4000, 2000, False, True), (5000, 2000, True, True)):
        assert (measurability.auto_method("bvh", s, v, True, kernels=False) == "hierarchical") == numpy_proofs
        assert (measurability.auto_method("bvh", s, v, True, kernels=True) == "hierarchical") == compiled_proofs
    for s, v in ((2000, 2000), (4000, 2000), (5000, 2000), (10_000, 10_000)):
        proofs = measurability.auto_method("bvh", s, v, with_mesh=True) == "hierarchical"
        assert proofs == (s * v >= (measurability.HIERARCHICAL_MIN_PAIRS_COMPILED
                                    if measurability.kernels_for(s, v) else measurability.HIERARCHICAL_MIN_PAIRS))
        assert measurability.auto_method("embree", s, v, with_mesh=True) == "culling"
        assert measurability.auto_method("bvh", s, v, with_mesh=False) == "culling"
        extra = budget.stage_bytes(bvh, s, v, 70_000, 0.1 * s * v)["measurability"] - \
            budget.stage_bytes(embree, s, v, 70_000, 0.1 * s * v)["measurability"]
        assert extra == pytest.approx(budget.HIERARCHICAL_BYTES + budget.HIERARCHICAL_BLOCK_SHARE * s * v
                                      if proofs else 0)


def test_each_measurability_thread_counts_its_own_working_set():
    """With a caster threads may share, the view cells run on measurability.workers_for threads from
    PARALLEL_MIN_PAIRS on: the estimate counts a loop's working set (and the numpy caster's chunk) for each."""
    shared = budget.Shape(method="tripod-grid", solver="registration-greedy", threshold=0.2, caster="numpy",
                          cast_bytes=3e8, thread_safe=True)
    alone = budget.Shape(method="tripod-grid", solver="registration-greedy", threshold=0.2, caster="numpy",
                         cast_bytes=3e8)
    for s, v in ((500, 500), (2000, 3000), (20_000, 3000)):
        workers = measurability.workers_for(True, s, v)
        assert workers == (1 if s * v < measurability.PARALLEL_MIN_PAIRS else
                           min(measurability.MAX_WORKERS, len(os.sched_getaffinity(0))))
        extra = budget.stage_bytes(shared, s, v, 700, 0.2 * s * v)["measurability"] - \
            budget.stage_bytes(alone, s, v, 700, 0.2 * s * v)["measurability"]
        assert extra == pytest.approx((workers - 1) * (budget.MEASURE_LOOP_BYTES + 3e8))


@pytest.mark.parametrize("solver", ["greedy", "registration-greedy", "best", "exact"])
@pytest.mark.parametrize("method", ["normal-offset", "view-sphere", "tripod-grid"])
def test_the_estimate_is_monotone_in_every_size(method, solver):
    shape = budget.Shape(method=method, solver=solver, threshold=0.2)
    base = budget.estimate(shape, 5000, 4000, 10_000, 0.1).peak
    for grown in (budget.estimate(shape, 10_000, 4000, 10_000, 0.1), budget.estimate(shape, 5000, 8000, 10_000, 0.1),
                  budget.estimate(shape, 5000, 4000, 20_000, 0.1), budget.estimate(shape, 5000, 4000, 10_000, 0.2)):
        assert grown.peak >= base


def test_bunny_sized_runs_estimate_near_their_measured_peak():
    # The bunny at 10,000 x 10,000 (69,451 faces, 12.0 M measurable pairs; the pilot's footprint share 0.66)
    # peaked 0.46 GB above its start.
    shape = budget.Shape(method="normal-offset", solver="registration-greedy", threshold=0.2, footprint_share=0.66)
    est = budget.estimate(shape, 10_000, 10_000, 69_451, 0.0, pairs=12_024_884)
    assert 0.46 * GB < est.peak < 1.0 * GB
    assert est.largest in ("measurability", "covering")      # the matrix, as it is assembled or covered


def test_oversized_sizes_need_more_than_any_machine_has():
    huge = [budget.estimate(SHAPE, 30_000_000, 1000, 968, 0.003), budget.estimate(SHAPE, 2000, 50_000_000, 968, 0.003),
            budget.estimate(SHAPE, 2_000_000, 2_000_000, 968, 0.003)]
    assert all(e.peak > 60 * GB for e in huge)


def test_formatting():
    assert budget.format_bytes(41.3e9) == "41 GB" and budget.format_bytes(2.64e9) == "2.6 GB"
    assert budget.format_bytes(850e6) == "850 MB"
    assert budget.round_down(4_123_456) == 4_100_000 and budget.round_down(99) == 99
    assert budget.largest_fitting(lambda k: k <= 37, 100) == 37
    assert budget.largest_fitting(lambda k: False, 100) == 0


def test_a_run_that_fits_at_any_fill_starts_without_a_pilot(blocks):
    mesh, caster = blocks
    t = time.perf_counter()
    b = budget.check(mesh, settings(), caster, available(100 * GB))
    assert time.perf_counter() - t < 0.1
    assert b.fill_source == "worst case" and b.pilot is None and b.estimate.fill == 1.0
    assert b.max_pairs == 300 * 150        # every pair fits
    json = b.to_json()
    assert json["estimate_bytes"] == int(b.estimate.peak) and json["available_bytes"] == int(100 * GB)


def test_the_pilots_fill_bound_is_above_the_real_fill(blocks):
    mesh, caster = blocks
    s = settings(samples=400, candidates=200)
    found = budget.pilot(mesh, s, caster)
    assert 0 < found.fill <= found.fill_bound <= 1
    samples = sampling.sample_surface(mesh, s.samples, s.seed)
    cands = generate(s.method, mesh, s.sensor, s.candidates, s.seed, caster)
    m = measurability.compute(samples, cands, s.sensor, caster, mesh.epsilon)
    assert m.nnz / (s.samples * s.candidates) <= found.fill_bound
    assert found.candidates == min(s.candidates, budget.PILOT_CANDIDATES["normal-offset"])


def test_a_run_that_does_not_fit_is_refused_in_under_a_second_with_what_would(blocks):
    mesh, caster = blocks
    s = settings(samples=200_000, candidates=100_000)
    t = time.perf_counter()
    with pytest.raises(PlanTooLarge) as info:
        budget.check(mesh, s, caster, available(2 * GB))
    assert time.perf_counter() - t < 1.0
    text = str(info.value)
    assert isinstance(info.value, PlanInputError) and "\n" not in text
    assert text.startswith("about ") and " needed, 2.0 GB available: use at most " in text
    assert "from a pilot" in text
    # What it suggests fits.
    found = budget.pilot(mesh, s, caster)
    shape = budget.shape_of(s, caster, found.footprint_share)
    hint = text.split("use at most ")[1].split(" samples with ")[0]
    fewer = int(hint.replace(",", ""))
    assert budget.estimate(shape, fewer, 100_000, len(mesh.faces), found.fill_bound).peak <= 2 * GB
    assert budget.estimate(shape, 200_000, 100_000, len(mesh.faces), found.fill_bound).peak > 2 * GB


def test_the_limit_is_named_when_it_is_not_the_machines_memory(blocks):
    mesh, caster = blocks
    with pytest.raises(PlanTooLarge, match=r"1\.0 GB available \(address-space limit \(ulimit -v\)\)"):
        budget.check(mesh, settings(samples=200_000, candidates=100_000), caster,
                     available(1 * GB, "address-space limit (ulimit -v)"))


def test_plan_scan_refuses_before_any_stage(blocks, monkeypatch):
    mesh, caster = blocks
    monkeypatch.setattr(budget, "available_memory", lambda: available(1 * GB))
    seen = []
    with pytest.raises(PlanTooLarge, match="needed, 1.0 GB available"):
        plan_scan(mesh, settings(samples=200_000, candidates=100_000), caster, progress=lambda f, t: seen.append(t))
    assert seen == []


def test_a_matrix_growing_past_the_budget_stops_the_measurability_stage(blocks):
    mesh, caster = blocks
    s = settings()
    b = budget.check(mesh, s, caster, available(100 * GB))
    b.max_pairs = 1000                       # as if the memory held 1,000 pairs
    seen = []
    with pytest.raises(PlanTooLarge, match=r"the measurability matrix passed [\d,]+ measurable pairs after "
                                           r"[\d,]+ of 150 candidates") as info:
        plan_scan(mesh, s, caster, budget=b, progress=lambda f, t: seen.append(t))
    assert "needed, 100 GB available" in str(info.value)
    assert any(t.startswith("measurability") for t in seen) and not any(t.startswith("covering") for t in seen)


def test_check_pairs_is_silent_within_the_budget():
    b = budget.Budget(budget.estimate(SHAPE, 100, 100, 10, 1.0), available(GB), SHAPE, "worst case", None, 5000)
    b.check_pairs(5000, 50, 100)
    with pytest.raises(PlanTooLarge):
        b.check_pairs(5001, 50, 100)
    budget.Budget(b.estimate, budget.Available(None, "unknown"), SHAPE, "worst case", None, None).check_pairs(
        10 ** 12, 1, 100)


def test_the_plan_records_its_budget(blocks):
    mesh, caster = blocks
    result = plan_scan(mesh, settings(), caster)
    memory = result.document["diagnostics"]["memory"]
    assert memory["estimate_bytes"] > 0 and memory["fill_source"] in ("worst case", "pilot")
    assert memory["max_pairs"] is None or memory["max_pairs"] >= result.matrix.nnz


def test_available_memory_reads_the_machine_and_the_address_space_limit():
    here = budget.available_memory()
    if sys.platform.startswith("linux"):
        assert here.bytes > 0 and "available memory" in here.all
    # A real limit in a child process: its headroom is what is left under it.
    code = ("import resource; resource.setrlimit(resource.RLIMIT_AS, (3 * 10**9, resource.RLIM_INFINITY)); "
            "from core import budget; a = budget.available_memory(); print(a.source, int(a.bytes))")
    if not sys.platform.startswith("linux"):
        pytest.skip("RLIMIT_AS and /proc/self/status are Linux's")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60,
                         env={**os.environ, "PYTHONPATH": ROOT})
    assert out.returncode == 0, out.stderr
    source, n = out.stdout.rsplit(" ", 1)
    if source == "address-space limit (ulimit -v)":
        assert 0 < int(n) < 3 * 10 ** 9
    else:                                    # a machine with less than 3 GB available
        assert int(n) < 3 * 10 ** 9


def test_settings_validation_is_unchanged_by_the_budget():
    assert pipeline.PlanSettings(sensor=preset("desktop-triangulation"), samples=10 ** 9).validated()
