"""``jaxgfx report``: error against run time for every approximate method, the stability suite's
measured errors, and what leaving out unused features saves. Writes ``docs/report.md`` and
``docs/img/report_*.png``.

Sections (``--only NAME``, repeatable):

- ``montecarlo``: path-traced error against samples per pixel and time, per estimator, against a
  high-spp reference;
- ``antialias``: ray-traced antialiasing (jittered spp) against a high-spp reference;
- ``soft``: the soft rasterizer's sigma and gamma against the hard rasterizer's image;
- ``shadows``: shadow-map size and PCF against exact shadow rays at the same visible points;
- ``tessellation``: icosphere level of the rasterizer against the ray-traced analytic sphere;
- ``precision``: float32 against float64 (error and time);
- ``stability``: runs ``tests/test_stability.py`` and lists every case with its measured error;
- ``leaveout``: program size and time with a feature on and off, and hidden-triangle culling.

Sizes (:func:`config`): the full run (default, under 15 minutes on a 2-core machine);
``--quick`` (small images and sweeps, and only a fast subset of the stability suite, chosen by
``--stability-k``, default :data:`QUICK_STABILITY`); ``--tiny`` (the smallest run that still
writes every table, plot and slope, compiled with XLA optimisation off: for tests of the report).
The header of the written file says which, and which stability tests ran.

Every timed program is compiled first (``jax.jit(f).lower(...).compile()``, timed apart) and then
called; the times are steady-state calls. Monte Carlo sweeps compile one program per estimator
and reach higher sample counts by averaging independent batches (keys ``fold_in(key, i)``), so
a curve's time is the time its samples took. Leave-out pairs are timed against each other in
interleaved rounds (:func:`jaxgfx.leaveout.time_pair`), their ratio given with its spread.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["main", "SECTIONS", "MODES", "QUICK_STABILITY", "Config", "config", "Curve", "Section",
           "relative_rmse", "loglog_slope", "run_sections", "exact_visibility"]

SECTIONS = ("montecarlo", "antialias", "soft", "shadows", "tessellation", "precision", "stability",
            "leaveout")


# ----------------------------------------------------------------------------------------------
# Measurements


def relative_rmse(img, ref) -> float:
    """``sqrt(mean((img - ref)^2)) / sqrt(mean(ref^2))`` over pixels and channels."""
    img, ref = np.asarray(img, np.float64), np.asarray(ref, np.float64)
    den = np.sqrt(np.mean(ref * ref))
    return float(np.sqrt(np.mean((img - ref) ** 2)) / den) if den > 0 else float("nan")


def loglog_slope(x, y) -> float:
    """Least-squares slope of ``log y`` against ``log x`` (points with x, y > 0)."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    ok = (x > 0) & (y > 0) & np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])


@dataclass
class Curve:
    """One error-against-time curve: parameter values, errors, cumulative run times."""

    label: str
    param: str  # what the x values are ("spp", "sigma", "level", ...)
    values: list = field(default_factory=list)
    errors: list = field(default_factory=list)
    times: list = field(default_factory=list)
    compile_s: float = float("nan")

    def add(self, value, error, seconds):
        self.values.append(value)
        self.errors.append(float(error))
        self.times.append(float(seconds))

    @property
    def slope_time(self) -> float:
        return loglog_slope(self.times, self.errors)

    @property
    def slope_param(self) -> float:
        return loglog_slope(self.values, self.errors)


_PROGRAMS: dict = {}  # (structure, leaf shapes and dtypes, options) -> (compiled, compile_s, hlo_ops, equations)
_COMPILER_OPTIONS: dict = {}  # XLA options of every compilation of this run (``--tiny``: optimisation off)


def _compile(lowered):
    return lowered.compile(compiler_options=dict(_COMPILER_OPTIONS)) if _COMPILER_OPTIONS else lowered.compile()


class _Program:
    """A render program compiled once (timed) and called with new arrays or keys.

    Programs are cached by the scene's structure (static fields included) and its leaves'
    shapes and dtypes, so sections that render the same kind of scene share one compilation;
    ``compile_s`` is always the time of that one compilation."""

    def __init__(self, scene):
        from .leaveout import _count_hlo, render_program

        f, (dynamic, key) = render_program(scene)
        self.dynamic, self.key = dynamic, key
        leaves = jax.tree_util.tree_leaves((dynamic, key))
        cache_key = (jax.tree_util.tree_structure(scene), scene.dtype,
                     tuple((jnp.shape(x), jnp.result_type(x)) for x in leaves),
                     tuple(sorted(_COMPILER_OPTIONS.items())))
        if cache_key not in _PROGRAMS:
            from .leaveout import count_equations

            traced = jax.jit(f).trace(dynamic, key)  # one trace: equations, HLO and the program
            equations = count_equations(traced.jaxpr)
            lowered = traced.lower()
            hlo = int(sum(_count_hlo(lowered.as_text()).values()))
            t0 = time.perf_counter()
            compiled = _compile(lowered)
            _PROGRAMS[cache_key] = (compiled, time.perf_counter() - t0, hlo, equations)
        self.compiled, self.compile_s, self.hlo_ops, self.equations = _PROGRAMS[cache_key]

    def __call__(self, *, key=None, scene=None) -> tuple[np.ndarray, float]:
        dynamic = self.dynamic if scene is None else eqx.partition(scene, eqx.is_array)[0]
        key = self.key if key is None else key
        t0 = time.perf_counter()
        img = jax.block_until_ready(self.compiled(dynamic, key))
        return np.asarray(img, np.float64), time.perf_counter() - t0

    def warm(self):
        self()
        return self

    def cost(self) -> dict:
        """XLA's cost estimate of the compiled program (``flops``, ``transcendentals``, ...)."""
        ca = self.compiled.cost_analysis()
        if isinstance(ca, (list, tuple)):
            ca = ca[0] if ca else {}
        return dict(ca or {})

    def bound(self) -> Callable:
        """A zero-argument call of the compiled program with this scene's arrays (for timing)."""
        compiled, dynamic, key = self.compiled, self.dynamic, self.key
        return lambda: compiled(dynamic, key)

    def best(self, repeats: int, *, min_seconds: float = 0.5, max_calls: int = 100, **kw):
        """The image and the best (minimum) of at least ``repeats`` timed calls, repeated until
        ``min_seconds`` have passed (at most ``max_calls``): on a shared machine the minimum of
        many calls is the time the program needs, the other calls measure the neighbours."""
        out, best, spent, calls = None, np.inf, 0.0, 0
        while calls < repeats or (spent < min_seconds and calls < max_calls):
            out, t = self(**kw)
            best, spent, calls = min(best, t), spent + t, calls + 1
        return out, best


