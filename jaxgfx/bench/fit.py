"""``jaxgfx bench fit``: inverse-shading cases, each fitted from a wrong guess to a noise-free
render, with the iterations, seconds and final parameter errors in one Markdown table.

Cases (each skipped with a note when its renderer is not in this checkout):

* **material + light** through ``raytrace`` and ``raster``: diffuse and specular colours,
  shininess (truths 1, 10, 50, 200, started at 20) and the point light's position, 10 numbers at
  once, Levenberg-Marquardt.
* **solvers on one case**: the raytrace case with f = 50 through LM, Gauss-Newton, BFGS and Adam.
* **pose from a silhouette** through ``soft``: a box's rotation and translation (BFGS).
* **a light from its shadow** through ``raster`` with ``smooth_shadows``: a point light's position.
* **albedo through the path tracer**: a sphere on a plane under a small spherical lamp; the target
  is rendered with another key and 4x the samples, the fit uses one fixed key (common random
  numbers). Levenberg-Marquardt (when the path tracer has forward-mode derivatives) and BFGS
  against Adam (learning rate 0.05, with and without decay: the setting of the Mitsuba 3
  gradient-based optimisation tutorial) run in the same process.

The error of a parameter is ``|fit - truth| / |truth|`` (2-norm for vectors).
``--docs FILE`` (default ``docs/inverse.md``) replaces the table between the markers
``<!-- bench-fit:begin -->`` and ``<!-- bench-fit:end -->``; ``--no-docs`` only prints it.
"""

from __future__ import annotations

import argparse
import importlib.util
import platform
import sys
from pathlib import Path

import jax
import numpy as np

__all__ = ["main", "run", "ball_scene", "material_light_case", "albedo_case", "BALL_TRUTH", "BALL_START",
           "BALL_PARAMS", "rel_err"]

BALL_PARAMS = ["materials.ball.diffuse", "materials.ball.specular", "materials.ball.shininess",
               "lights[0].position"]
BALL_TRUTH = {"materials.ball.diffuse": [0.6, 0.3, 0.2], "materials.ball.specular": [0.5, 0.5, 0.5],
              "materials.ball.shininess": 50.0, "lights[0].position": [2.0, 2.0, 3.0]}
# The wrong guess: grey colours, a duller highlight, the light 0.87 units away from the truth.
# f0 = 20 keeps some highlight in view for every truth from 1 to 200.
BALL_START = {"materials.ball.diffuse": [0.3, 0.3, 0.3], "materials.ball.specular": [0.2, 0.2, 0.2],
              "materials.ball.shininess": 20.0, "lights[0].position": [1.5, 2.5, 2.5]}
SHININESS = (1.0, 10.0, 50.0, 200.0)
MARK_BEGIN, MARK_END = "<!-- bench-fit:begin -->", "<!-- bench-fit:end -->"


def rel_err(got, want) -> float:
    got, want = np.asarray(got, np.float64), np.asarray(want, np.float64)
    return float(np.linalg.norm(got - want) / np.linalg.norm(want))


