"""Batch grading: a folder with one subfolder per student (each a copy of ``exercises/``).

Each student's results.json (and feedback pictures) is written the moment that student is done,
and their rows are appended to the CSV at once, so nothing is lost if a later submission (or
the machine) dies; ``resume=True`` skips students that already have a results.json.

Each submission is graded as in Gradescope's container: run as root, the workers drop to
``nobody`` unless told otherwise, and (where the kernel allows namespaces) see neither the other
students' folders, nor the output folder, nor the hidden set. A student folder that is a symbolic
link, and links, devices or fifos among the modules, are refused with a message, never followed.
Every results.json is written after all of that student's processes are gone.
"""

from __future__ import annotations

import csv
import json
import os
import traceback
from pathlib import Path

from ._grade import grade
from ._runner import GradeResult
from .report import write_csv, write_results_json

__all__ = ["grade_batch", "students_in"]


def students_in(batch_dir: str | Path) -> list[Path]:
    """The student folders of a batch, sorted by name (hidden folders skipped; symbolic links are
    listed, and refused when graded)."""
    root = Path(batch_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"--batch {batch_dir}: no such folder")
    return sorted(p for p in root.iterdir() if (p.is_symlink() or p.is_dir()) and not p.name.startswith((".", "_")))


def _write_summary(path: Path, summary: dict[str, dict]) -> None:
    modules = sorted({m for s in summary.values() for m in s.get("modules", {})})
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["student", "score", "max_score", "error", *modules])
        for student, s in sorted(summary.items()):
            w.writerow([student, s.get("score", 0), s.get("max_score", ""), s.get("error", ""),
                        *[s.get("modules", {}).get(m, "") for m in modules]])
    os.replace(tmp, path)


def grade_batch(
    batch_dir: str | Path,
    *,
    out_dir: str | Path,
    csv_path: str | Path | None = None,
    resume: bool = False,
    progress: bool = True,
    **grade_kwargs,
) -> dict[str, GradeResult | str]:
    """Grade every student folder; returns ``{student: GradeResult or error text}``.

    Writes ``out_dir/<student>/results.json`` (Gradescope format), feedback PNGs under
    ``out_dir/<student>/feedback/``, per-question rows to ``csv_path`` (default
    ``out_dir/grades.csv``) and a per-student ``out_dir/summary.csv``.
    """
    students = students_in(batch_dir)
    if os.geteuid() == 0 and grade_kwargs.get("drop_user") is None:
        grade_kwargs["drop_user"] = "nobody"
    hide = [str(Path(batch_dir).resolve()), str(Path(out_dir).resolve()), *grade_kwargs.pop("hide", ())]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv_file = Path(csv_path) if csv_path is not None else out / "grades.csv"
    if not resume and csv_file.exists():
        csv_file.unlink()
    summary_path = out / "summary.csv"
    summary: dict[str, dict] = {}
    results: dict[str, GradeResult | str] = {}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(students), unit="student", desc="grading", dynamic_ncols=True)
    try:
        for sdir in students:
            name = sdir.name
            sout = out / name
            done = sout / "results.json"
            if resume and done.exists():
                try:
                    data = json.loads(done.read_text())
                    summary[name] = {"score": data.get("score", 0),
                                     "max_score": sum(t.get("max_score", 0) for t in data.get("tests", []))}
                    results[name] = "skipped (already graded)"
                except (OSError, ValueError):
                    pass
                if name in results:
                    if bar is not None:
                        bar.update(1)
                    continue
            if sdir.is_symlink():
                sout.mkdir(parents=True, exist_ok=True)
                text = f"{name} is a symbolic link, not a folder: refused (links are never followed)"
                (sout / "error.txt").write_text(text + "\n")
                summary[name] = {"score": 0, "error": text}
                results[name] = text
                _write_summary(summary_path, summary)
                if bar is not None:
                    bar.update(1)
                continue
            try:
                res = grade(sdir, feedback_dir=sout / "feedback", hide=hide, **grade_kwargs)
                write_results_json(res, done)
                write_csv([(name, res)], csv_file, append=True)
                summary[name] = {"score": res.score, "max_score": res.max_score,
                                 "modules": {m: s for m, (s, _) in res.by_module().items()}}
                results[name] = res
                if bar is not None:
                    bar.set_postfix_str(f"{name}: {res.score:g}/{res.max_score:g}")
            except Exception as e:  # noqa: BLE001 - one broken submission must not stop the batch
                sout.mkdir(parents=True, exist_ok=True)
                text = f"{type(e).__name__}: {e}"
                (sout / "error.txt").write_text(text + "\n\n" + traceback.format_exc())
                summary[name] = {"score": 0, "error": text}
                results[name] = text
            _write_summary(summary_path, summary)
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return results
