"""What leaving out unused features saves: program size and time, feature on against off, and
hidden-triangle culling."""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from ._config import Config
from ._markdown import Section, _fmt, _Progress
from ._measure import _compile, _Program


def _ratio_cells(pt) -> str:
    """``best/best | median [quartiles] (min-max)`` of a :class:`jaxgfx.leaveout.PairTiming`."""
    return (f"{_fmt(pt.ratio)}x | {_fmt(pt.ratio_median)}x [{_fmt(pt.ratio_q25)}-{_fmt(pt.ratio_q75)}] "
            f"({_fmt(pt.ratio_lo)}-{_fmt(pt.ratio_hi)})")


def _faster(pt) -> str:
    """Verdict on "the feature-off program is faster", from the interleaved rounds."""
    if pt.ratio_lo > 1:
        return "yes (every round)"
    if pt.ratio_q25 > 1 and pt.ratio > 1:
        return "yes (3 rounds in 4 or more)"
    if pt.ratio_median > 1 and pt.ratio > 1:
        return "probably (most rounds, within the spread)"
    return "**no** (not measurable)"


def section_leaveout(cfg: Config, bar: _Progress, img_dir: Path) -> Section:
    from .. import leaveout as L

    all_cases = L.cases(size=cfg.leaveout_size, spp=cfg.mc_batch_spp, shading_size=cfg.shading_size)
    chosen = [c for c in all_cases if cfg.leaveout_cases is None or c.name in cfg.leaveout_cases]
    rows = ["| case | image | left out | equations on | off | HLO ops on | off | XLA flops on | off | "
            "compile on (s) | off (s) | run on (s) | off (s) | speed-up on/off, best vs best | "
            "per round: median [quartiles] (min-max) | faster |",
            "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|"]
    not_faster = []
    for case in chosen:
        bar.running(f"{case.name}: compiling, timing")
        p_on, p_off = _Program(case.on).warm(), _Program(case.off).warm()
        pt = L.time_pair(p_on.bound(), p_off.bound(), rounds=cfg.rounds, min_sample_s=cfg.min_seconds / 10)
        verdict = _faster(pt)
        if not verdict.startswith("yes"):
            not_faster.append(f"{case.name} ({_fmt(pt.ratio)}x, median round {_fmt(pt.ratio_median)}x, "
                              f"quartiles {_fmt(pt.ratio_q25)}-{_fmt(pt.ratio_q75)})")
        r = case.on.render
        rows.append(f"| {case.name} | {r.width}x{r.height} | {case.feature} | {p_on.equations} | {p_off.equations} | "
                    f"{p_on.hlo_ops} | {p_off.hlo_ops} | {_fmt(p_on.cost().get('flops', np.nan))} | "
                    f"{_fmt(p_off.cost().get('flops', np.nan))} | {_fmt(p_on.compile_s)} | {_fmt(p_off.compile_s)} | "
                    f"{_fmt(pt.a_s)} | {_fmt(pt.b_s)} | {_ratio_cells(pt)} | {verdict} |")
        bar.step(case.name)
    # The specular term's own cost: the Phong sum alone at the same pixels, on against off.
    alone = ""
    spec_cases = [c for c in chosen if c.name.startswith("specular")]
    if spec_cases:
        bar.running("specular: Phong alone")
        progs = []
        for sc in (spec_cases[0].on, spec_cases[0].off):
            f, args = L.shading_program(sc)
            compiled = _compile(jax.jit(f).lower(*args))
            progs.append(lambda compiled=compiled, args=args: compiled(*args))
        pt = L.time_pair(*progs, rounds=cfg.rounds, min_sample_s=cfg.min_seconds / 10)
        bar.step("specular: Phong alone")
        alone = (f"The term's own cost, as a control: `jaxgfx.shading.phong` alone with the scene's "
                 f"eight lights at the {cfg.shading_size}x{cfg.shading_size} points the image sees "
                 f"(`jaxgfx.leaveout.shading_program`), timed the same way: {_fmt(pt.a_s)} s with the "
                 f"specular term, {_fmt(pt.b_s)} s without, {_fmt(pt.ratio)}x (median round "
                 f"{_fmt(pt.ratio_median)}x, quartiles {_fmt(pt.ratio_q25)}-{_fmt(pt.ratio_q75)}x). Where a renderer's ratio falls short of "
                 "this one, the renderer around the shading spends the difference.\n\n")
    hid = ["| image | scene | triangles | compile (s) | run (s) | run / base run, best vs best | "
           "per round: median [quartiles] (min-max) | < 3x |", "|---|---|---:|---:|---:|---:|---:|---|"]
    ratios = {}
    from ..bench.raster import two_k_scene

    for size in cfg.hidden_sizes:
        bar.running(f"hidden triangles {size}x{size}")
        base = two_k_scene(size)
        n_base = sum(int(o.faces.shape[0]) for o in base.objects)
        p_base = _Program(base).warm()
        base_rows = []
        for where in ("behind", "offscreen"):
            sc = L.hidden_triangles(base, cfg.hidden, where=where)
            prog = _Program(sc).warm()  # behind and off screen: the same shapes, one program
            pt = L.time_pair(prog.bound(), p_base.bound(), rounds=cfg.rounds, min_sample_s=cfg.min_seconds / 10)
            ratios[(size, where)] = pt
            base_rows.append(pt.b_s)
            label = "behind the camera" if where == "behind" else "in front of the camera, off screen"
            hid.append(f"| {size}x{size} | base + {cfg.hidden} triangles {label} | {n_base + cfg.hidden} | "
                       f"{_fmt(prog.compile_s)} | {_fmt(pt.a_s)} | {_ratio_cells(pt)} | "
                       f"{'yes' if pt.ratio < 3 else '**no**'} |")
        hid.insert(len(hid) - 2, f"| {size}x{size} | base | {n_base} | {_fmt(p_base.compile_s)} | "
                   f"{_fmt(min(base_rows))} | 1 | | |")
        bar.step(f"hidden triangles {size}")
    judged = max(cfg.hidden_sizes)
    verdicts = []
    for where, label in (("behind", "behind the camera"), ("offscreen", "off screen")):
        pt = ratios[(judged, where)]
        verdicts.append(f"{label} {pt.ratio:.2f}x (median round {pt.ratio_median:.2f}x, quartiles "
                        f"{pt.ratio_q25:.2f}-{pt.ratio_q75:.2f}x: "
                        f"{'meets' if pt.ratio < 3 else '**misses**'} the target)")
    nf = ("Not measurably faster in this run: " + "; ".join(not_faster) + ". For these the program is "
          "smaller, but the work left out is a small share of the render and the saving is within the "
          "spread of the interleaved rounds on this shared machine." if not_faster
          else "Every case was faster in every interleaved round.")
    md = (f"Each case renders the same scene with the feature on and with it off; the static fields "
          "(which lights cast shadows, which material terms are non-zero, which objects emit) decide "
          "what is traced. Shadows: the scene `default` ("
          f"{cfg.leaveout_size}x{cfg.leaveout_size}) with its point light casting shadows or not. "
          "Specular: a shading-bound scene (`jaxgfx.leaveout.shading_scene`: eight point lights over a "
          f"plane that fills the {cfg.shading_size}x{cfg.shading_size} image, seen from straight "
          "above), its material with a specular colour or without; in the scene `default` the "
          "specular term is a few operations per pixel and light beside the intersection or "
          "rasterization work, and no saving can be measured there. The shading's dot products of "
          "3-vectors are elementwise sums (`jaxgfx._safe.axis_sum`): written as reductions, XLA's "
          "reduce loops over the 3 components dominate the raster's shading and hide the saving "
          "of the term. Emitters: `sphere-on-floor` "
          f"(pathtrace {cfg.mc_batch_spp} spp) lit by its emissive sphere, or by a point light in its "
          "place.\n\n"
          "Equations: jaxpr equations of the render program counted recursively through scan, while, "
          "cond and pjit bodies (`jaxgfx.leaveout.count_equations` of the traced program, as "
          "`jaxgfx.leaveout.program_size` counts them); HLO ops: operations of the lowered "
          "StableHLO module; XLA flops: the compiled program's own cost estimate "
          "(`compiled.cost_analysis()`; a loop body counts once, so it is a lower bound for the "
          "tracers' loops, but it measures the work left out without timing noise). Timing "
          "(`jaxgfx.leaveout.time_pair`): both compiled programs (compile timed apart) are called "
          f"in {cfg.rounds} interleaved rounds, on and off back to back, the "
          "order alternating between rounds (a fast program is called several times per sample); "
          "the run columns are the best sample of each, the speed-up is best against best, and the "
          "per-round ratios on/off give its spread: a neighbour that slows the machine slows both "
          "calls of a round alike. *Faster* is claimed when the lower quartile of the per-round "
          "ratios is above 1 (three rounds in four or more agree; a single round can be an outlier "
          "when other jobs take the cores).\n\n" + nf + "\n\n"
          + "\n".join(rows) + "\n\n" + alone
          + "**Hidden triangles (raster).** A scene of about 2000 triangles (an icosphere of level 3 "
          "on a gridded floor), alone and with "
          f"{cfg.hidden} small triangles added behind the camera or off screen, each timed against the "
          "base scene in interleaved rounds as above (the base row is its best time over both pairs). "
          "Such triangles are clipped away or get empty screen boxes before binning, so they generate "
          "no (triangle, pixel) pairs (`tests/test_leaveout.py` checks the pair count); what they still "
          "cost is the per-triangle work before binning (vertex stage, near clipping, box computation, "
          "the compaction of the live triangles), which does not depend on the image size. Target: "
          f"{cfg.hidden} triangles behind the camera cost less than 3x the base scene's time. "
          f"Measured at {judged}x{judged} (the size of the built-in scenes): " + "; ".join(verdicts)
          + ". A smaller image shows how the fixed per-triangle cost weighs when the base render itself "
          "takes only milliseconds.\n\n" + "\n".join(hid))
    return Section("leaveout", "Leaving out what a scene does not need", md)