def ball_scene(values: dict, *, size: int = 48, method: str = "raytrace") -> dict:
    """A glossy sphere filling most of a ``size`` x ``size`` view, one point light."""
    return {
        "render": {"method": method, "width": size, "height": size, "tessellation": 4,
                   "background": [0.05, 0.05, 0.07]},  # so the unlit side shows against it
        "camera": {"position": [0, 0, 3.5], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y": 40.0},
        "lights": [{"type": "point", "position": list(values["lights[0].position"]), "color": [1, 1, 1]}],
        "materials": {"ball": {"diffuse": list(values["materials.ball.diffuse"]),
                               "specular": list(values["materials.ball.specular"]),
                               "shininess": float(values["materials.ball.shininess"])}},
        "objects": [{"type": "sphere", "center": [0, 0, 0], "radius": 1.0, "material": "ball"}],
    }


def available(method: str) -> bool:
    return importlib.util.find_spec(f"jaxgfx.{method}") is not None


def material_light_case(method: str, shininess: float, *, size: int = 48, max_steps: int = 80):
    """Fit the 10 numbers of BALL_PARAMS from BALL_START; returns ``(result, truth, row)``."""
    from ..fit import fit
    from ..render import render
    from ..scene import load_scene

    truth = dict(BALL_TRUTH, **{"materials.ball.shininess": shininess})
    truth_scene = load_scene(ball_scene(truth, size=size, method=method))
    target = np.asarray(render(truth_scene))
    res = fit(truth_scene, target, BALL_START, max_steps=max_steps)
    errs = [rel_err(res.values[p], truth[p]) for p in BALL_PARAMS]
    row = [f"{method}", f"{shininess:g}", f"{size}x{size}", "lm", str(res.steps), f"{res.seconds:.2f}",
           f"{res.seconds - res.compile_seconds:.2f}", *(f"{e:.1e}" for e in errs), res.stopped]
    return res, truth, row


def solver_case(solver: str, *, shininess: float = 50.0, size: int = 48, max_steps: int = 80, **kw):
    """The raytrace material + light case with another solver; returns ``(result, row)``."""
    from ..fit import fit
    from ..render import render
    from ..scene import load_scene

    truth = dict(BALL_TRUTH, **{"materials.ball.shininess": shininess})
    truth_scene = load_scene(ball_scene(truth, size=size))
    target = np.asarray(render(truth_scene))
    res = fit(truth_scene, target, BALL_START, solver=solver, max_steps=max_steps, **kw)
    errs = [rel_err(res.values[p], truth[p]) for p in BALL_PARAMS]
    name = solver + "".join(f", {k} {v:g}" for k, v in kw.items())
    row = [name, str(res.steps), f"{res.seconds:.2f}", f"{res.seconds - res.compile_seconds:.2f}",
           f"{max(errs):.1e}", res.stopped]
    return res, row


SOLVER_RUNS = (("lm", 80, {}), ("gauss_newton", 80, {}), ("bfgs", 400, {}),
               ("adam", 400, {"learning_rate": 0.05, "decay": 0.995}))


# --- pose from a silhouette (soft) ----------------------------------------------------------------

POSE_TRUTH = [0.3, -0.4, 0.2, 0.1, -0.05, 0.1]  # rotation vector (rad), translation


def box_scene(*, size: int = 32, sigma: float = 1e-3) -> dict:
    """A 1.2 x 0.7 x 0.4 box (no small-angle symmetry), flat white, in front of the camera."""
    from ..geometry.mesh import cube

    v, f = cube()
    v = v * np.array([0.6, 0.35, 0.2])
    return {"render": {"method": "soft", "width": size, "height": size, "sigma": sigma},
            "camera": {"position": [0, 0, 3.0], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y": 40.0},
            "materials": {"white": {"emission": [1, 1, 1], "diffuse": [0, 0, 0]}},
            "objects": [{"type": "mesh", "vertices": v.tolist(), "faces": f.tolist(), "material": "white"}]}


def pose_case(*, size: int = 32, sigma: float = 1e-3, max_steps: int = 150, solver: str = "bfgs"):
    """Fit ``objects[0].pose`` from the box's silhouette; returns ``(result, truth_scene, row)``."""
    import jax.numpy as jnp

    from ..fit import fit, posed_vertices, rotation_matrix, silhouette
    from ..scene import load_scene

    base = load_scene(box_scene(size=size, sigma=sigma))
    truth = base.with_value("objects[0].vertices", posed_vertices(base.objects[0].vertices,
                                                                  jnp.asarray(POSE_TRUTH, base.dtype)))
    target = np.asarray(silhouette(truth))
    res = fit(base, target, ["objects[0].pose"], solver=solver, output="silhouette", max_steps=max_steps)
    got = np.asarray(res.values["objects[0].pose"], np.float64)
    R = np.asarray(rotation_matrix(jnp.asarray(got[:3]))).T @ np.asarray(rotation_matrix(jnp.asarray(POSE_TRUTH[:3])))
    angle = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))
    shift = float(np.linalg.norm(got[3:] - np.asarray(POSE_TRUTH[3:])))
    row = [f"{size}x{size}", f"{sigma:g}", solver, str(res.steps), f"{res.seconds:.1f}",
           f"{res.seconds - res.compile_seconds:.1f}", f"{angle:.2e}", f"{shift:.1e}", res.stopped]
    return res, truth, row


