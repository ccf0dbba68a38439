"""Mutated plan files through the reader and Import Plan in the bpy wheel (issue 13): counts of each outcome.

    .venv/bin/python benchmarks/fuzz_plan_files.py --count 10000 --seed 0 [--batch 500] [--jobs 2] [--keep DIR]

Case i is made by tests/plan_mutations.py (the generator the property tests drive with Hypothesis) from
random.Random(seed * 1000003 + i), on the bases the Blender test uses: a plan of Suzanne made and exported
by the operators, whole and cut to its first 10 views. Each case's file goes through `core.plan.load_document`
and through `bpy.ops.scan_planner.import_plan(filepath=...)`, in child processes of --batch cases each, so
that a crash of the interpreter is counted (the case in flight is "crashed", written to --keep, and the batch
goes on after it) instead of ending the run. An import is checked like the test checks it: every scanner's
transform finite and a rotation, the graph's edges on existing views; a refusal must leave the scene as it was.

Prints the counts: imported / refused / crashed / tracebacks for the reader and for Import Plan, the problems
(reader and Import Plan disagreeing, unsound scenes, refusals that changed the scene, Python tracebacks on the
children's stderr), and the outcome by mutation.
"""

import argparse
import collections
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
CASE_TIMEOUT = 120.0          # seconds without a word from a child: it is hung, and killed
MARK = "@fuzz "               # the children's result lines (Blender prints its reports on stdout too)


def case_source(seed, i):
    return random.Random(seed * 1000003 + i)


# ---------------------------------------------------------------------------------------------------------------
# Child: one batch of cases in one interpreter with the extension registered.

def child(start, stop, seed, workdir):
    import importlib
    import importlib.util

    def load(path, name):
        spec = importlib.util.spec_from_file_location(name, path)
        mod = sys.modules[name] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod

    launcher = load(os.path.join(ROOT, "addon", "cli.py"), "_scan_planner_fuzz_launcher")
    pkg = launcher.load_package("_scan_planner_fuzz")
    import bpy
    plan = importlib.import_module(pkg.__name__ + ".core.plan")
    errors = importlib.import_module(pkg.__name__ + ".core.errors")
    gen = load(os.path.join(ROOT, "tests", "plan_mutations.py"), "_plan_mutations")
    checks = load(os.path.join(ROOT, "tests", "blender", "scene_checks.py"), "_scene_checks")
    pkg.register()

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_monkey_add(size=0.25)
    s = bpy.context.scene.scan_planner
    s.samples, s.candidates = 400, 200
    base_path = os.path.join(workdir, f"base-{os.getpid()}.json")
    assert bpy.ops.scan_planner.plan() == {"FINISHED"}
    assert bpy.ops.scan_planner.export_plan(filepath=base_path) == {"FINISHED"}
    with open(base_path) as fh:
        exported = json.load(fh)
    bases = [gen.first_views(json.loads(json.dumps(exported)), 10), exported]

    out = sys.stdout
    for i in range(start, stop):
        case = gen.make_case(gen.RandomSource(case_source(seed, i)), bases)
        path = os.path.join(workdir, f"case-{i}.json")
        with open(path, "wb") as fh:
            fh.write(case.data)
        out.write("\n" + MARK + json.dumps({"start": i, "kinds": case.kinds}) + "\n")
        out.flush()
        result = {"i": i, "kinds": case.kinds, "problems": []}
        try:
            plan.load_document(path)
            result["reader"] = "imported"
        except errors.PlanInputError:
            result["reader"] = "refused"
        except Exception as exc:            # noqa: BLE001  (what the fuzz looks for)
            result["reader"] = "traceback"
            result["problems"].append(f"reader raised {type(exc).__name__}: {str(exc)[:200]}")
        before = checks.snapshot()
        try:
            bpy.ops.scan_planner.import_plan(filepath=path)
            result["import"] = "imported"
            problem = checks.scene_problem(json.loads(case.data.decode("utf-8-sig")))
            if problem:
                result["problems"].append(problem)
        except RuntimeError as exc:
            if "Traceback" in str(exc):
                result["import"] = "traceback"
                result["problems"].append("Import Plan: " + str(exc).strip().splitlines()[-2][:200])
            else:
                result["import"] = "refused"
                if checks.snapshot() != before:
                    result["problems"].append("a refusal changed the scene")
        except Exception as exc:            # noqa: BLE001
            result["import"] = "traceback"
            result["problems"].append(f"Import Plan raised {type(exc).__name__}: {str(exc)[:200]}")
        if result["reader"] != result["import"]:
            result["problems"].append(f"the reader {result['reader']} it, Import Plan {result['import']} it")
        out.write("\n" + MARK + json.dumps(result) + "\n")
        out.flush()
        os.unlink(path)
    out.write("\n" + MARK + json.dumps({"done": True}) + "\n")
    out.flush()
    sys.stderr.flush()
    os._exit(0)                             # never bpy's teardown: its crash would not be a case's


# ---------------------------------------------------------------------------------------------------------------
# Parent: batches in child processes, crashes counted.

