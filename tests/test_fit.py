"""Inverse shading (jaxgfx.fit): recovery from noise-free renders, gradients against central
differences in float64, robust losses against a numpy reference, masks, NaN handling, bad input,
and the CLI.

Images are small (16x16, 24x24) and shapes are reused so that compiled steps are shared: a fit's
compiled step is keyed on the problem's structure, not on its numbers.
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgfx.fit import fit, fit_problem, linear_to_srgb, srgb_to_linear
from jaxgfx.render import render
from jaxgfx.scene import load_scene

# Compiling is most of this module's time: its programs are compiled unoptimised
# (tests/conftest.py, unoptimised_programs).
pytestmark = pytest.mark.usefixtures("unoptimised_programs")

PARAMS = ["materials.ball.diffuse", "materials.ball.specular", "materials.ball.shininess",
          "lights[0].position"]
TRUTH = {"materials.ball.diffuse": [0.6, 0.3, 0.2], "materials.ball.specular": [0.5, 0.5, 0.5],
         "materials.ball.shininess": 50.0, "lights[0].position": [2.0, 2.0, 3.0]}
START = {"materials.ball.diffuse": [0.3, 0.3, 0.3], "materials.ball.specular": [0.2, 0.2, 0.2],
         "materials.ball.shininess": 15.0, "lights[0].position": [1.5, 2.5, 2.5]}


def ball_dict(size=24, method="raytrace", values=TRUTH):
    """A glossy sphere filling most of the view, one point light."""
    return {
        "render": {"method": method, "width": size, "height": size},
        "camera": {"position": [0, 0, 3.5], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y": 40.0},
        "lights": [{"type": "point", "position": list(values["lights[0].position"]), "color": [1, 1, 1]}],
        "materials": {
            "ball": {"diffuse": list(values["materials.ball.diffuse"]),
                     "specular": list(values["materials.ball.specular"]),
                     "shininess": values["materials.ball.shininess"]},
            "unused": {"diffuse": [0.5, 0.5, 0.5]},
        },
        "objects": [{"type": "sphere", "center": [0, 0, 0], "radius": 1.0, "material": "ball"}],
    }


def rel_err(got, want):
    got, want = np.asarray(got, np.float64), np.asarray(want, np.float64)
    return float(np.linalg.norm(got - want) / np.linalg.norm(want))


@pytest.fixture(scope="module")
def ball():
    truth = load_scene(ball_dict())
    target = np.asarray(render(truth))
    return truth, target


# --- Recovery ------------------------------------------------------------------------------------


def test_recovers_material_and_light_through_raytrace(ball):
    truth, target = ball
    res = fit(truth, target, START, max_steps=60)
    # Noise-free float32 target rendered by the same code: the optimum is the truth, and the
    # residual floor is float32 rounding (~1e-7 per value), so every parameter comes back to
    # ~1e-5 relative; 1e-3 is 10x inside the 1% target and 100x above float32 noise.
    assert res.converged, res.message
    for path, want in TRUTH.items():
        assert rel_err(res.values[path], want) < 1e-3, (path, res.values[path])
    assert res.loss < 1e-10
    # history: start + one entry per step, never increasing for Levenberg-Marquardt (a rejected
    # trial keeps the last accepted point) up to the rounding of a float32 sum of 1728 squares
    # (relative 1e-6 allows ~8 ulp; the start is summed by the probe, the rest by the solver).
    assert len(res.history) == res.steps + 1 == len(res.value_history)
    assert np.all(np.diff(res.history) <= 1e-6 * res.history[:-1])
    assert np.allclose(res.value_history[0]["materials.ball.shininess"], 15.0, rtol=1e-6)
    for path in PARAMS:
        np.testing.assert_array_equal(res.value_history[-1][path], res.values[path])
    # the returned scene carries the values
    np.testing.assert_allclose(np.asarray(res.scene.get("lights[0].position")),
                               res.values["lights[0].position"])
    assert res.seconds >= res.compile_seconds > 0
    # throw=True: anything but convergence raises, with the result attached (same compiled step)
    from jaxgfx.fit import FitError

    with pytest.raises(FitError, match="max_steps=2") as info:
        fit(truth, target, START, max_steps=2, throw=True)
    assert info.value.result.stopped == "max_steps" and info.value.result.steps == 2


# --- Gradients -----------------------------------------------------------------------------------


def test_solver_jacobian_matches_central_differences_float64():
    with jax.enable_x64(True):
        scene = load_scene(ball_dict(16, values=START), dtype=jnp.float64)
        target = np.asarray(render(load_scene(ball_dict(16), dtype=jnp.float64)))
        problem, z0 = fit_problem(scene, target, PARAMS)
        assert z0.dtype == jnp.float64 and problem.size == 10
        residual = jax.jit(lambda z: problem.residual_z(z))
        J = np.asarray(jax.jit(jax.jacfwd(problem.residual_z))(z0))  # what Levenberg-Marquardt linearises
        h = 1e-5
        # Central differences: truncation h^2/6 |r'''| ~ 1e-11 for O(1) derivatives of smooth
        # shading, rounding eps/h ~ 1e-11; pixels whose n.wi crosses 0 within h would differ
        # (a kink), none does at these values. Tolerance 1e-7 is far above both errors and far
        # below the derivatives (max |J| ~ 1).
        fd = np.stack([(np.asarray(residual(z0.at[i].add(h))) - np.asarray(residual(z0.at[i].add(-h))))
                       / (2 * h) for i in range(problem.size)], axis=1)
        assert np.abs(J).max() > 0.1
        np.testing.assert_allclose(J, fd, atol=1e-7, rtol=0)
        # The scalar loss BFGS and Adam use: grad 0.5|r|^2 = J^T r.
        g = np.asarray(jax.jit(jax.grad(lambda z: 0.5 * jnp.sum(problem.residual_z(z) ** 2)))(z0))
        np.testing.assert_allclose(g, fd.T @ np.asarray(residual(z0)), rtol=1e-6, atol=1e-9)


# --- Robust losses and masks -----------------------------------------------------------------------


@pytest.mark.parametrize("loss", ["huber", "cauchy"])
def test_robust_residuals_sum_to_rho(loss):
    from jaxgfx.fit._problem import _robust

    c = 0.1
    r = np.concatenate([np.linspace(-1, 1, 41), [0.0, 1e-9, -0.1, 0.1, 0.3]])
    a = np.abs(r)
    if loss == "huber":  # Huber 1964
        rho = np.where(a <= c, 0.5 * r**2, c * (a - 0.5 * c))
    else:  # Cauchy / Lorentzian
        rho = 0.5 * c**2 * np.log1p((r / c) ** 2)
    with jax.enable_x64(True):
        rt = np.asarray(jax.jit(lambda x: _robust(x, loss, c))(jnp.asarray(r)))
        g = np.asarray(jax.jit(jax.vmap(jax.grad(lambda x: _robust(x, loss, c))))(jnp.asarray(r)))
    np.testing.assert_allclose(0.5 * rt**2, rho, rtol=1e-12, atol=1e-18)
    assert np.all(np.sign(rt) == np.sign(r))
    assert np.all(np.isfinite(g)) and abs(g[41] - 1.0) < 1e-12  # slope 1 at r = 0, no NaN


def test_mask_and_huber_ignore_a_corrupted_patch_gauss_newton_and_lm():
    truth = load_scene(ball_dict(16))
    target = np.asarray(render(truth)).copy()
    target[6:9, 6:9] = 1.0  # a 3x3 outlier patch (e.g. a specular glint that is not in the model)
    start = {"materials.ball.diffuse": [0.2, 0.5, 0.5]}
    want = TRUTH["materials.ball.diffuse"]
    ones = np.ones((16, 16))
    # Gauss-Newton for the two l2 fits (one compiled step for both), Levenberg-Marquardt for Huber.
    plain = fit(truth, target, start, mask=ones, solver="gauss_newton")
    mask = ones.copy()
    mask[6:9, 6:9] = 0
    masked = fit(truth, target, start, mask=mask, solver="gauss_newton")
    huber = fit(truth, target, start, loss="huber", loss_scale=0.02, mask=ones)
    # Masked: the rest of the image is noise-free, so the answer is exact to float32 noise.
    # (Gauss-Newton's convergence test may not pass at float32's noise floor, so check the error.)
    assert rel_err(masked.values["materials.ball.diffuse"], want) < 1e-4, masked
    assert masked.history[-1] < 1e-12
    # Plain least squares is pulled towards the bright patch (9 of ~150 sphere pixels);
    # Huber caps those residuals' influence at loss_scale and is several times closer.
    e_plain = rel_err(plain.values["materials.ball.diffuse"], want)
    e_huber = rel_err(huber.values["materials.ball.diffuse"], want)
    assert e_plain > 0.02 and e_huber < e_plain / 3, (e_plain, e_huber)


# --- NaN never passes silently -------------------------------------------------------------------


def test_nan_stops_the_fit_and_says_where(monkeypatch):
    import sys

    render_module = sys.modules["jaxgfx.render"]  # (jaxgfx.render is the function)
    base = render_module.render_fn("raytrace")

    def poisoned(scene, key):
        img = base(scene, key)
        kd = scene.materials["ball"].diffuse[0]
        # A renderer that breaks above kd = 0.45: sqrt of a negative number in one pixel.
        return img.at[3, 5, 0].add(jnp.sqrt(0.45 - kd) * 0)

    monkeypatch.setattr(render_module, "render_fn", lambda method: poisoned)
    size = 8  # a size no other test uses, so no compiled step of the real renderer is reused
    truth = load_scene(ball_dict(size))
    target = np.asarray(base(truth, jax.random.key(0)))
    # Every channel starts away from the truth: a channel at its true value would have a zero
    # first gradient, which the fit refuses before any step.
    with pytest.warns(RuntimeWarning, match="nonfinite"):
        res = fit(truth, target, {"materials.ball.diffuse": [0.3, 0.4, 0.3]}, solver="adam",
                  learning_rate=0.5, max_steps=10)
    assert res.stopped == "nonfinite"
    assert "row 3, column 5" in res.message, res.message
    assert np.all(np.isfinite(res.values["materials.ball.diffuse"]))
    assert res.values["materials.ball.diffuse"][0] <= 0.45


# --- Bad input -----------------------------------------------------------------------------------


def test_bad_input_raises_clear_value_errors(ball):
    truth, target = ball
    with pytest.raises(ValueError, match="no 'bal'"):
        fit(truth, target, ["materials.bal.diffuse"])
    with pytest.raises(ValueError, match="no field 'colour'"):
        fit(truth, target, ["lights[0].colour"])
    with pytest.raises(ValueError, match=r"out of range"):
        fit(truth, target, ["lights[3].position"])
    with pytest.raises(ValueError, match=r"target: expected shape \(H, W, 3\) = \(24, 24, 3\).*got \(32, 32, 3\)"):
        fit(truth, np.zeros((32, 32, 3), np.float32), PARAMS)
    with pytest.raises(ValueError, match="alpha"):
        fit(truth, np.zeros((24, 24, 4), np.float32), PARAMS)
    with pytest.raises(ValueError, match="sRGB"):
        fit(truth, np.zeros((24, 24, 3), np.uint8), PARAMS)
    with pytest.raises(ValueError, match="solver: expected one of lm"):
        fit(truth, target, PARAMS, solver="newton")
    with pytest.raises(ValueError, match="loss: expected one of"):
        fit(truth, target, PARAMS, loss="l1")
    with pytest.raises(ValueError, match="max_steps"):
        fit(truth, target, PARAMS, max_steps=0)
    with pytest.raises(ValueError, match="more than once"):
        fit(truth, target, PARAMS + PARAMS[:1])
    with pytest.raises(ValueError, match="bounds: 'camera.fov_y' not in params"):
        fit(truth, target, PARAMS, bounds={"camera.fov_y": (10, 60)})
    with pytest.raises(ValueError, match="outside its bounds"):
        fit(truth, target, PARAMS, bounds={"materials.ball.shininess": (60, 300)})
    with pytest.raises(ValueError, match=r"mask: expected shape"):
        fit(truth, target, PARAMS, mask=np.ones((24, 23)))
    with pytest.raises(ValueError, match="NaN or inf"):
        fit(truth, np.full((24, 24, 3), np.nan, np.float32), PARAMS)


def test_parameter_without_effect_is_refused_before_iterating():
    scene = load_scene(ball_dict(16))
    target = np.asarray(render(scene))
    # No object uses material "unused"; raytrace ignores the soft rasteriser's sigma.
    with pytest.raises(ValueError, match=r"materials\.unused\.diffuse\[0\].*render\.sigma.*exactly zero"):
        fit(scene, target, ["materials.ball.diffuse", "materials.unused.diffuse", "render.sigma"])
    # Minimisers check the gradient of their first step instead (no Jacobian is built).
    off = np.asarray(render(scene.with_value("materials.ball.diffuse", [0.5, 0.5, 0.5])))  # loss > 0
    with pytest.raises(ValueError, match=r"materials\.unused\.diffuse\[0\].*gradient is exactly zero"):
        fit(scene, off, ["materials.ball.diffuse", "materials.unused.diffuse"], solver="adam")


# --- sRGB and the CLI ----------------------------------------------------------------------------


def test_srgb_eotf_matches_iec_61966_2_1():
    # Breakpoint 0.04045 -> 0.04045/12.92 on the linear side; 0.5 -> ((0.5+0.055)/1.055)^2.4,
    # computed here by hand: ln(0.5260663507) = -0.6423, x 2.4 = -1.5415, exp = 0.2140411.
    x = np.array([0.0, 0.04045, 0.5, 1.0])
    np.testing.assert_allclose(srgb_to_linear(x), [0.0, 0.04045 / 12.92, 0.2140411, 1.0], rtol=1e-6)
    np.testing.assert_allclose(srgb_to_linear(np.array([255], np.uint8)), [1.0])
    y = np.linspace(0, 1, 101)
    np.testing.assert_allclose(srgb_to_linear(linear_to_srgb(y)), y, atol=1e-12)


def test_cli_prints_one_json_object_and_writes_the_scene(ball, tmp_path, capsys):
    from jaxgfx.cli import main

    truth, target = ball
    scene_file = tmp_path / "ball.json"
    scene_file.write_text(json.dumps(ball_dict(values=START)))
    np.save(tmp_path / "target.npy", target)
    out = tmp_path / "fitted.toml"
    argv = ["fit", str(scene_file), str(tmp_path / "target.npy"), "--max-steps", "60", "--no-progress",
            "-o", str(out)]
    for p in PARAMS:
        argv += ["--param", p]
    assert main(argv) == 0
    captured = capsys.readouterr()
    values = json.loads(captured.out)  # stdout is exactly one JSON object
    assert list(values) == PARAMS
    assert "converged" in captured.err
    fitted = load_scene(out)
    for path, want in TRUTH.items():
        assert rel_err(values[path], want) < 1e-3
        np.testing.assert_allclose(np.asarray(fitted.get(path)), values[path], rtol=1e-6)
    # bad input: exit status 2 and a message naming the argument
    assert main(["fit", str(scene_file), str(tmp_path / "target.npy"), "--param", "materials.nope.diffuse",
                 "--no-progress"]) == 2
    assert "materials.nope.diffuse" in capsys.readouterr().err


def test_png_target_is_decoded_with_the_srgb_eotf(tmp_path):
    from skimage import io

    from jaxgfx.fit.cli import read_target

    rgba = np.zeros((4, 5, 4), np.uint8)
    rgba[..., 0] = 128
    rgba[..., 3] = 255
    io.imsave(tmp_path / "t.png", rgba, check_contrast=False)
    img = read_target(str(tmp_path / "t.png"))
    assert img.shape == (4, 5, 3)  # alpha dropped
    np.testing.assert_allclose(img[..., 0], ((128 / 255 + 0.055) / 1.055) ** 2.4)
    with pytest.raises(ValueError, match=r"TARGET: .*supported: \.png, \.jpg, \.jpeg, \.exr, \.npy"):
        read_target(str(tmp_path / "t.tiff"))


# --- Pose from a silhouette (soft), albedo through the path tracer ---------------------------------


def test_rotation_matrix_is_rodrigues_with_finite_gradient_at_identity():
    from jaxgfx.fit import posed_vertices, rotation_matrix

    def rodrigues(w):  # float64 numpy reference: exp of the skew matrix by its series
        K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        out, term = np.eye(3), np.eye(3)
        for k in range(1, 30):
            term = term @ K / k
            out = out + term
        return out

    with jax.enable_x64(True):
        rotation = jax.jit(rotation_matrix)  # one compile instead of one per operation
        for w in ([0.3, -0.4, 0.2], [1e-5, 2e-5, -1e-5], [0.0, 0.0, 0.0], [2.0, 0.5, -1.0]):
            np.testing.assert_allclose(np.asarray(rotation(jnp.asarray(w))), rodrigues(np.array(w)),
                                       atol=1e-12)
        J = np.asarray(jax.jit(jax.jacfwd(rotation_matrix))(jnp.zeros(3)))
        # d R / d w_k at 0 is the generator [e_k]x (so d R[2,1] / d w_0 = 1).
        assert np.all(np.isfinite(J)) and abs(J[2, 1, 0] - 1) < 1e-12 and abs(J[1, 2, 0] + 1) < 1e-12
        v = jnp.asarray(np.random.default_rng(0).normal(size=(5, 3)))
        pose = jnp.asarray([0.3, -0.4, 0.2, 0.1, -0.05, 0.1])
        moved = np.asarray(jax.jit(posed_vertices)(v, pose))
        # rigid: centroid moves by the translation, pairwise distances are kept
        np.testing.assert_allclose(moved.mean(0), np.asarray(v).mean(0) + [0.1, -0.05, 0.1], atol=1e-12)
        d0 = np.linalg.norm(np.asarray(v)[:, None] - np.asarray(v)[None], axis=-1)
        np.testing.assert_allclose(np.linalg.norm(moved[:, None] - moved[None], axis=-1), d0, atol=1e-12)


def test_direction_map_is_smooth_at_its_start_even_at_a_pole():
    from jaxgfx.fit._params import _Param

    p = _Param("lights[0].direction", (3,), "direction")
    value = jax.jit(p.to_value)
    jac = jax.jit(jax.jacfwd(p.to_value))
    for d0 in ([0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [0.3, -0.4, -1.0]):
        d0 = jnp.asarray(d0) / jnp.linalg.norm(jnp.asarray(d0))
        np.testing.assert_allclose(np.asarray(value(jnp.zeros(2), d0)), np.asarray(d0), atol=1e-7)
        J = np.asarray(jac(jnp.zeros(2), d0))
        # at z = 0 the two columns are the orthonormal tangents: unit, orthogonal, normal to d0
        np.testing.assert_allclose(J.T @ J, np.eye(2), atol=1e-6)
        np.testing.assert_allclose(np.asarray(d0) @ J, [0, 0], atol=1e-6)
        v = np.asarray(value(jnp.asarray([3.0, -2.0]), d0))
        assert abs(np.linalg.norm(v) - 1) < 1e-6


def box_dict(size=16):
    from jaxgfx.geometry.mesh import cube

    v, f = cube()
    v = v * np.array([0.6, 0.35, 0.2])  # a box without rotational symmetries of small angle
    return {"render": {"method": "soft", "width": size, "height": size, "sigma": 1e-3},
            "camera": {"position": [0, 0, 3.0], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y": 40.0},
            "materials": {"white": {"emission": [1, 1, 1], "diffuse": [0, 0, 0]}},
            "objects": [{"type": "mesh", "vertices": v.tolist(), "faces": f.tolist(), "material": "white"}]}


def test_mesh_pose_from_a_soft_silhouette():
    from jaxgfx.fit import posed_vertices, silhouette

    base = load_scene(box_dict())
    truth_pose = np.array([0.25, -0.3, 0.15, 0.08, -0.05, 0.1])
    truth = base.with_value("objects[0].vertices",
                            posed_vertices(base.objects[0].vertices, jnp.asarray(truth_pose, jnp.float32)))
    target = np.asarray(silhouette(truth))
    # Levenberg-Marquardt (the default) builds its Jacobian in forward mode: the fit renders the
    # silhouette with soft's forward-mode sums (its default custom VJP has no JVP).
    res = fit(base, target, ["objects[0].pose"], output="silhouette", max_steps=100)
    # Noise-free coverage target: the truth is the optimum; the float32 floor on this smooth
    # (sigma = 1e-3, ~1 px wide edges) objective is ~1e-6 in the pose (LM measured 2e-7, BFGS
    # 2e-6). 1e-3 rad / units is 1/250 of the displacement recovered.
    assert res.converged, res.message
    np.testing.assert_allclose(res.values["objects[0].pose"], truth_pose, atol=1e-3)
    with pytest.raises(ValueError, match="objects\\[0\\] is a Sphere"):
        fit(load_scene(ball_dict(16)), np.zeros((16, 16, 3), np.float32), ["objects[0].pose"])


def test_albedo_through_the_path_tracer_with_a_fixed_key():
    d = {"render": {"method": "pathtrace", "width": 12, "height": 12, "spp": 4, "max_depth": 2,
                    "estimator": "nee"},  # next-event estimation alone: a smaller program than MIS
         "camera": {"position": [0, 0, 3.2], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y": 45.0},
         "materials": {"ball": {"diffuse": [0.7, 0.45, 0.25]}, "lamp": {"emission": [40, 40, 40]}},
         "objects": [{"type": "sphere", "center": [0, 0, 0], "radius": 1.0, "material": "ball"},
                     {"type": "sphere", "center": [1.5, 1.5, 1.5], "radius": 0.3, "material": "lamp"}]}
    scene = load_scene(d)
    key = jax.random.key(7)
    target = np.asarray(render(scene, key=key))
    start = {"materials.ball.diffuse": [0.3, 0.3, 0.3]}
    # Common random numbers: with the target's own key the objective's minimum is the truth
    # exactly (max_depth 2 = direct light: the image is linear in the albedo), so the solver lands
    # on it to float32 rounding. Levenberg-Marquardt (the default): the path tracer's bounded-depth
    # render differentiates in forward mode too (its Jacobian, one column per number fitted).
    res = fit(scene, target, start, key=key, max_steps=40)
    assert res.converged, res
    assert rel_err(res.values["materials.ball.diffuse"], [0.7, 0.45, 0.25]) < 1e-4
    # The same key every step: re-running gives the same answer bit for bit.
    again = fit(scene, target, start, key=key, max_steps=40)
    np.testing.assert_array_equal(again.values["materials.ball.diffuse"], res.values["materials.ball.diffuse"])


# --- What the step programs read instead of tracing ----------------------------------------------

def test_written_down_residual_shape_is_the_traced_one(ball):
    from jaxgfx.fit import _solvers

    truth, target = ball
    mask = np.ones(target.shape[:2])
    for kw in ({}, {"mask": mask}, {"loss": "huber"}):
        problem, z0 = fit_problem(truth, target, PARAMS, **kw)
        for fn in (_solvers._least_squares_fn, _solvers._scalar_fn):
            assert _solvers._output_struct(fn, problem, z0) == jax.eval_shape(fn, z0, problem)


def test_affine_model_has_the_residual_and_jacobian_exactly():
    # The step of a linearised fit differentiates r + J (u - u0) at u0: its value and its forward
    # Jacobian must be r and J bit for bit (products with basis vectors add exact zeros), or the
    # iterates would drift from those of the residual itself. Random values, no render.
    from jaxgfx.fit import _solvers

    rng = np.random.default_rng(0)
    r = jnp.asarray(rng.normal(size=40), jnp.float32)
    J = jnp.asarray(rng.normal(size=(40, 6)) * np.exp2(rng.integers(-20, 20, size=(40, 6))), jnp.float32)
    u0 = jnp.asarray(rng.normal(size=6), jnp.float32)
    lin = _solvers._Linearised(r, J, u0, "raytrace")
    value, _ = _solvers._affine_fn(u0, lin)
    jac = jax.jacfwd(lambda u: _solvers._affine_fn(u, lin)[0])(u0)
    np.testing.assert_array_equal(np.asarray(value), np.asarray(r))
    np.testing.assert_array_equal(np.asarray(jac), np.asarray(J))