def _batched_mean(program: _Program, key, n_batches: int, checkpoints, on_checkpoint):
    """Average ``n_batches`` independent renders (keys ``fold_in(key, i)``); at every batch
    count in ``checkpoints`` call ``on_checkpoint(mean_image, batches, seconds)``."""
    acc, seconds = None, 0.0
    for i in range(1, n_batches + 1):
        img, dt = program(key=jax.random.fold_in(key, i))
        seconds += dt
        acc = img if acc is None else acc + img
        if i in checkpoints:
            on_checkpoint(acc / i, i, seconds)
    return acc / n_batches, seconds


# ----------------------------------------------------------------------------------------------
# Configuration


# A fast subset of tests/test_stability.py for --quick and --tiny: the shading-level cases (no
# render program is compiled), a few seconds instead of the suite's minutes.
QUICK_STABILITY = "shininess or tangent_plane_shading"
MODES = ("full", "quick", "tiny")


@dataclass(frozen=True)
class Config:
    """The sizes and sweeps of one report run (made by :func:`config`)."""

    mode: str  # "full", "quick" (small sizes) or "tiny" (smallest, XLA optimisation off: tests)
    size: int  # image side of most sections
    mc_size: int
    mc_batch_spp: int
    mc_spp: tuple
    mc_ref_spp: int
    aa_spp: tuple
    aa_ref_spp: int
    soft_values: tuple
    shadow_sweeps: tuple  # ((pcf, (sizes...)), ...)
    levels: tuple
    hidden: int
    hidden_sizes: tuple
    leaveout_size: int
    shadow_size: int
    repeats: int
    estimators: tuple = ("uniform", "cosine", "brdf", "nee", "mis")
    precision_methods: tuple = ("raytrace", "raster")
    leaveout_cases: tuple | None = None  # names of jaxgfx.leaveout.cases to run (None: all)
    shading_size: int = 32  # image side of the shading-bound specular leave-out cases
    rounds: int = 5  # interleaved rounds of each leave-out timing pair
    stability_k: str | None = None  # pytest -k expression for the stability suite (None: all)
    compiler_options: tuple = ()  # XLA compiler options, (name, value) pairs
    min_seconds: float = 0.5  # each best-of timing keeps calling until this much time is spent

    @property
    def quick(self) -> bool:
        return self.mode != "full"


_TINY_XLA = (("xla_backend_optimization_level", 0), ("xla_llvm_disable_expensive_passes", True))


def config(mode: str | bool = "full", *, stability_k: str | None = None) -> Config:
    """The sizes of a run: ``"full"`` (docs/report.md), ``"quick"`` (small sizes, every case,
    a fast stability subset) or ``"tiny"`` (the smallest that still gives every table, plot and
    slope: a subset of estimators and cases, programs compiled without XLA optimisation: for
    tests of the report itself; its numbers mean nothing). ``True``/``False`` mean quick/full.
    ``stability_k`` overrides the pytest ``-k`` selection of the stability suite."""
    if isinstance(mode, bool):
        mode = "quick" if mode else "full"
    if mode not in MODES:
        raise ValueError(f"mode: expected one of {', '.join(MODES)}, got {mode!r}")
    if mode == "tiny":
        cfg = Config(mode="tiny", size=8, mc_size=8, mc_batch_spp=4, mc_spp=(4, 8, 16), mc_ref_spp=64,
                     aa_spp=(4, 8, 16), aa_ref_spp=64, soft_values=(1e-3, 1e-5), shadow_sweeps=((1, (4, 8)),),
                     # Level 4 is the default scene's own: its program is soft's hard reference too.
                     levels=(1, 4), hidden=200, hidden_sizes=(8,), leaveout_size=8, shadow_size=8, repeats=1,
                     estimators=("cosine",), precision_methods=("raytrace",),
                     leaveout_cases=("shadows (raytrace)", "specular (raytrace)"), shading_size=8, rounds=3,
                     stability_k=QUICK_STABILITY, compiler_options=_TINY_XLA, min_seconds=0.0)
    elif mode == "quick":
        cfg = Config(mode="quick", size=16, mc_size=16, mc_batch_spp=4, mc_spp=(4, 8, 16), mc_ref_spp=64,
                     aa_spp=(1, 4, 16), aa_ref_spp=64, soft_values=(1e-3, 1e-5, 1e-7),
                     shadow_sweeps=((1, (16, 32)),), levels=(0, 1, 2), hidden=2000,
                     hidden_sizes=(16,), leaveout_size=16, shadow_size=16, repeats=1, shading_size=32,
                     rounds=3, stability_k=QUICK_STABILITY)
    else:
        cfg = Config(mode="full", size=32, mc_size=32, mc_batch_spp=16, mc_spp=(16, 32, 64, 128, 256, 512),
                     mc_ref_spp=4096, aa_spp=(1, 4, 8, 16, 32, 64), aa_ref_spp=1024,
                     soft_values=(1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-9),
                     shadow_sweeps=((1, (64, 128, 256, 512, 1024)), (3, (64, 256, 1024))), levels=(1, 2, 3, 4, 5),
                     hidden=100_000, hidden_sizes=(64, 256), leaveout_size=128, shadow_size=64, repeats=3,
                     shading_size=256, rounds=31)
    if stability_k is not None:
        cfg = dataclasses.replace(cfg, stability_k=stability_k or None)
    return cfg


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


