"""Property-based tests of the view-plan reader (Hypothesis) and its JSON Schema.

Generated valid plans (tests/plan_mutations.py) are accepted by `load_document` and by
schema/view-plan-1.json; mutated ones (types, values, missing keys, indices out of range, NaN and infinities,
huge arrays, unknown keys, broken files) are either accepted, and then hold together, or refused with a
one-line PlanInputError; nothing else is ever raised. Schema and reader judge every case alike, except by the
rules only the reader states (PlanRuleError: see its docstring and the schema's description).
"""

import json
import math
import os
import random

import pytest

# Test-only packages (requirements.txt): the core tier still runs on numpy and pytest alone without them.
jsonschema = pytest.importorskip("jsonschema")
pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, event, given, settings  # noqa: E402
from hypothesis.configuration import set_hypothesis_home_dir  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from core.errors import PlanFormatError, PlanInputError
from core.mesh import TargetMesh
from core.pipeline import PlanSettings, plan_scan
from core.plan import PlanRuleError, load_document, validate_document
from core.raycast import NumpyRayCaster
from core.sensors import preset
from helpers import box, merge
from plan_mutations import HypothesisSource, RandomSource, make_case, strict_json, valid_plan

# Hypothesis keeps its files in tests/ (as pytest does), never in the extension folder that `make extension` zips.
set_hypothesis_home_dir(os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), ".hypothesis"))
SCHEMA_PATH = os.path.join(os.path.dirname(__file__), "..", "..", "schema", "view-plan-1.json")
FAST = dict(deadline=None, derandomize=True, database=None,
            suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                   HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def schema():
    with open(SCHEMA_PATH, encoding="utf-8") as fh:
        return jsonschema.Draft202012Validator(json.load(fh))


@pytest.fixture(scope="module")
def bases():
    """Real plans: a triangulation plan of two blocks and a tls plan around them."""
    mesh = TargetMesh.from_arrays(*merge(box((-0.05, -0.05, 0.0), (0.05, 0.05, 0.06)),
                                         box((-0.02, -0.02, 0.06), (0.03, 0.02, 0.1))), name="blocks")
    caster = NumpyRayCaster(mesh.vertices, mesh.faces)
    tri = plan_scan(mesh, PlanSettings(sensor=preset("desktop-triangulation"), samples=200, candidates=100, seed=2),
                    caster).document
    big = TargetMesh.from_arrays(mesh.vertices * 20, mesh.faces, name="blocks")
    tls = plan_scan(big, PlanSettings(sensor=preset("phase-shift-tls"), samples=200, candidates=40, seed=2),
                    NumpyRayCaster(big.vertices, big.faces)).document
    return [json.loads(json.dumps(tri)), json.loads(json.dumps(tls))]


def judge(path):
    """('ok', doc) | ('rule', message) | ('refused', message) of the reader on a file."""
    try:
        return "ok", load_document(path)
    except PlanRuleError as exc:
        return "rule", str(exc)
    except PlanInputError as exc:
        return "refused", str(exc)


def check_accepted(doc):
    """What an accepted plan guarantees the scene builder, checked independently of the reader."""
    views = doc["views"]
    k = len(views)
    for i, view in enumerate(views):
        assert view["id"] == i and type(view["id"]) is int
        assert type(view["candidate"]) is int and 0 <= view["candidate"] < doc["candidates"]["count"]
        for key in ("position", "direction", "up"):
            assert len(view[key]) == 3 and all(math.isfinite(c) for c in view[key])
        a, u = view["direction"], view["up"]
        assert math.isclose(math.hypot(*a), 1, abs_tol=1e-3) and math.isclose(math.hypot(*u), 1, abs_tol=1e-3)
        cross = (a[1] * u[2] - a[2] * u[1], a[2] * u[0] - a[0] * u[2], a[0] * u[1] - a[1] * u[0])
        assert math.hypot(*cross) > 1e-4
        assert all(type(j) is int and 0 <= j < i for j in view["registers_with"])
        assert 0 <= view["coverage_after"] <= 1 and 0 <= view["new_points"] < 2 ** 31
    pairs = [(a, b) for a, b, _ in doc["registration"]["edges"]]
    assert all(type(a) is int and type(b) is int and 0 <= a < b < k for a, b in pairs)
    assert len(set(pairs)) == len(pairs)
    assert all(0 <= s <= 1 for _, _, s in doc["registration"]["edges"])
    json.dumps(doc, allow_nan=False)          # the scene keeps it as text: it must be JSON


def check_refusal(verdict, message):
    assert verdict in ("rule", "refused")
    assert "\n" not in message and len(message) < 600, message
    assert message.startswith(("view plan ", "not a view plan", "no such plan file")) or " is not " in message \
        or "larger than a view plan" in message, message


def check_agreement(schema, case, verdict, message):
    """Schema and reader agree on a strict-JSON document, but for the reader-only rules."""
    if case.doc is None or not strict_json(case.doc) or len(case.data) > 200_000:
        return None
    by_schema = schema.is_valid(json.loads(case.data))
    if verdict == "ok":
        assert by_schema, f"{case.kinds}: the reader accepts what the schema refuses: " \
                          f"{next(schema.iter_errors(json.loads(case.data))).message[:300]}"
    elif by_schema:
        assert verdict == "rule", f"{case.kinds}: the schema accepts what the reader refuses: {message}"
    return by_schema


@settings(max_examples=40, **FAST)
@given(data=st.data())
def test_generated_plans_are_valid_for_reader_and_schema(bases, schema, tmp_path, data):
    doc = valid_plan(HypothesisSource(data), bases)
    assert schema.is_valid(doc), next(schema.iter_errors(doc)).message
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(doc))
    check_accepted(load_document(path))


@settings(max_examples=200, **FAST)
@given(data=st.data())
def test_mutated_plans_are_accepted_whole_or_refused_in_one_line(bases, schema, tmp_path, data):
    case = make_case(HypothesisSource(data), bases, mutate=True)
    path = tmp_path / "plan.json"
    path.write_bytes(case.data)
    verdict, result = judge(path)
    if verdict == "ok":
        check_accepted(result)
    else:
        check_refusal(verdict, result)
    event(f"{verdict}, schema {check_agreement(schema, case, verdict, result)}")


def test_schema_and_reader_agree_on_a_corpus(bases, schema, tmp_path):
    """A fixed corpus of good and bad files; the counts show it holds every kind of verdict."""
    outcomes = {"ok": 0, "both refuse": 0, "reader only": 0, "not JSON": 0}
    path = tmp_path / "plan.json"
    for i in range(250):
        case = make_case(RandomSource(random.Random(i)), bases)
        path.write_bytes(case.data)
        verdict, result = judge(path)
        by_schema = check_agreement(schema, case, verdict, result)
        if verdict == "ok":
            check_accepted(result)
            outcomes["ok"] += 1
        elif by_schema is None:
            outcomes["not JSON"] += 1
        else:
            outcomes["reader only" if by_schema else "both refuse"] += 1
    assert outcomes["ok"] >= 50 and outcomes["both refuse"] >= 50 and outcomes["reader only"] >= 25 \
        and outcomes["not JSON"] >= 10, outcomes


def test_the_real_plans_validate(bases, schema):
    for doc in bases:
        schema.validate(doc)
        validate_document(doc)
    assert bases[1]["sensor"]["type"] == "tls" and bases[1]["views"]


def test_reader_refusals_are_format_errors():
    assert issubclass(PlanRuleError, PlanFormatError)
