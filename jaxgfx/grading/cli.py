"""``jaxgfx grade``: grade exercises, build references, batch grading, Gradescope bundles.

    jaxgfx grade [PATH] [--json results.json] [--csv FILE] [--timeout S] [--hidden DIR]
    jaxgfx grade --build-references [--hidden DIR --seed S] [--modules M ...]
    jaxgfx grade --batch DIR [--out DIR] [--resume]
    jaxgfx grade --gradescope-bundle autograder.zip [--hidden DIR]
    jaxgfx grade --make-stubs [--solutions DIR] [PATH]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="jaxgfx grade", description="grade the course exercises")
    p.add_argument("path", nargs="?", default=None,
                   help="folder of exercise modules NN_topic.py (default: exercises/)")
    p.add_argument("--json", help="write Gradescope's results.json here")
    p.add_argument("--csv", help="write one row per test (per student in --batch) here")
    p.add_argument("--timeout", type=float, default=20.0, help="seconds per test, compilation included (20)")
    p.add_argument("--memory", type=int, default=4096,
                   help="MB of address space per worker on top of the JAX runtime (4096; 0: no limit)")
    p.add_argument("--jobs", type=int, default=None, help="workers at a time (default: CPUs)")
    p.add_argument("--hidden", help="hidden test folder (grading), or where to build one (--build-references)")
    p.add_argument("--no-public", action="store_true", help="only the --hidden tests")
    p.add_argument("--only", action="append", help="run only tests matching this pattern (repeatable)")
    p.add_argument("--modules", nargs="+", help="run / build only these modules (e.g. 01_transforms)")
    p.add_argument("--feedback", default="grade-feedback",
                   help="folder for image-diff PNGs of failing image tests (default grade-feedback/; 'none' to skip)")
    p.add_argument("--drop-user", help="as root, run workers as this user (default nobody)")
    p.add_argument("--hidden-digest", metavar="SHA256",
                   help="the hidden set's manifest digest (printed when it was built): refuse a set that differs")
    p.add_argument("--quiet", action="store_true", help="only the table, no details of failures")
    p.add_argument("--no-progress", action="store_true", help="no live progress line")
    g = p.add_argument_group("instructor")
    g.add_argument("--build-references", action="store_true",
                   help="regenerate the public references (or, with --hidden DIR, a hidden set)")
    g.add_argument("--seed", type=int, default=None, help="seed of the test inputs (public: 0; hidden: pick another)")
    g.add_argument("--batch", help="grade every subfolder of this folder (one per student)")
    g.add_argument("--out", default="grades", help="output folder of --batch (default grades/)")
    g.add_argument("--resume", action="store_true", help="--batch: skip students already graded")
    g.add_argument("--gradescope-bundle", metavar="ZIP", help="write the Gradescope autograder zip")
    g.add_argument("--make-stubs", action="store_true",
                   help="regenerate exercise stubs (PATH, default exercises/) from --solutions")
    g.add_argument("--solutions", default="solutions", help="solutions folder for --make-stubs (solutions/)")
    return p


def _build(args) -> int:
    from .references import build_references, public_dir

    if args.hidden:
        seed = 1 if args.seed is None else args.seed
        if seed == 0:
            print("jaxgfx grade: --seed 0 gives the public inputs; choose another seed for a hidden set",
                  file=sys.stderr)
            return 2
        out, set_name = Path(args.hidden), "hidden"
    else:
        seed = 0 if args.seed is None else args.seed
        out, set_name = public_dir(), "public"
    m = build_references(out, seed=seed, set_name=set_name, modules=args.modules)
    print(f"wrote {m['tests']} {set_name} tests ({m['points']:g} points, seed {seed}) to {out}")
    print(f"manifest digest {m['digest']}")
    print(f"manifest.json sha256 {m['manifest_sha256']} (keep it apart from the folder; grade with "
          "--hidden-digest to refuse an edited set)")
    return 0


def _progress_printer(enabled: bool):
    if not enabled or not sys.stderr.isatty():
        return None
    count = [0]

    def show(r) -> None:
        count[0] += 1
        mark = "." if r.status == "passed" else "x"
        sys.stderr.write(f"\r{count[0]:4d} tests graded {mark} {r.id[:60]:<60}")
        sys.stderr.flush()

    return show


def _grade(args) -> int:
    from ._grade import grade
    from .references import ReferenceError
    from .report import format_table, write_csv, write_results_json

    path = Path(args.path or "exercises")
    if not path.exists():
        print(f"jaxgfx grade: {path} does not exist (pass the folder with your NN_topic.py files)", file=sys.stderr)
        return 2
    feedback = None if str(args.feedback).lower() == "none" else Path(args.feedback)
    show = _progress_printer(not args.no_progress)
    try:
        res = grade(path, hidden=args.hidden, public=not args.no_public, only=args.only, modules=args.modules,
                    timeout=args.timeout, memory_mb=args.memory or None, jobs=args.jobs,
                    feedback_dir=feedback, drop_user=args.drop_user, on_result=show,
                    hide=[str(Path(args.json).resolve().parent)] if args.json else [],
                    digests={str(Path(args.hidden)): args.hidden_digest} if args.hidden and args.hidden_digest else None)
    except (ReferenceError, ValueError, FileNotFoundError) as e:
        print(f"jaxgfx grade: {e}", file=sys.stderr)
        return 2
    if show is not None:
        sys.stderr.write("\r" + " " * 80 + "\r")
    print(format_table(res, details=not args.quiet))
    if args.json:
        write_results_json(res, args.json)
        print(f"wrote {args.json}")
    if args.csv:
        write_csv([(path.name, res)], args.csv)
        print(f"wrote {args.csv}")
    return 0


def _batch(args) -> int:
    from .batch import grade_batch

    results = grade_batch(args.batch, out_dir=args.out, csv_path=args.csv, resume=args.resume,
                          progress=not args.no_progress, hidden=args.hidden, public=not args.no_public,
                          only=args.only, modules=args.modules, timeout=args.timeout,
                          memory_mb=args.memory or None, jobs=args.jobs, drop_user=args.drop_user,
                          digests={str(Path(args.hidden)): args.hidden_digest}
                          if args.hidden and args.hidden_digest else None)
    for student, res in results.items():
        if isinstance(res, str):
            print(f"{student:<24} {res}")
        else:
            print(f"{student:<24} {res.score:g} / {res.max_score:g}")
    print(f"wrote {args.out}/ (results.json per student, grades.csv, summary.csv)")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.build_references:
        return _build(args)
    if args.make_stubs:
        from .stubs import write_stubs

        written = write_stubs(args.solutions, args.path or "exercises")
        print(f"wrote {len(written)} stubs to {args.path or 'exercises'}/")
        return 0
    if args.gradescope_bundle:
        from .gradescope import build_bundle

        out = build_bundle(args.gradescope_bundle, hidden_dir=args.hidden, timeout=args.timeout,
                           memory_mb=args.memory or 4096, drop_user=args.drop_user or "nobody")
        print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB); upload it as the Gradescope autograder")
        return 0
    if args.batch:
        return _batch(args)
    return _grade(args)


if __name__ == "__main__":  # pragma: no cover - run_autograder calls python -m jaxgfx.grading.cli
    sys.exit(main())
