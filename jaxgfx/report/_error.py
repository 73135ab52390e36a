"""Error against run time for every approximate method: Monte Carlo estimators, antialiasing, the
soft rasterizer's sigma and gamma, shadow-map size and PCF, tessellation, float32 against float64."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._config import Config
from ._markdown import Section, _curve_table, _figure, _fmt, _picture, _Progress, _slope_table
from ._measure import Curve, _batched_mean, _compile, _Program, relative_rmse


def _load(src, **render):
    from ..scene import load_scene

    return load_scene(src, overrides={"render": render})


def _default_no_shadows(size: int, method: str, **render):
    from ..scene import load_scene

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
    from ..scene._types import ESTIMATORS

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
    from .._safe import safe_normalize
    from ..raster import interpolate, rasterize, vertex_stage, view_projection
    from ..shading import face_forward
    from ..shadows import shadow_visibility
    from ..tessellate import scene_triangles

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
        from ..scene._types import Sphere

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
            from ..scene import load_scene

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

