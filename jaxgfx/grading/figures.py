"""Pictures for docs/student-guide.md, made by running the real grader on a buggy submission.

    python -m jaxgfx.grading.figures [--out docs/img]

writes ``grade_console.png`` (the console report, rendered as a terminal would show it) and
``grade_diff.png`` (the grader's own image diff of a z-buffer bug, with captions), and prints the
console report so it can be pasted into the guide.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

__all__ = ["main", "demo_submission"]

# A student's first attempt: three classic bugs (see tests/test_grading_mutations.py).
BUGS = [
    ("03_rays", "    j = (jnp.arange(width) + 0.5) / width\n    i = (jnp.arange(height) + 0.5) / height",
     "    j = jnp.arange(width) / width\n    i = jnp.arange(height) / height"),
    ("04_rasterization", "    depth = jnp.full((height * width,), jnp.inf, tris.dtype)",
     "    depth = jnp.zeros((height * width,), tris.dtype)"),
    ("06_phong", "    direct = jnp.asarray(diffuse) * jnp.maximum(ndotl, 0.0) +", "    direct = jnp.asarray(diffuse) * ndotl +"),
]


def demo_submission(solutions: Path, dest: Path) -> Path:
    dest.mkdir(parents=True, exist_ok=True)
    for module, old, new in BUGS:
        text = (solutions / f"{module}.py").read_text()
        (dest / f"{module}.py").write_text(text.replace(old, new))
    return dest


def _console_png(text: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = text.splitlines()
    width = max(len(ln) for ln in lines)
    fig = plt.figure(figsize=(0.075 * width + 0.4, 0.19 * len(lines) + 0.4), dpi=100)
    fig.patch.set_facecolor("#1e1e1e")
    for k, ln in enumerate(lines):
        colour = "#e6e6e6"
        if " FAIL " in ln or " ERROR " in ln or " TIMEOUT " in ln:
            colour = "#ff7b72"
        elif ln.startswith("TOTAL"):
            colour = "#f2cc60"
        elif ln and not ln.startswith(" "):
            colour = "#79c0ff"
        fig.text(0.01, 1 - (k + 1) / (len(lines) + 1), ln, family="monospace", fontsize=8.5, color=colour,
                 va="center")
    fig.savefig(path, facecolor=fig.get_facecolor())
    plt.close(fig)


def _diff_png(panel_path: Path, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from skimage import io

    img = io.imread(panel_path)
    h, w = img.shape[:2]
    fig, ax = plt.subplots(figsize=(w / 100 + 0.2, h / 100 + 0.7), dpi=160)
    ax.imshow(img, interpolation="nearest")
    ax.set_axis_off()
    third = (w - 8) / 3
    for k, label in enumerate(("reference", "submission", "|difference|")):
        ax.text(third * k + third / 2 + 4 * k, -6, label, ha="center", va="bottom", fontsize=9)
    fig.suptitle(title, fontsize=9, y=0.98)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    from . import format_table, grade

    p = argparse.ArgumentParser(prog="python -m jaxgfx.grading.figures")
    p.add_argument("--out", default="docs/img")
    p.add_argument("--solutions", default="solutions")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        sub = demo_submission(Path(args.solutions), Path(tmp) / "exercises")
        res = grade(sub, modules=[m for m, _, _ in BUGS], feedback_dir=Path(tmp) / "feedback")
        table = format_table(res, details=False).replace(str(sub), "exercises")
        table = "\n".join(ln.split(" (")[0] if ln.startswith("TOTAL") else ln for ln in table.splitlines())
        print(table)
        _console_png(table, out / "grade_console.png")
        r = res.get("04_rasterization/rasterize.image")
        if not r.images:
            raise RuntimeError("the z-buffer bug did not produce an image diff")
        _diff_png(Path(r.images[0]), out / "grade_diff.png",
                  "rasterize.image: z-buffer initialised to 0 instead of +inf")
        print("\nfeedback of rasterize.image:\n" + r.message.replace(str(Path(tmp)), "."))
    for name in ("grade_console.png", "grade_diff.png"):
        print(f"wrote {out / name} ({(out / name).stat().st_size // 1024} KB)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