# ----------------------------------------------------------------------------------------------
# Sections


def _load(src, **render):
    from .scene import load_scene

    return load_scene(src, overrides={"render": render})


def _default_no_shadows(size: int, method: str, **render):
    from .scene import load_scene

    return load_scene("default", overrides={
        "render": {"method": method, "width": size, "height": size, **render},
        "lights": [{"type": "point", "position": [2.5, 4, 3], "color": [0.9, 0.9, 0.85]},
                   {"type": "ambient", "color": [0.15, 0.15, 0.18]}]})


def _estimator_sentences(curves: list[Curve]) -> str:
    """What this run's numbers say about the estimators against each other (only what it ran)."""
    last = {c.label: c.errors[-1] for c in curves}
    errs = {c.label: np.asarray(c.errors) for c in curves}
    out = []
    hit = [e for e in ("uniform", "cosine", "brdf") if e in last]
    nee = [e for e in ("nee", "mis") if e in last]
    if hit and nee:
        ratio = min(last[e] for e in hit) / max(last[e] for e in nee)
        out.append(f"{', '.join(f'`{e}`' for e in hit)} find the small lamp only by hitting it, which "
                   f"is why their errors at {curves[0].values[-1]} spp are {ratio:.0f}x or more those of "
                   f"{' and '.join(f'`{e}`' for e in nee)}.")
    if "brdf" in errs and "cosine" in errs:
        same = np.allclose(errs["brdf"], errs["cosine"], rtol=1e-6, atol=0)
        out.append("In this all-diffuse scene `brdf` sampling *is* cosine sampling"
                   + (" (same numbers, identical errors in this run)." if same else
                      f"; their errors differ by up to {np.max(np.abs(errs['brdf'] / errs['cosine'] - 1)):.1%} "
                      "in this run (different random numbers or a different code path)."))
    if "mis" in errs and "nee" in errs:
        rel = float(np.max(np.abs(errs["mis"] / errs["nee"] - 1)))
        out.append(f"A BRDF-sampled ray hits the lamp rarely, so `mis` and `nee` errors differ by at most "
                   f"{rel:.2%} here; `mis` pays off on glossy surfaces and large lights.")
    return " ".join(out)


