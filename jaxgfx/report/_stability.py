"""The stability section: the suite of :mod:`jaxgfx.stability` in a subprocess, every check
tabulated with its measured error, its tolerance and how its case ended."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from ._markdown import Section, _fmt, _Progress

TITLE = "Stability on stiff and extreme cases"
_STATUS = {"passed": "PASSED", "failed": "FAILED", "error": "ERROR", "xfail": "XFAIL", "xpass": "XPASS"}


class StabilityRun:
    """``python -m jaxgfx.stability`` (every case, or those ``k`` selects) in a subprocess,
    started first so that it runs while the timed sections run (its own wall time is reported;
    it times nothing itself). The suite ships with the package, so this works from an installed
    wheel as from a checkout."""

    def __init__(self, k: str | None = None):
        self.k = k
        self.tmp = tempfile.TemporaryDirectory()
        self.out = Path(self.tmp.name) / "stability.json"
        self.log = open(Path(self.tmp.name) / "stability.txt", "w+")  # noqa: SIM115 - read at the end
        env = dict(os.environ, JAX_PLATFORMS=os.environ.get("JAX_PLATFORMS", "cpu"))
        # The subprocess must run this very copy of jaxgfx (a checkout beside an installed one
        # included): the folder that holds it goes first on the subprocess's path.
        root = str(Path(__file__).resolve().parents[2])
        cmd = [sys.executable, "-c", "import sys; sys.path.insert(0, sys.argv.pop(1)); "
               "from jaxgfx.stability.__main__ import main; sys.exit(main(sys.argv[1:]))",
               root, "--json", str(self.out)]
        if k:
            cmd += ["-k", k]
        self.t0, self.t1 = time.perf_counter(), None  # t1: when the run exited (a watcher notes it)
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT, text=True, env=env,
                                     cwd=self.tmp.name)

        def watch():
            self.proc.wait()
            self.t1 = time.perf_counter()

        threading.Thread(target=watch, daemon=True).start()

    @property
    def seconds(self) -> float:
        """Wall time of the run (so far, while it runs)."""
        return (self.t1 if self.t1 is not None else time.perf_counter()) - self.t0

    def describe(self) -> str:
        return ("the whole stability suite (`jaxgfx.stability`)" if not self.k else
                f"a subset of the stability suite (`jaxgfx.stability`, cases matching `-k \"{self.k}\"`), "
                "not the whole suite")

    def section(self, bar: _Progress) -> Section:
        bar.running("waiting for the stability suite")
        self.proc.wait()
        while self.t1 is None:  # the watcher notes the exit time right after wait returns
            time.sleep(0.01)
        self.log.seek(0)
        log = self.log.read()
        self.log.close()
        outcomes = json.loads(self.out.read_text()) if self.out.exists() else None
        self.tmp.cleanup()
        bar.step("stability suite")
        if outcomes is None:  # the runner itself failed: show why instead of an empty table
            return Section("stability", TITLE, f"The stability suite did not run (exit status "
                           f"{self.proc.returncode}):\n\n```\n{log[-3000:]}\n```")
        return stability_section(outcomes, self.seconds, what=self.describe())


def stability_section(outcomes: list[dict], seconds: float, *,
                      what: str = "the whole stability suite (`jaxgfx.stability`)") -> Section:
    """The section from the runner's outcomes (``dataclasses.asdict`` of
    :class:`jaxgfx.stability.Outcome`): one row per check, the expected failures and anything
    unexpected listed above the table."""
    counts: dict[str, int] = {}
    for o in outcomes:
        counts[o["status"]] = counts.get(o["status"], 0) + 1
    summary = ", ".join(f"{v} {k}" for k, v in sorted(counts.items())) or "no cases"
    rows = ["| case | measured error | tolerance | within | test outcome |", "|---|---:|---:|:---:|---|"]
    for o in outcomes:
        for c in o["checks"]:
            note = f" {c['note']}" if c.get("note") else ""
            passed = c["error"] <= c["tol"]  # NaN compares false: not within
            rows.append(f"| {c['what']}{note} | {_fmt(c['error'])} | {_fmt(c['tol'])} | "
                        f"{'yes' if passed else '**no**'} | {_STATUS[o['status']]} |")
        if not o["checks"]:
            rows.append(f"| {o['case']} (no check recorded) | – | – | – | {_STATUS[o['status']]} |")
    xfails = [o for o in outcomes if o["status"] == "xfail"]
    xf = "\n".join(f"- `{o['case']}`: {o['reason']}" for o in xfails) or "- none"
    bad = [o for o in outcomes if o["status"] in ("failed", "error")]
    extra = ""
    if bad:
        extra += "\n\n**Unexpected outcomes:** " + "; ".join(
            f"`{o['case']}` ({_STATUS[o['status']]}: {o['reason'].splitlines()[0] if o['reason'] else ''})"
            for o in bad)
    fixed = [o for o in outcomes if o["status"] == "xpass"]
    if fixed:
        extra += ("\n\n**Fixed, still marked:** these cases are marked as known defects but now pass "
                  "(the test suite fails on them until the mark is removed): "
                  + ", ".join(f"`{o['case']}`" for o in fixed))
    md = (f"Run by the report: {what} ({summary}; {seconds:.0f} s wall, "
          "in parallel with the timed sections). Every row is one check: the measured error "
          "against an independent reference (float64 numpy, an analytic value, another method, the "
          "unscaled scene, or finite differences) and the tolerance derived in the case's comments; "
          "counts (pixels, leaves) have tolerance 0. Rows marked **no** belong to cases that failed, "
          "or to known defects (expected failures, listed below with the reason). "
          "[stability.md](stability.md) explains each case and how it is handled."
          + extra + "\n\n" + "\n".join(rows) + "\n\nExpected failures (what still fails, and why):\n\n" + xf)
    return Section("stability", TITLE, md)