def run_batch(start, stop, seed, workdir, keep, results, lock):
    """Run cases start..stop-1, restarting after a crash; appends per-case dicts to `results`."""
    while start < stop:
        proc = subprocess.Popen([sys.executable, os.path.abspath(__file__), "--child", str(start), str(stop),
                                 "--seed", str(seed), "--workdir", workdir], cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        err_lines = []
        reader = threading.Thread(target=lambda: err_lines.extend(proc.stderr), daemon=True)
        reader.start()
        in_flight, done = None, False
        timer = threading.Timer(CASE_TIMEOUT, proc.kill)
        timer.start()
        for line in proc.stdout:
            timer.cancel()
            timer = threading.Timer(CASE_TIMEOUT, proc.kill)
            timer.start()
            if MARK not in line:        # a report of Blender's may end without a newline: the mark follows it
                continue
            msg = json.loads(line[line.index(MARK) + len(MARK):])
            if "start" in msg:
                in_flight = msg
            elif "done" in msg:
                done = True
            else:
                with lock:
                    results.append(msg)
                start, in_flight = msg["i"] + 1, None
        timer.cancel()
        code = proc.wait()
        reader.join(timeout=10)
        tracebacks = sum("Traceback (most recent call last)" in line for line in err_lines)
        with lock:
            results.append({"stderr_tracebacks": tracebacks})
        if done:
            return
        # The child died: the case in flight crashed it (or, before any case, the start-up did).
        if in_flight is None:
            raise RuntimeError(f"a child died before its first case (exit {code}):\n{''.join(err_lines)[-3000:]}")
        i = in_flight["start"]
        saved = ""
        if keep:
            os.makedirs(keep, exist_ok=True)
            src = os.path.join(workdir, f"case-{i}.json")
            if os.path.exists(src):
                saved = shutil.copy(src, os.path.join(keep, f"crash-{seed}-{i}.json"))
        with lock:
            results.append({"i": i, "kinds": in_flight["kinds"], "reader": "crashed", "import": "crashed",
                            "problems": [f"the interpreter died (exit {code}) {saved}".strip()]})
        start = i + 1


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--count", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batch", type=int, default=500, help="cases per child process")
    p.add_argument("--jobs", type=int, default=2, help="child processes at once")
    p.add_argument("--keep", help="folder for the files of cases that crashed or went wrong")
    p.add_argument("--child", nargs=2, type=int, help=argparse.SUPPRESS)
    p.add_argument("--workdir", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        return child(args.child[0], args.child[1], args.seed, args.workdir)

    t0 = time.perf_counter()
    results, lock = [], threading.Lock()
    batches = [(s, min(s + args.batch, args.count)) for s in range(0, args.count, args.batch)]
    with tempfile.TemporaryDirectory(prefix="fuzz-plans-") as workdir:
        pending, failures, threads = list(batches), [], []

        def worker():
            while not failures:
                with lock:
                    if not pending:
                        return
                    start, stop = pending.pop(0)
                try:
                    run_batch(start, stop, args.seed, workdir, args.keep, results, lock)
                except Exception as exc:    # noqa: BLE001  (reported below, the run stops)
                    failures.append(exc)

        for _ in range(max(1, args.jobs)):
            threads.append(threading.Thread(target=worker))
            threads[-1].start()
        for t in threads:
            t.join()
    if failures:
        sys.stderr.write(f"fuzz_plan_files: {failures[0]}\n")
        return 2
    seconds = time.perf_counter() - t0

    cases = sorted((r for r in results if "i" in r), key=lambda r: r["i"])
    stderr_tracebacks = sum(r.get("stderr_tracebacks", 0) for r in results)
    outcomes = ("imported", "refused", "crashed", "traceback")
    print(f"fuzz_plan_files: {len(cases)} cases, seed {args.seed}, {len(batches)} batches of <= {args.batch} in "
          f"{args.jobs} processes, {seconds:.0f} s")
    print(f"{'':14}{'cases':>8}{'imported':>10}{'refused':>9}{'crashed':>9}{'tracebacks':>12}")
    for who, key in (("reader", "reader"), ("Import Plan", "import")):
        c = collections.Counter(r[key] for r in cases)
        print(f"{who:14}{len(cases):>8}" + "".join(f"{c[o]:>{w}}" for o, w in zip(outcomes, (10, 9, 9, 12))))
    problems = [r for r in cases if r["problems"]]
    print(f"problems: {len(problems)} cases (disagreements, unsound scenes, changed scenes, crashes, tracebacks); "
          f"Python tracebacks on the children's stderr: {stderr_tracebacks}")
    for r in problems[:20]:
        print(f"  case {r['i']} {'+'.join(r['kinds'])}: {'; '.join(r['problems'])}")
    if args.keep and problems:
        os.makedirs(args.keep, exist_ok=True)
        with open(os.path.join(args.keep, f"problems-{args.seed}.json"), "w") as fh:
            json.dump(problems, fh, indent=1)
    by_kind = collections.defaultdict(collections.Counter)
    for r in cases:
        for kind in set(r["kinds"]):
            by_kind[kind][r["import"]] += 1
    print(f"\n{'by mutation':22}{'cases':>8}{'imported':>10}{'refused':>9}{'crashed':>9}{'tracebacks':>12}")
    for kind in sorted(by_kind):
        c = by_kind[kind]
        print(f"{kind:22}{sum(c.values()):>8}" + "".join(f"{c[o]:>{w}}" for o, w in zip(outcomes, (10, 9, 9, 12))))
    return 1 if problems or stderr_tracebacks else 0


if __name__ == "__main__":
    sys.exit(main())