def section_montecarlo(cfg: Config, bar: _Progress, img_dir: Path) -> Section:
    from .scene._types import ESTIMATORS

    unknown = [e for e in cfg.estimators if e not in ESTIMATORS]
    if unknown:
        raise ValueError(f"estimators: unknown {unknown}; expected some of {ESTIMATORS}")
    n = cfg.mc_size
    key = jax.random.key(2024)
    ref_key = jax.random.key(7)  # independent of the sweep's samples
    ref_est = "mis" if "mis" in cfg.estimators else ("nee" if "nee" in cfg.estimators else cfg.estimators[-1])
    programs = {}
    for est in cfg.estimators:
        bar.running(f"compiling pathtrace ({est})")
        programs[est] = _Program(_load("sphere-on-floor", width=n, height=n, spp=cfg.mc_batch_spp,
                                       estimator=est)).warm()
        bar.step(f"compile pathtrace {est}")
    ref_batches = cfg.mc_ref_spp // cfg.mc_batch_spp
    bar.running(f"reference: {cfg.mc_ref_spp} spp ({ref_est})")
    ref, ref_s = _batched_mean(programs[ref_est], ref_key, ref_batches, set(), None)
    bar.step("reference")
    curves = []
    checkpoints = {s // cfg.mc_batch_spp: s for s in cfg.mc_spp}
    for est in cfg.estimators:
        c = Curve(est, "spp", compile_s=programs[est].compile_s)
        bar.running(f"sweep {est} to {max(cfg.mc_spp)} spp")
        _batched_mean(programs[est], key, max(checkpoints), set(checkpoints),
                      lambda img, b, t, c=c: c.add(checkpoints[b], relative_rmse(img, ref), t))
        curves.append(c)
        bar.step(f"sweep {est}")
    fig = _figure(img_dir / "report_montecarlo.png", curves, xlabel="run time (s)",
                  title=f"path tracing, sphere-on-floor {n}x{n}, vs {cfg.mc_ref_spp} spp ({ref_est})")
    md = (f"Scene `sphere-on-floor` at {n}x{n} (an emissive sphere is the only light), max_depth 8. "
          f"Reference: the `{ref_est}` estimator at {cfg.mc_ref_spp} spp with other random numbers "
          f"({ref_s:.1f} s). Each estimator is one compiled program of {cfg.mc_batch_spp} spp; higher "
          "counts average independent batches, so the time column is the time those samples took. "
          "An unbiased estimator's error falls as spp^-1/2, i.e. slope -0.5 against time at a fixed "
          "cost per sample; the curves flatten once they reach the reference's own noise (the "
          f"reference has {cfg.mc_ref_spp // cfg.mc_spp[-1]}x the samples of the last point). "
          + _estimator_sentences(curves) + "\n\n"
          + _picture("montecarlo", fig) + _slope_table(curves, "spp", "-0.5") + "\n\n"
          + _curve_table(curves, "spp"))
    return Section("montecarlo", "Monte Carlo estimators: error against samples and time", md, fig)


def section_antialias(cfg: Config, bar: _Progress, img_dir: Path) -> Section:
    n = cfg.size
    scene_of = lambda spp: _load("default", width=n, height=n, spp=spp)  # noqa: E731
    batch = 4
    bar.running("compiling raytrace (spp 4)")
    prog = _Program(scene_of(batch)).warm()
    bar.step("compile raytrace spp 4")
    ref, ref_s = _batched_mean(prog, jax.random.key(99), cfg.aa_ref_spp // batch, set(), None)
    bar.step("reference")
    c = Curve("raytrace, stratified jitter", "spp", compile_s=prog.compile_s)
    if 1 in cfg.aa_spp:
        p1 = _Program(scene_of(1)).warm()
        img, t = p1()
        c.add(1, relative_rmse(img, ref), t)
    checkpoints = {s // batch: s for s in cfg.aa_spp if s >= batch}
    _batched_mean(prog, jax.random.key(5), max(checkpoints), set(checkpoints),
                  lambda img, b, t: c.add(checkpoints[b], relative_rmse(img, ref), t))
    bar.step("sweep")
    fig = _figure(img_dir / "report_antialias.png", [c], xlabel="run time (s)",
                  title=f"ray-traced antialiasing, default {n}x{n}, vs {cfg.aa_ref_spp} spp")
    md = (f"Scene `default` at {n}x{n}; the reference averages {cfg.aa_ref_spp} jittered samples per "
          f"pixel ({ref_s:.2f} s). spp = 1 is the pinhole image (pixel centres, its own program); the "
          "others average batches of 4 stratified samples. Edges are step functions of the sample "
          "position, so the error of a pixel on an edge falls like a Monte Carlo estimate of its "
          "coverage (slope -0.5; stratification helps towards -0.75 inside a batch only).\n\n"
          + _picture("antialias", fig) + _slope_table([c], "spp", "-0.5 (stratified: steeper)")
          + "\n\n" + _curve_table([c], "spp"))
    return Section("antialias", "Ray-traced antialiasing: error against spp and time", md, fig)


def section_soft(cfg: Config, bar: _Progress, img_dir: Path) -> Section:
    n = cfg.size
    bar.running("compiling raster (hard reference)")
    hard = _Program(_default_no_shadows(n, "raster")).warm()
    ref, ref_t = hard()
    bar.step("compile raster")
    soft_scene = _default_no_shadows(n, "soft")
    bar.running("compiling soft")
    prog = _Program(soft_scene).warm()
    bar.step("compile soft")
    fixed = 1e-9
    curves = []
    for name, path, other in (("sigma (gamma 1e-9)", "render.sigma", "render.gamma"),
                              ("gamma (sigma 1e-9)", "render.gamma", "render.sigma")):
        c = Curve(name, name.split()[0], compile_s=prog.compile_s)
        for v in cfg.soft_values:
            sc = soft_scene.with_value(path, jnp.float32(v)).with_value(other, jnp.float32(fixed))
            img, best = prog.best(cfg.repeats, min_seconds=cfg.min_seconds, scene=sc)
            c.add(v, relative_rmse(img, ref), best)
        curves.append(c)
        bar.step(f"sweep {name}")
    fig = _figure(img_dir / "report_soft.png", curves, x="param", xlabel="sigma or gamma",
                  title=f"soft rasterizer vs hard raster, default (no shadows) {n}x{n}")
    md = (f"Scene `default` without shadows (the soft rasterizer computes none) at {n}x{n}. "
          f"Reference: the hard rasterizer's image ({ref_t * 1e3:.1f} ms). sigma and gamma are "
          "leaves of the scene, so one compiled program serves the whole sweep. A larger sigma "
          "widens every triangle's box (the cut-off distance sqrt(sigma log(1e4))), so the run time "
          f"can grow with it: here {_fmt(curves[0].times[0])} s at sigma {_fmt(curves[0].values[0])} "
          f"against {_fmt(curves[0].times[-1])} s at {_fmt(curves[0].values[-1])}. "
          "The error is dominated by silhouette pixels for sigma and by the depth blend of the "
          "sphere with the floor behind it for gamma; both vanish as the parameter goes to 0, "
          "where the soft image becomes the hard one.\n\n"
          + _picture("soft", fig) + _slope_table(curves, "parameter", "> 0 (error falls with the parameter)")
          + "\n\n" + _curve_table(curves, "value"))
    return Section("soft", "Soft rasterizer: sigma and gamma against the hard image", md, fig)


def _shadow_program(scene):
    """A jitted ``scene -> (shadow-map visibility, points, normals, covered, triangles)`` at the
    camera's visible points: the rasterizer's fragments and the shadow-map pass of
    ``jaxgfx.shadows`` (the exact reference is computed from the points in float64 numpy)."""
    from ._safe import safe_normalize
    from .raster import interpolate, rasterize, vertex_stage, view_projection
    from .shading import face_forward
    from .shadows import shadow_visibility
    from .tessellate import scene_triangles

    r = scene.render
    dynamic, static = eqx.partition(scene, eqx.is_array)

    def f(dynamic):
        sc = eqx.combine(dynamic, static)
        positions, normals, faces, _ = scene_triangles(sc)
        clip = vertex_stage(positions, view_projection(sc))
        frags = rasterize(clip, faces, height=r.height, width=r.width)
        p = interpolate(positions, faces, frags)
        n = safe_normalize(interpolate(normals, faces, frags))
        n = face_forward(n, safe_normalize(sc.camera.position - p))
        vis_map = shadow_visibility(sc, positions, faces, p, n)[0]
        return vis_map, p, n, frags.mask, positions[faces]

    t0 = time.perf_counter()
    compiled = _compile(jax.jit(f).lower(dynamic))
    return compiled, dynamic, time.perf_counter() - t0


def exact_visibility(points, normals, mask, triangles, light) -> np.ndarray:
    """Float64 shadow rays (Moller and Trumbore 1997) from every covered point, offset by 1e-4
    along its normal, to a point light: 1 where nothing is hit before the light, else 0."""
    p = np.asarray(points, np.float64)[mask]
    n = np.asarray(normals, np.float64)[mask]
    tri = np.asarray(triangles, np.float64)
    light = np.asarray(light, np.float64)
    v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    out = np.ones(len(p))
    for k in range(len(p)):
        o = p[k] + 1e-4 * max(1.0, np.max(np.abs(p[k]))) * n[k]
        to = light - o
        dist = np.linalg.norm(to)
        d = to / dist
        pv = np.cross(d, e2)
        det = np.einsum("ij,ij->i", e1, pv)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = o - v0
        u = np.einsum("ij,ij->i", s, pv) * inv
        q = np.cross(s, e1)
        v = (q @ d) * inv
        t = np.einsum("ij,ij->i", e2, q) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9) & (t < dist * (1 - 1e-9))
        out[k] = 0.0 if hit.any() else 1.0
    img = np.zeros(np.shape(mask))
    img[np.asarray(mask)] = out
    return img


def _pcf_sentence(curves: list[Curve]) -> str:
    """What this run measured of PCF 3 against PCF 1 at the sizes both were run at."""
    by = {c.label: dict(zip(c.values, c.errors, strict=True)) for c in curves}
    if "pcf 1" not in by or "pcf 3" not in by:
        return "."
    common = sorted(set(by["pcf 1"]) & set(by["pcf 3"]))
    if not common:
        return "."
    larger = [sz for sz in common if by["pcf 3"][sz] > by["pcf 1"][sz]]
    if len(larger) == len(common):
        return "; in this run pcf 3's error is the larger at every size both were run at."
    return (f"; in this run pcf 3's error is the larger at {len(larger)} of the {len(common)} sizes "
            "both were run at" + (f" ({', '.join(map(str, larger))})." if larger else "."))


def section_shadows(cfg: Config, bar: _Progress, img_dir: Path) -> Section:
    n = cfg.shadow_size
    curves = []
    exact = facing = None
    for pcf, sizes in cfg.shadow_sweeps:
        c = Curve(f"pcf {pcf}", "shadow_map_size")
        for size in sizes:
            bar.running(f"shadow map {size} pcf {pcf}: compiling")
            scene = _load("default", method="raster", width=n, height=n, shadow_map_size=size, pcf=pcf)
            compiled, dynamic, comp_s = _shadow_program(scene)
            jax.block_until_ready(compiled(dynamic))
            best = np.inf
            for _ in range(cfg.repeats):
                t0 = time.perf_counter()
                vis_map, p, nrm, mask, tris = jax.block_until_ready(compiled(dynamic))
                best = min(best, time.perf_counter() - t0)
            if exact is None:  # the same points for every map size: one reference
                exact = exact_visibility(p, nrm, mask, tris, scene.lights[0].position)
                light = np.asarray(scene.lights[0].position, np.float64)
                # Visibility only matters where the point faces the light (n.wi > 0); elsewhere
                # the Phong terms are 0 whatever the shadow test says.
                facing = np.asarray(mask) & (np.sum(np.asarray(nrm) * (light - np.asarray(p)), -1) > 0)
            err = float(np.mean(np.abs(np.asarray(vis_map, np.float64) - exact)[facing]))
            c.add(size, err, best)
            c.compile_s = comp_s if not np.isfinite(c.compile_s) else c.compile_s
            bar.step(f"shadow map {size} pcf {pcf}")
        curves.append(c)
    fig = _figure(img_dir / "report_shadows.png", curves, x="param", xlabel="shadow_map_size (texels per side)",
                  ylabel="mean |visibility error|", title=f"shadow maps vs shadow rays, default {n}x{n}")
    md = (f"Scene `default` (point light with shadows: a cube map) rasterized at {n}x{n}. At every "
          "visible point that faces the light the shadow-map visibility is compared with an exact "
          "float64 shadow ray against the same triangles (mean absolute difference over those pixels, so "
          "0.01 means 1 % of them are wrong on average; points facing away are dark whatever the "
          "test says). The time is the camera's rasterization plus the shadow "
          "pass (depth pass from the light and the lookups) at that map size; the compile column is "
          "the first size's. The error is the fraction of pixels near shadow edges that land on the "
          "wrong side, so it falls like the texel size, 1/size (slope -1). Percentage-closer "
          "filtering averages pcf x pcf texels: it turns the staircase of a hard edge into a ramp "
          "pcf texels wide, which looks better but is farther from the exact hard shadow"
          + _pcf_sentence(curves) + "\n\n"
          + _picture("shadows", fig) + _slope_table(curves, "size", "-1 (vs size)")
          + "\n\n" + _curve_table(curves, "map size", "mean abs visibility error"))
    return Section("shadows", "Shadow maps: size and PCF against exact shadows", md, fig)


def section_tessellation(cfg: Config, bar: _Progress, img_dir: Path) -> Section:
    n = cfg.size
    bar.running("compiling raytrace (analytic sphere)")
    ref_prog = _Program(_default_no_shadows(n, "raytrace")).warm()
    ref, ref_t = ref_prog()
    bar.step("raytrace reference")
    c = Curve("raster", "sphere triangles")
    rows = []
    for level in cfg.levels:
        from .scene._types import Sphere

        scene = _default_no_shadows(n, "raster")
        # default.toml gives its sphere its own level (4); set that field to the level swept.
        scene = eqx.tree_at(lambda s: s.objects, scene, tuple(
            dataclasses.replace(o, tessellation=level) if isinstance(o, Sphere) else o for o in scene.objects))
        bar.running(f"level {level}: compiling raster")
        prog = _Program(scene).warm()
        img, best = prog.best(cfg.repeats, min_seconds=cfg.min_seconds)
        c.add(20 * 4**level, relative_rmse(img, ref), best)
        rows.append((level, 20 * 4**level, prog.compile_s))
        bar.step(f"level {level}")
    c.compile_s = rows[0][2]
    fig = _figure(img_dir / "report_tessellation.png", [c], x="param", xlabel="sphere triangles (icosphere 20 x 4^level)",
                  title=f"tessellated vs analytic sphere, default {n}x{n}")
    tri_rows = "\n".join(f"| {lv} | {tris} | {_fmt(cs)} |" for lv, tris, cs in rows)
    md = (f"Scene `default` without shadows at {n}x{n}: the rasterizer draws the sphere as an "
          "icosphere of the given level (smooth vertex normals), the ray tracer (reference, "
          f"{ref_t * 1e3:.1f} ms) intersects the analytic sphere. Each level is its own program. The "
          "polygon's distance to the sphere shrinks like the square of the edge length, i.e. like "
          "1/triangles (slope -1 against the triangle count). At this image size the error is made "
          "of whole silhouette pixels flipping while the polygon's edge is farther than rounding from "
          "pixel centres (the lower levels), then of the interpolated normals only (the higher "
          "levels), so the curve falls in steps rather than along a line. From the lowest to the "
          f"highest level the run time changes {max(c.times) / min(c.times):.2g}x while the triangle "
          f"count grows {c.values[-1] / c.values[0]:.0f}x: the per-pixel work weighs at {n}x{n}.\n\n"
          + _picture("tessellation", fig) + _slope_table([c], "triangles", "-1 vs triangles")
          + "\n\n" + _curve_table([c], "sphere triangles")
          + "\n\n| level | sphere triangles | compile (s) |\n|---:|---:|---:|\n" + tri_rows)
    return Section("tessellation", "Tessellation level against the analytic sphere", md, fig)


def section_precision(cfg: Config, bar: _Progress, img_dir: Path) -> Section:
    n = cfg.size
    rows = []
    for method in cfg.precision_methods:
        bar.running(f"{method} float32 and float64")
        p32 = _Program(_load("default", method=method, width=n, height=n)).warm()
        img32, t32 = p32.best(cfg.repeats, min_seconds=cfg.min_seconds)
        with jax.enable_x64(True):
            from .scene import load_scene

            s64 = load_scene("default", dtype=jnp.float64,
                             overrides={"render": {"method": method, "width": n, "height": n}})
            p64 = _Program(s64).warm()
            img64, t64 = p64.best(cfg.repeats, min_seconds=cfg.min_seconds)
        rows.append((method, float(np.max(np.abs(img32 - img64))), relative_rmse(img32, img64), t32, t64,
                     p32.compile_s, p64.compile_s))
        bar.step(f"precision {method}")
    table = ["| method | max abs error (f32 vs f64) | relative RMSE | f32 run (s) | f64 run (s) | "
             "f64 / f32 time | f32 compile (s) | f64 compile (s) |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for m, e, r, t32, t64, c32, c64 in rows:
        table.append(f"| {m} | {_fmt(e)} | {_fmt(r)} | {_fmt(t32)} | {_fmt(t64)} | {_fmt(t64 / t32)} | "
                     f"{_fmt(c32)} | {_fmt(c64)} |")
    md = (f"Scene `default` at {n}x{n}, loaded once in float32 and once in float64 "
          "(`load_scene(..., dtype=jnp.float64)` under `jax.enable_x64`), same method and settings. "
          "The float32 image's error is a few float32 roundings amplified by the specular exponent "
          "(40); single pixels can differ by more where a silhouette or shadow edge passes within "
          "rounding of a pixel centre.\n\n" + "\n".join(table))
    return Section("precision", "Float32 against float64", md)


class _StabilityRun:
    """``tests/test_stability.py`` (all of it, or the tests selected by ``-k``) in a pytest
    subprocess, started first so that it runs while the timed sections run (its own wall time is
    reported; it times nothing itself)."""

    def __init__(self, k: str | None = None):
        self.tests = Path(__file__).resolve().parent.parent / "tests" / "test_stability.py"
        self.k, self.proc = k, None
        if self.tests.exists():
            self.tmp = tempfile.TemporaryDirectory()
            self.out = Path(self.tmp.name) / "stability.json"
            self.log = open(Path(self.tmp.name) / "pytest.txt", "w+")  # noqa: SIM115 - read at the end
            # A clean pytest environment: under an outer pytest-xdist worker the suite would
            # otherwise write its records to a per-worker file name.
            env = {k_: v for k_, v in os.environ.items() if not k_.startswith("PYTEST_")}
            env.update(JAXGFX_STABILITY_JSON=str(self.out), JAX_PLATFORMS=os.environ.get("JAX_PLATFORMS", "cpu"),
                       COLUMNS="1000")  # pytest cuts -rA summary lines (and their reasons) to the width
            cmd = [sys.executable, "-m", "pytest", str(self.tests), "-rA", "-p", "no:cacheprovider"]
            if k:
                cmd += ["-k", k]
            self.t0 = time.perf_counter()
            self.t1 = None  # when pytest exited (a watcher thread notes it)
            self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT, text=True, env=env,
                                         cwd=self.tests.parent.parent)
            import threading

            def watch():
                self.proc.wait()
                self.t1 = time.perf_counter()

            threading.Thread(target=watch, daemon=True).start()

    @property
    def seconds(self) -> float:
        """Wall time of the pytest run (so far, while it runs)."""
        if self.proc is None:
            return 0.0
        return (self.t1 if self.t1 is not None else time.perf_counter()) - self.t0

    def describe(self) -> str:
        return ("the whole of `tests/test_stability.py`" if not self.k
                else f"a subset of `tests/test_stability.py` (`pytest -k \"{self.k}\"`), not the whole suite")

    def section(self, bar: _Progress) -> Section:
        if self.proc is None:
            bar.step("stability (no tests)")
            return Section("stability", "Stability on stiff and extreme cases",
                           f"`{self.tests}` not found: run `jaxgfx report` from a source checkout.")
        bar.running("waiting for pytest")
        self.proc.wait()
        while self.t1 is None:  # the watcher notes the exit time right after wait returns
            time.sleep(0.01)
        seconds = self.seconds
        self.log.seek(0)
        stdout = self.log.read()
        self.log.close()
        records = json.loads(self.out.read_text()) if self.out.exists() else []
        self.tmp.cleanup()
        bar.step("stability suite")
        sec = _stability_section(stdout, records, seconds, what=self.describe())
        return sec


def _stability_section(stdout: str, records: list[dict], seconds: float, *,
                       what: str = "the whole of `tests/test_stability.py`") -> Section:
    outcome, reason = {}, {}
    for line in stdout.splitlines():
        for status in ("PASSED", "FAILED", "XFAIL", "XPASS", "ERROR"):
            if line.startswith(status + " "):
                node, _, why = line[len(status) + 1:].partition(" - ")
                why = why.strip()
                if status == "FAILED" and why.startswith("[XPASS(strict)]"):
                    # A strict expected failure that now passes: the defect is fixed, the mark stays.
                    status, why = "XPASS(strict)", why[len("[XPASS(strict)]"):].strip()
                outcome[node.strip()] = status
                reason[node.strip()] = why
    counts = {}
    for st in outcome.values():
        counts[st] = counts.get(st, 0) + 1
    summary = ", ".join(f"{v} {k.lower()}" for k, v in sorted(counts.items())) or "no results"
    rows = ["| case | measured error | tolerance | within | test outcome |", "|---|---:|---:|:---:|---|"]
    for r in records:
        note = f" {r['note']}" if r.get("note") else ""
        rows.append(f"| {r['case']}{note} | {_fmt(r['error'])} | {_fmt(r['tol'])} | "
                    f"{'yes' if r['passed'] else '**no**'} | {outcome.get(r.get('test', ''), '?')} |")
    xfails = sorted({(n, reason[n]) for n, st in outcome.items() if st == "XFAIL"})
    xf = "\n".join(f"- `{n.split('::')[-1]}`: {why}" for n, why in xfails) or "- none"
    bad = sorted(n for n, st in outcome.items() if st in ("FAILED", "ERROR", "XPASS"))
    bad_md = ("\n\n**Unexpected outcomes:** " + ", ".join(f"`{n}` ({outcome[n]})" for n in bad)) if bad else ""
    fixed = sorted(n for n, st in outcome.items() if st == "XPASS(strict)")
    if fixed:
        bad_md += ("\n\n**Fixed, still marked:** these tests carry `xfail(strict=True)` but now pass, "
                   "which pytest reports as a failure until the mark is removed (rows marked "
                   "XPASS(strict) below): " + ", ".join(f"`{n.split('::')[-1]}`" for n in fixed))
    md = (f"Run by the report: {what} ({summary}; {seconds:.0f} s wall, "
          "in parallel with the timed sections). Every row is one check: the measured error "
          "against an independent reference (float64 numpy, an analytic value, another method, the "
          "unscaled scene, or finite differences) and the tolerance derived in the test's comments; "
          "counts (pixels, leaves) have tolerance 0. Rows marked **no** belong to tests marked as "
          "expected failures (`xfail(strict=True)`): known defects of the module named, reported to "
          "its owner. [stability.md](stability.md) explains each case and how it is handled."
          + bad_md + "\n\n" + "\n".join(rows) + "\n\nExpected failures (what still fails, and why):\n\n" + xf)
    return Section("stability", "Stability on stiff and extreme cases", md)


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
    from . import leaveout as L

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
    from .bench.raster import two_k_scene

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
          "rasterization work, and no saving can be measured there. Until the dot products of "
          "3-vectors were written as elementwise sums (`jaxgfx._safe.axis_sum`), the raster's "
          "shading was dominated by XLA's reduce loops over the 3 components, and this case did not "
          "render measurably faster without the term (0.99x in session 2's report); the Phong sum "
          "alone became 3x faster and the saving visible. Emitters: `sphere-on-floor` "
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


_SECTION_FNS: dict[str, Callable] = {
    "montecarlo": section_montecarlo, "antialias": section_antialias, "soft": section_soft,
    "shadows": section_shadows, "tessellation": section_tessellation, "precision": section_precision,
    "leaveout": section_leaveout,
}


def _steps(cfg: Config, name: str) -> int:
    n_cases = 5 if cfg.leaveout_cases is None else len(cfg.leaveout_cases)
    n_cases += cfg.leaveout_cases is None or any(c.startswith("specular") for c in cfg.leaveout_cases)
    return {"montecarlo": 2 * len(cfg.estimators) + 1, "antialias": 3, "soft": 4,
            "shadows": sum(len(sz) for _, sz in cfg.shadow_sweeps), "tessellation": len(cfg.levels) + 1,
            "precision": len(cfg.precision_methods), "stability": 1,
            "leaveout": n_cases + len(cfg.hidden_sizes)}[name]


def _run_one(name: str, cfg: Config, img_dir: Path, bar: _Progress, stability=None) -> Section:
    t0 = time.perf_counter()
    try:
        sec = stability.section(bar) if name == "stability" else _SECTION_FNS[name](cfg, bar, img_dir)
    except Exception as e:  # noqa: BLE001 - one broken part must not hide the others
        import traceback

        tb = traceback.format_exc(limit=4)
        sec = Section(name, name, f"This section failed: `{type(e).__name__}: {e}`\n\n```\n{tb}\n```")
    sec.seconds = time.perf_counter() - t0
    return sec


def _check_names(names) -> list[str]:
    names = [names] if isinstance(names, str) else list(names)
    bad = [n for n in names if n not in SECTIONS]
    if bad:
        raise ValueError(f"names: unknown section(s) {', '.join(map(repr, bad))}; "
                         f"choose from {', '.join(SECTIONS)}")
    if not names:
        raise ValueError(f"names: no section to run; choose from {', '.join(SECTIONS)}")
    return names


def run_sections(names, cfg: Config, img_dir: Path, *, progress: bool = True,
                 img_link: str = "img") -> list[Section]:
    """Run the named sections in one process (so that programs are compiled once and shared),
    with the stability suite in a subprocess alongside (started first); a section that raises is
    reported in its place, not fatal. One progress bar per section on stderr (``progress``).
    Figures go to ``img_dir``; the Markdown links them as ``img_link/NAME.png``.
    Returns the sections in ``names`` order."""
    names = _check_names(names)
    img_dir = Path(img_dir)
    stability = _StabilityRun(cfg.stability_k) if "stability" in names else None
    done = {}
    saved = dict(_COMPILER_OPTIONS), _IMG_LINK[0]
    _COMPILER_OPTIONS.clear()
    _COMPILER_OPTIONS.update(dict(cfg.compiler_options))
    _IMG_LINK[0] = img_link.rstrip("/")
    try:
        for n in names:
            if n != "stability":
                bar = _Progress(_steps(cfg, n), progress, section=n)
                try:
                    done[n] = _run_one(n, cfg, img_dir, bar)
                finally:
                    bar.close()
        if stability is not None:
            bar = _Progress(1, progress, section="stability")
            try:
                done["stability"] = _run_one("stability", cfg, img_dir, bar, stability)
            finally:
                bar.close()
            done["stability"].seconds = stability.seconds
    finally:
        _COMPILER_OPTIONS.clear()
        _COMPILER_OPTIONS.update(saved[0])
        _IMG_LINK[0] = saved[1]
        if stability is not None and stability.proc is not None and stability.proc.poll() is None:
            stability.proc.kill()
    return [done[n] for n in names]


_MODE_TEXT = {
    "full": "full sizes",
    "quick": "quick sizes (`--quick`: small images and sweeps; numbers are rough)",
    "tiny": "tiny sizes (`--tiny`: the smallest run that gives every table, for tests of the report; "
            "a subset of estimators and cases, programs compiled with XLA optimisation off, so its "
            "numbers mean nothing)",
}


def _header(cfg: Config, sections: list[Section], wall_s: float, argv: list[str], *,
            load: tuple = (), stability: str = "") -> str:
    dev = jax.devices()[0]
    lines = [
        "# Report: error against run time, stability, leaving out",
        "",
        "Generated by `jaxgfx report" + (" " + " ".join(argv) if argv else "") + "` "
        f"({_MODE_TEXT[cfg.mode]}); do not edit by hand.",
        "",
        f"- **wall time of this run: {wall_s / 60:.1f} min** ({wall_s:.0f} s); the timed sections run "
        "one after another in one process (each program compiled once and shared between "
        "sections), the stability suite in a pytest subprocess alongside",
        f"- machine: {platform.machine()}, {os.cpu_count()} CPU cores, JAX {jax.__version__} on "
        f"{jax.default_backend()} ({dev.device_kind}); other jobs shared the cores, so times are "
        "comparable within a table (same run), not across machines",
    ]
    if load:
        lines.append("- load average (1, 5, 15 min) at the start: " + ", ".join(f"{x:.1f}" for x in load[0])
                     + "; at the end: " + ", ".join(f"{x:.1f}" for x in load[1]))
    if stability:
        lines.append(f"- stability: {stability}")
    lines += [
        f"- date: {time.strftime('%Y-%m-%d %H:%M')}",
        "",
        "| section | time (s) |",
        "|---|---:|",
    ]
    lines += [f"| [{s.title}](#{s.name}) | {s.seconds:.0f}{' (in parallel)' if s.name == 'stability' else ''} |"
              for s in sections]
    return "\n".join(lines)


def _writable_file(p: argparse.ArgumentParser, path: Path, what: str):
    """``p.error`` (exit 2, before anything runs) unless ``path`` can be written as a file."""
    if path.exists() and path.is_dir():
        p.error(f"{what} {path}: is a folder; give a file name, e.g. {path / 'report.md'}")
    if path.suffix.lower() != ".md":
        p.error(f"{what} {path}: expected a Markdown file name ending in .md, e.g. docs/report.md")
    _writable_dir(p, path.parent, what)


def _writable_dir(p: argparse.ArgumentParser, folder: Path, what: str):
    if folder.exists() and not folder.is_dir():
        p.error(f"{what}: {folder} is a file, not a folder; choose another path")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        p.error(f"{what}: cannot create the folder {folder} ({e.strerror or e}); choose a writable path")
    if not os.access(folder, os.W_OK):
        p.error(f"{what}: the folder {folder} is not writable; choose a writable path")


def main(argv: list[str] | None = None) -> int:
    """``jaxgfx report [--quick | --tiny] [--only SECTION ...] [-o FILE] [--img-dir DIR]``: check
    the paths first (exit 2 with the reason), run the sections, write the Markdown."""
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(prog="jaxgfx report", description=__doc__.split("\n\n")[0])
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true",
                      help="small sizes and a fast subset of the stability suite (a few minutes)")
    mode.add_argument("--tiny", action="store_true",
                      help="the smallest run with every table and plot (tests of the report; numbers mean nothing)")
    p.add_argument("--only", action="append", choices=SECTIONS, metavar="SECTION",
                   help=f"run only this section (repeatable): {', '.join(SECTIONS)}")
    p.add_argument("--stability-k", default=None, metavar="EXPR",
                   help="pytest -k expression selecting stability tests (default: all; with --quick or "
                        f"--tiny: \"{QUICK_STABILITY}\"; '' for all)")
    p.add_argument("-o", "--output", "--out", default="docs/report.md",
                   help="Markdown file to write (default docs/report.md)")
    p.add_argument("--img-dir", default=None, help="where the PNGs go (default: img/ beside the output)")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    cfg = config("tiny" if a.tiny else "quick" if a.quick else "full", stability_k=a.stability_k)
    out = Path(a.output)
    _writable_file(p, out, "--output")
    img_dir = Path(a.img_dir) if a.img_dir else out.parent / "img"
    _writable_dir(p, img_dir, "--img-dir")
    link = Path(os.path.relpath(img_dir.resolve(), out.parent.resolve())).as_posix()
    names = [s for s in SECTIONS if a.only is None or s in a.only]
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    sections = run_sections(names, cfg, img_dir, progress=not a.no_progress, img_link="" if link == "." else link)
    wall = time.perf_counter() - t0
    stab = ""
    if "stability" in names:
        stab = ("the whole suite" if not cfg.stability_k else
                f"only the tests matching `-k \"{cfg.stability_k}\"` (a fast subset; the full run has every case)")
    body = [_header(cfg, sections, wall, argv, load=(load0, os.getloadavg()), stability=stab)]
    for s in sections:
        body.append(f'\n<a id="{s.name}"></a>\n\n## {s.title}\n\n_{s.seconds:.0f} s_\n\n{s.markdown}\n')
    out.write_text("\n".join(body))
    print(f"wrote {out} ({len(sections)} sections, {wall:.0f} s)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