# --- a light from its shadow (raster, smooth shadow map) ---------------------------------------

SHADOW_LIGHT_TRUTH = [1.0, 3.0, 0.5]
SHADOW_LIGHT_START = [0.3, 2.5, 1.2]


def shadow_scene(light, *, size: int = 48, shadow_map_size: int = 1024) -> dict:
    """A ball on a square floor, one point light casting a smooth (differentiable) shadow."""
    return {"render": {"method": "raster", "width": size, "height": size, "smooth_shadows": True,
                       "shadow_map_size": shadow_map_size, "pcf": 3, "tessellation": 3},
            "camera": {"position": [0, 3.0, 3.5], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y": 40.0},
            "lights": [{"type": "point", "position": list(light), "color": [1, 1, 1], "cast_shadows": True}],
            "materials": {"floor": {"diffuse": [0.8, 0.8, 0.8]}, "ball": {"diffuse": [0.8, 0.3, 0.2]}},
            "objects": [{"type": "plane", "point": [0, 0, 0], "normal": [0, 1, 0], "tangent": [1, 0, 0],
                         "size": 2.0, "material": "floor"},
                        {"type": "sphere", "center": [0, 0.6, 0], "radius": 0.5, "material": "ball"}]}


def shadow_case(*, size: int = 48, shadow_map_size: int = 1024, max_steps: int = 80):
    """Fit ``lights[0].position``; returns ``(result, row)``."""
    from ..fit import fit
    from ..render import render
    from ..scene import load_scene

    target = np.asarray(render(load_scene(shadow_scene(SHADOW_LIGHT_TRUTH, size=size,
                                                        shadow_map_size=shadow_map_size))))
    start = load_scene(shadow_scene(SHADOW_LIGHT_START, size=size, shadow_map_size=shadow_map_size))
    res = fit(start, target, ["lights[0].position"], max_steps=max_steps)
    err = rel_err(res.values["lights[0].position"], SHADOW_LIGHT_TRUTH)
    row = [f"{size}x{size}", str(shadow_map_size), "lm", str(res.steps), f"{res.seconds:.1f}",
           f"{res.seconds - res.compile_seconds:.1f}", f"{err:.1e}", res.stopped]
    return res, row


# --- path tracer --------------------------------------------------------------------------------

ALBEDO_TRUTH = [0.7, 0.45, 0.25]
ALBEDO_START = [0.3, 0.3, 0.3]


def albedo_scene(albedo, *, size: int = 32, spp: int = 8) -> dict:
    """Sphere on a plane, small spherical lamp (the sphere-on-floor benchmark scene, smaller)."""
    return {
        "render": {"method": "pathtrace", "width": size, "height": size, "spp": spp, "max_depth": 3},
        "camera": {"position": [0, 1.5, 5], "target": [0, -0.3, 0], "up": [0, 1, 0], "fov_y": 45.0},
        "materials": {"ball": {"diffuse": list(albedo)}, "floor": {"diffuse": [0.5, 0.5, 0.5]},
                      "light": {"diffuse": [0, 0, 0], "emission": [250, 250, 250]}},
        "objects": [
            {"type": "sphere", "center": [0, 0, 0], "radius": 1.0, "material": "ball"},
            {"type": "plane", "point": [0, -1, 0], "normal": [0, 1, 0], "size": 6.0, "material": "floor"},
            {"type": "sphere", "center": [2, 3, 2], "radius": 0.25, "material": "light"},
        ],
    }


def albedo_case(*, size: int = 32, spp: int = 32, target_spp: int = 128, lm_steps: int = 20,
                adam_steps: int = 200, lm_keys=(0, 1, 2, 3)):
    """LM (several fixed keys) and Adam (Mitsuba's setting) on fixed-key objectives.

    Returns ``(rows, results)``. The target is rendered with key 1234 at ``target_spp``; every fit
    render uses one fixed key at ``spp`` (common random numbers)."""
    from ..fit import fit
    from ..render import render
    from ..scene import load_scene

    target = np.asarray(render(load_scene(albedo_scene(ALBEDO_TRUTH, size=size, spp=target_spp)),
                               key=jax.random.key(1234)))
    start = load_scene(albedo_scene(ALBEDO_START, size=size, spp=spp))
    path = "materials.ball.diffuse"
    runs = [("lm", k, dict(solver="lm", max_steps=lm_steps)) for k in lm_keys]
    runs += [("bfgs", k, dict(solver="bfgs", max_steps=3 * lm_steps)) for k in lm_keys]
    # Mitsuba's tutorial optimises the reflectance itself (no sigmoid) with Adam, lr = 0.05; the
    # identity map here (bounds None, None) gives Adam the same coordinates.
    adam = dict(solver="adam", learning_rate=0.05, max_steps=adam_steps, bounds={path: (None, None)})
    runs += [("adam lr 0.05", 0, dict(adam, decay=1.0)), ("adam lr 0.05, decay 0.99/step", 0, dict(adam, decay=0.99))]
    rows, results = [], {}
    for name, k, kw in runs:
        try:
            res = fit(start, target, {path: ALBEDO_START}, key=jax.random.key(k), **kw)
        except ValueError as e:  # a renderer that differentiates in reverse mode only: no LM
            if "reverse mode" not in str(e):
                raise
            rows.append([name, str(k), "-", "-", "-", "-", "-", "-", "n/a: reverse-mode renderer"])
            continue
        errs = np.array([rel_err(v[path], ALBEDO_TRUTH) for v in res.value_history])

        def first_below(t, errs=errs):
            idx = np.flatnonzero(errs < t)
            return str(int(idx[0])) if idx.size else f"never ({len(errs) - 1})"

        at50 = f"{errs[50]:.2%}" if len(errs) > 50 else "-"
        rows.append([name, str(k), str(res.steps), first_below(0.01), first_below(0.001), at50,
                     f"{errs[-1]:.2%}", f"{res.seconds:.1f}", res.stopped])
        results[(name, k)] = (res, errs)
    return rows, results


# --- table --------------------------------------------------------------------------------------


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(" --- " for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def run(*, size: int = 48, methods=("raytrace", "raster"), shininess=SHININESS, pathtrace: bool = True,
        solvers: bool = True, pose: bool = True, shadow: bool = True, max_steps: int = 80,
        log=print) -> str:
    """Run the cases and return the Markdown block."""
    out = []
    header = ["method", "f (truth)", "image", "solver", "steps", "seconds", "seconds after compile",
              "err diffuse", "err specular", "err shininess", "err light pos", "stopped"]
    rows, skipped = [], []
    for method in methods:
        if not available(method):
            skipped.append(method)
            continue
        for f in shininess:
            _, _, row = material_light_case(method, f, size=size, max_steps=max_steps)
            log("  " + " | ".join(row))
            rows.append(row)
    out.append("**Material and light from one image** (diffuse, specular, shininess, light position: "
               "10 numbers; start: grey colours, f = 20, light 0.87 away)\n")
    out.append(_table(header, rows))
    if skipped:
        out.append(f"\nNot run (renderer not in this checkout): {', '.join(skipped)}.")
    if solvers:
        out.append(f"\n**Solvers on one case** (raytrace, f = 50, {size}x{size}, the same start; "
                   "largest error over the four parameters)\n")
        srows = []
        for solver, steps, kw in SOLVER_RUNS:
            _, row = solver_case(solver, size=size, max_steps=steps, **kw)
            log("  " + " | ".join(row))
            srows.append(row)
        out.append(_table(["solver", "steps", "seconds", "seconds after compile", "max error", "stopped"], srows))
    if pose:
        out.append("\n**Mesh pose from a silhouette** (soft rasteriser coverage, box 1.2 x 0.7 x 0.4; "
                   "truth: rotation vector (0.3, -0.4, 0.2) rad = 31 degrees, translation (0.1, -0.05, 0.1); "
                   "start: the box as loaded)\n")
        if available("soft"):
            rows = []
            for solver in ("lm", "bfgs"):  # LM through soft's forward-mode sums, BFGS through its VJP
                _, _, row = pose_case(solver=solver)
                log("  " + " | ".join(row))
                rows.append(row)
            out.append(_table(["image", "sigma", "solver", "steps", "seconds", "seconds after compile",
                               "rotation error (deg)", "translation error", "stopped"], rows))
        else:
            out.append("Not run: `jaxgfx.soft` is not in this checkout.")
    if shadow:
        out.append("\n**A light's position from its shadow** (raster with `smooth_shadows`, point light "
                   "(cube shadow map), ball on a floor; truth (1, 3, 0.5), start (0.3, 2.5, 1.2): 1.11 away)\n")
        if available("shadows"):
            _, row = shadow_case()
            log("  " + " | ".join(row))
            out.append(_table(["image", "shadow map", "solver", "steps", "seconds", "seconds after compile",
                               "err light pos", "stopped"], [row]))
        else:
            out.append("Not run: `jaxgfx.shadows` is not in this checkout.")
    if pathtrace:
        out.append("\n**Albedo through the path tracer** (sphere on a plane, 32x32; every fit render "
                   "uses 32 spp with one fixed key; the target has 128 spp with another key; "
                   "error = |albedo - truth| / |truth|, truth (0.7, 0.45, 0.25), start (0.3, 0.3, 0.3))\n")
        if available("pathtrace"):
            prow, _ = albedo_case()
            for r in prow:
                log("  " + " | ".join(r))
            out.append(_table(["solver", "key", "steps", "steps to 1%", "steps to 0.1%", "error at step 50",
                               "final error", "seconds", "stopped"], prow))
        else:
            out.append("Not run: `jaxgfx.pathtrace` is not in this checkout.")
    dev = jax.devices()[0]
    out.append(f"\n`jaxgfx bench fit` on {platform.processor() or platform.machine()}, "
               f"{dev.platform} ({dev.device_kind}), jax {jax.__version__}. "
               "Seconds include compilation (one compile per problem structure, reused by the "
               "following rows of the same method).")
    return "\n".join(out)


def write_docs(block: str, path: str) -> None:
    p = Path(path)
    text = p.read_text() if p.exists() else ""
    if MARK_BEGIN in text and MARK_END in text:
        head, rest = text.split(MARK_BEGIN, 1)
        _, tail = rest.split(MARK_END, 1)
        text = f"{head}{MARK_BEGIN}\n{block}\n{MARK_END}{tail}"
    else:
        text = f"{text}\n{MARK_BEGIN}\n{block}\n{MARK_END}\n"
    p.write_text(text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="jaxgfx bench fit", description=__doc__.split("\n\n")[0])
    parser.add_argument("--size", type=int, default=48, help="image size of the material cases")
    parser.add_argument("--methods", default="raytrace,raster")
    parser.add_argument("--shininess", default=",".join(f"{f:g}" for f in SHININESS))
    parser.add_argument("--max-steps", type=int, default=80)
    parser.add_argument("--no-pathtrace", action="store_true")
    parser.add_argument("--no-solvers", action="store_true", help="skip the solver comparison")
    parser.add_argument("--no-pose", action="store_true", help="skip the soft-silhouette pose case")
    parser.add_argument("--no-shadow", action="store_true", help="skip the light-from-its-shadow case")
    parser.add_argument("--docs", default="docs/inverse.md", help="Markdown file to update")
    parser.add_argument("--no-docs", action="store_true")
    args = parser.parse_args(argv)
    block = run(size=args.size, methods=tuple(m for m in args.methods.split(",") if m),
                shininess=tuple(float(f) for f in args.shininess.split(",")),
                pathtrace=not args.no_pathtrace, solvers=not args.no_solvers, pose=not args.no_pose, shadow=not args.no_shadow,
                max_steps=args.max_steps,
                log=lambda s: print(s, file=sys.stderr, flush=True))
    print(block)
    if not args.no_docs:
        write_docs(block, args.docs)
        print(f"(table written into {args.docs})", file=sys.stderr)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
