"""``jaxgfx bench grade``: how long a full grade of the solutions takes.

Grades ``solutions/`` (every public test) through the real grader, the way ``jaxgfx grade``
does, and prints the wall time, the per-module worker times and, as the peer measured in the same
run, the time of grading the stubs (which only import and raise: the fixed cost of workers).
The target is a full grade in at most 60 s on the 2-core course machine.

    jaxgfx bench grade [--solutions DIR] [--exercises DIR] [--repeat N] [--jobs N] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

__all__ = ["main", "run"]


def run(solutions: Path, exercises: Path | None, *, repeat: int = 1, jobs: int | None = None) -> dict:
    from jaxgfx.grading import grade

    out: dict = {"cpus": os.cpu_count(), "machine": platform.machine(), "jobs": jobs or os.cpu_count()}
    try:
        out["load_average_1min"] = os.getloadavg()[0]
    except OSError:
        pass
    times, res = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = grade(solutions, jobs=jobs)
        times.append(time.perf_counter() - t0)
    out["solutions_s"] = times
    out["solutions_median_s"] = statistics.median(times)
    out["score"] = f"{res.score:g} / {res.max_score:g}"
    out["tests"] = len(res.results)
    out["module_seconds"] = res.module_seconds
    out["worker_cpu_s"] = res.worker_cpu_seconds
    if exercises is not None:
        t0 = time.perf_counter()
        stub = grade(exercises, jobs=jobs)
        out["stubs_s"] = time.perf_counter() - t0
        out["stubs_score"] = f"{stub.score:g} / {stub.max_score:g}"
        out["ratio_solutions_to_stubs"] = out["solutions_median_s"] / out["stubs_s"]
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="jaxgfx bench grade", description=__doc__.splitlines()[0])
    p.add_argument("--solutions", default="solutions")
    p.add_argument("--exercises", default="exercises", help="stubs to time as the peer ('none' to skip)")
    p.add_argument("--repeat", type=int, default=1)
    p.add_argument("--jobs", type=int, default=None)
    p.add_argument("--json", help="also write the numbers here")
    args = p.parse_args(argv)
    sol = Path(args.solutions)
    if not sol.is_dir():
        print(f"jaxgfx bench grade: no folder {sol} (run from the repository root)", file=sys.stderr)
        return 2
    ex = None if args.exercises == "none" or not Path(args.exercises).is_dir() else Path(args.exercises)
    r = run(sol, ex, repeat=args.repeat, jobs=args.jobs)
    print(f"grading {sol}/ ({r['tests']} tests, {r['jobs']} workers at a time, {r['cpus']} CPUs, "
          f"load {r.get('load_average_1min', float('nan')):.1f}): {r['score']}")
    print(f"  full grade: {r['solutions_median_s']:.1f} s (median of {len(r['solutions_s'])}; "
          f"target <= 60 s: {'met' if r['solutions_median_s'] <= 60 else 'NOT met'})")
    print(f"  worker CPU time {r['worker_cpu_s']:.1f} s (over {r['jobs']} workers: the wall time on an idle "
          f"machine is about {r['worker_cpu_s'] / r['jobs']:.1f} s plus start-up)")
    for m, s in sorted(r["module_seconds"].items()):
        print(f"    {m:<24} {s:6.2f} s worker time")
    if "stubs_s" in r:
        print(f"  peer, the stubs ({r['stubs_score']}): {r['stubs_s']:.1f} s; "
              f"solutions / stubs = {r['ratio_solutions_to_stubs']:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=1) + "\n")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
