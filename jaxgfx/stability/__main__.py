"""``python -m jaxgfx.stability [-k EXPR] [--json FILE]``: run the stability suite.

Prints one line per case; ``--json`` writes every outcome with its checks (what ``jaxgfx report``
reads). Exits 1 when a case fails unexpectedly (an expected failure is not one)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

from . import run

UNEXPECTED = ("failed", "error", "xpass")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m jaxgfx.stability", description=__doc__.split("\n\n")[0])
    p.add_argument("-k", default=None, metavar="EXPR",
                   help="run only the cases whose names match, in pytest's -k syntax "
                        "(e.g. \"shininess or tangent_plane\")")
    p.add_argument("--json", default=None, metavar="FILE", help="write every outcome and check here")
    a = p.parse_args(argv)

    def show(o):
        print(f"{o.status.upper():7s} {o.case} ({o.seconds:.1f} s)"
              + (f" - {o.reason.splitlines()[0]}" if o.reason else ""), flush=True)

    try:
        outcomes = run(a.k, on_case=show)
    except ValueError as e:
        p.error(str(e))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump([dataclasses.asdict(o) for o in outcomes], fh, indent=1)
    return 1 if any(o.status in UNEXPECTED for o in outcomes) else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
