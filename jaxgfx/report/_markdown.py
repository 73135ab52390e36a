"""Writing a section: progress bars, plots, numbers and tables in Markdown."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._measure import Curve


class _Progress:
    """One progress bar per section (tqdm on stderr): its steps, and what is running now."""

    def __init__(self, total: int = 0, enabled: bool = False, section: str = ""):
        self.bar, self.section = None, section
        if enabled:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, unit="step", desc=f"{section:<12}", file=sys.stderr,
                            bar_format="{desc} {bar:20} {n_fmt}/{total_fmt} [{elapsed}]{postfix}")

    def running(self, what: str):
        """Say what the section is doing now (before a long step)."""
        if self.bar is not None:
            self.bar.set_postfix_str(what[:48])

    def step(self, what: str, n: int = 1):
        """One step done (``what``)."""
        if self.bar is not None:
            self.bar.set_postfix_str(what[:48])
            self.bar.update(n)

    def close(self):
        if self.bar is not None:
            self.bar.close()


@dataclass
class Section:
    """One written section: its anchor name, title, Markdown body, figure and wall time."""

    name: str
    title: str
    markdown: str
    figure: str | None = None
    seconds: float = 0.0


# ----------------------------------------------------------------------------------------------
# Plots


def _figure(path: Path, curves: list[Curve], *, xlabel: str, ylabel: str = "relative RMSE",
            x: str = "time", title: str = "") -> str | None:
    """Draw ``curves`` log-log into ``path``; returns the file name, or ``None`` where
    matplotlib (the optional ``report`` extra) is not installed: the tables are written anyway."""
    try:
        import matplotlib
    except ImportError:
        return None

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.2, 3.4), dpi=90)
    for c in curves:
        xs = c.times if x == "time" else c.values
        ax.loglog(xs, c.errors, "o-", ms=3, lw=1.2, label=c.label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=9)
    ax.grid(True, which="both", lw=0.3, alpha=0.5)
    ax.legend(fontsize=7, frameon=False)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path.name


_IMG_LINK = ["img"]  # how the Markdown file links to the image folder (set by run_sections)


def _link(name: str) -> str:
    return f"{_IMG_LINK[0]}/{name}" if _IMG_LINK[0] else name


def _picture(alt: str, fig: str | None) -> str:
    """The Markdown image for ``fig``, or a note saying how to get the plot drawn."""
    if fig is None:
        return ("_No plot: matplotlib is not installed (`pip install -e \".[report]\"` draws it); "
                "the table below has the same numbers._\n\n")
    return f"![{alt}]({_link(fig)})\n\n"


def _fmt(x, digits=3) -> str:
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if x is None or not np.isfinite(x):
        return "–"
    return f"{x:.{digits}g}"


def _curve_table(curves: list[Curve], param: str, error: str = "relative RMSE") -> str:
    rows = [f"| curve | {param} | {error} | run time (s) | compile (s) |", "|---|---:|---:|---:|---:|"]
    for c in curves:
        for k, (v, e, t) in enumerate(zip(c.values, c.errors, c.times, strict=True)):
            rows.append(f"| {c.label if k == 0 else ''} | {_fmt(v)} | {_fmt(e)} | {_fmt(t)} | "
                        f"{_fmt(c.compile_s) if k == 0 else ''} |")
    return "\n".join(rows)


def _slope_table(curves: list[Curve], param: str, expected: str) -> str:
    rows = [f"| curve | slope of log error vs log time | slope vs log {param} | expected |", "|---|---:|---:|---|"]
    for c in curves:
        rows.append(f"| {c.label} | {_fmt(c.slope_time)} | {_fmt(c.slope_param)} | {expected} |")
    return "\n".join(rows)
