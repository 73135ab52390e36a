"""Leaving out what a scene does not need, measured by program size.

The program with a feature off must have strictly fewer jaxpr equations (counted recursively
through scan / while / cond / pjit bodies) than the same scene with it on. Nothing is compiled
except where a test says so; times belong to ``jaxgfx report``, never to tests.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgfx import leaveout as L

# Compiling is most of this module's time: its programs are compiled unoptimised
# (tests/conftest.py, unoptimised_programs).
pytestmark = pytest.mark.usefixtures("unoptimised_programs")


def test_count_equations_recurses_into_sub_jaxprs():
    # Hand count: top level 2 (scan, cond) plus the scan body 2 (mul, add), the cond branches
    # 1 (neg) + 0, and the while loop inside the first branch... kept simple: see below.
    def f(x):
        def body(c, _):
            return c * 2.0 + 1.0, None  # mul, add

        y, _ = jax.lax.scan(body, x, None, length=3)  # scan
        return jax.lax.cond(y > 0, lambda v: -v, lambda v: v, y)  # gt, cond, neg (branch 1)

    jaxpr = jax.make_jaxpr(f)(1.0)
    top = len(jaxpr.jaxpr.eqns)
    # Top: scan, gt, convert_element_type (bool -> index), cond; body: mul, add; branches: neg.
    assert L.count_equations(jaxpr) == top + 2 + 1
    counts = L.primitive_counts(jaxpr)
    assert counts["mul"] == 1 and counts["neg"] == 1 and counts["scan"] == 1
    # A jitted function is one pjit equation at the top; its body is counted too.
    assert L.count_equations(jax.make_jaxpr(jax.jit(f))(1.0)) == L.count_equations(jaxpr) + 1


@pytest.fixture(scope="module")
def sizes():
    out = {}
    for case in L.cases(size=16, spp=4):
        out[case.name] = (L.program_size(case.on), L.program_size(case.off))
    return out


@pytest.mark.parametrize("name", ["shadows (raytrace)", "shadows (raster)", "specular (raytrace)",
                                  "specular (raster)", "emitters (pathtrace)"])
def test_feature_off_gives_a_smaller_program(sizes, name):
    on, off = sizes[name]
    assert off.equations < on.equations, (name, on.equations, off.equations)


def test_what_is_left_out(sizes):
    # Specular: the Phong lobe max(0, v.wr)^f is exp(f log b) in safe_pow: one log per light
    # and hit program fewer. Shadows (raytrace): shadow rays are closest-hit queries, each with
    # a sphere and a plane intersection (sqrt for the sphere).
    on, off = sizes["specular (raytrace)"]
    assert off.count("log") < on.count("log")
    on, off = sizes["shadows (raytrace)"]
    assert off.count("sqrt") < on.count("sqrt")


def test_traced_program_has_the_same_equation_count(sizes):
    # jaxgfx report counts the equations of jax.jit(f).trace(...) (the trace it also lowers and
    # compiles); that must be the count of program_size's make_jaxpr.
    case = next(c for c in L.cases(size=16, spp=4) if c.name == "specular (raytrace)")
    f, args = L.render_program(case.off)
    assert L.count_equations(jax.jit(f).trace(*args).jaxpr) == sizes[case.name][1].equations


def test_hlo_op_count_also_smaller():
    case = next(c for c in L.cases(size=16) if c.name == "shadows (raytrace)")
    assert L.hlo_op_count(case.off) < L.hlo_op_count(case.on)


@pytest.mark.parametrize("where", ["behind", "offscreen"])
def test_hidden_triangles_are_culled_before_binning(where):
    # The raster's binning visits (triangle, pixel) pairs of each triangle's screen bounding box;
    # triangles behind the camera or outside the frustum must contribute no pair at all, so the
    # pair count of the scene with 2000 hidden triangles equals that of the scene alone.
    from jaxgfx.raster import vertex_stage, view_projection
    from jaxgfx.raster._bins import pair_count
    from jaxgfx.raster._rasterize import bounding_boxes  # what rasterize bins with
    from jaxgfx.tessellate import scene_triangles

    base = next(c for c in L.cases(size=16) if c.name == "shadows (raster)").off  # default, raster
    hidden = L.hidden_triangles(base, 2000, where=where)

    @eqx.filter_jit  # one program per scene, not every operation dispatched one by one
    def count(scene):
        positions, _, faces, _ = scene_triangles(scene)
        clip = vertex_stage(positions, view_projection(scene))
        boxes = bounding_boxes(clip[faces], height=16, width=16)
        return pair_count(boxes), faces.shape[0]

    def pairs(scene):
        p, f = count(scene)
        return int(p), int(f)

    (p0, f0), (p1, f1) = pairs(base), pairs(hidden)
    assert f1 == f0 + 2000
    assert p1 == p0


def test_shading_scene_fills_the_image():
    # The specular cases' scene: the plane must cover every pixel, so that every pixel shades.
    # Camera 5 above the plane looking straight down: a pixel's ray meets the plane at 5 times
    # its direction over unit depth, at most 5 (rx, ry) at the image corners.
    for method in ("raytrace", "raster"):
        on, off = L.shading_scene(method, 16), L.shading_scene(method, 16, specular=False)
        rx, ry = (float(v) for v in on.camera.half_extents(1.0))
        (plane,) = on.objects
        assert plane.bounded and 5 * max(rx, ry) < float(plane.size)
        assert len(on.lights) == 9 and not any(getattr(lt, "cast_shadows", False) for lt in on.lights)
        assert "specular" in on.materials["floor"].terms and "specular" not in off.materials["floor"].terms


def test_shading_program_is_the_shading_of_the_rendered_image():
    # The report's control (Phong alone at the pixels a shading scene sees) must compute what the
    # ray tracer's image holds: the same points (ray and plane), normals and viewer directions,
    # so the same colours up to float32 rounding of the two ways to the hit point (a few eps on
    # values below 1; 1e-5 is 80 eps).
    from jaxgfx.render import render

    scene = L.shading_scene("raytrace", 16)
    f, args = L.shading_program(scene)
    np.testing.assert_allclose(np.asarray(jax.jit(f)(*args)), np.asarray(render(scene)), atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="shading_scene"):
        L.shading_program(L.cases(size=16)[0].on)


def test_time_pair_reports_best_and_per_round_spread():
    # Structure only (tests time nothing): best against best, and the per-round ratios' range.
    f = jax.jit(lambda x: x * 2)
    x = jnp.ones(8)
    pt = L.time_pair(lambda: f(x), lambda: f(x), rounds=3, min_sample_s=0.0)
    assert pt.rounds == 3 and pt.calls == 1
    assert pt.ratio == pytest.approx(pt.a_s / pt.b_s)
    assert pt.ratio_lo <= pt.ratio_median <= pt.ratio_hi
    with pytest.raises(ValueError, match="rounds"):
        L.time_pair(lambda: f(x), lambda: f(x), rounds=0)


def test_bad_input():
    base = L.cases(size=16)[0].on
    with pytest.raises(ValueError, match="where"):
        L.hidden_triangles(base, 10, where="inside")
    with pytest.raises(ValueError, match="count"):
        L.hidden_triangles(base, 0)
    with pytest.raises(ValueError, match="scene"):
        L.program_size({"not": "a scene"})
    with pytest.raises(ValueError, match="lights"):
        L.shading_scene("raster", 8, lights=0)
    with pytest.raises(ValueError, match="repeats"):
        L.time_callable(lambda x: x, jnp.ones(2), repeats=0)
    assert np.isfinite(L.time_callable(lambda x: x * 2, jnp.ones(2), repeats=1).run_s)
