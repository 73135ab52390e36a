"""Path tracer: unbiased on scenes with exact answers, judged statistically over keys.

How the tests judge Monte Carlo output: for K independent keys the image mean m_k (a mean over
all pixels and samples) is computed; their average M has standard error SE = std(m_k) / sqrt(K)
from the observed spread. A correct estimator has M - L_exact ~ t(K-1) * SE, and for K = 8,
P(|t_7| > 5) = 0.0016, so ``|M - L_exact| <= 5 SE`` fails a correct renderer about once in 600
runs; a bias of a few SE fails it reliably. Zero-variance cases (cosine sampling of a diffuse
furnace: every path returns exactly rho * Le) get a float32 rounding floor of 2e-6 relative per
operation times the path length instead, stated where used.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgfx.pathtrace import plan, render_pathtrace, render_progressive
from jaxgfx.scene import load_scene

ESTIMATORS = ("uniform", "cosine", "brdf", "nee", "mis")
KEYS = 8


def _scene(objects, materials, *, est="mis", depth=-1, spp=4, size=16, env=(0, 0, 0), lights=(),
           camera=None, sampler="independent"):
    return load_scene({
        "render": {"method": "pathtrace", "width": size, "height": size, "spp": spp,
                   "max_depth": depth, "estimator": est, "sampler": sampler},
        "camera": camera or {"position": [0, 0, 0], "target": [0, 0, -1], "up": [0, 1, 0], "fov_y": 60},
        "materials": materials, "objects": objects, "lights": list(lights),
        "environment": {"radiance": list(env)},
    })


_render = jax.jit(render_pathtrace)


def _key_means(scene, keys=KEYS):
    """Image means (float64) for ``keys`` independent keys."""
    return np.array([float(np.mean(np.asarray(_render(scene, jax.random.key(100 + k)), np.float64)))
                     for k in range(keys)])


def _check_unbiased(means, exact, *, floor_rel=1e-5, what=""):
    m = means.mean()
    se = means.std(ddof=1) / np.sqrt(len(means))
    tol = 5 * se + floor_rel * abs(exact)
    assert abs(m - exact) <= tol, f"{what}: mean {m:.6g} vs exact {exact:.6g} (SE {se:.3g}, tol {tol:.3g})"
    return m, se


# ----------------------------------------------------------------------------------------------
# Exact scenes


@pytest.mark.parametrize("est,rho", [("uniform", 0.6), ("cosine", 0.99), ("nee", 0.99), ("mis", 0.99)])
def test_closed_emissive_sphere_stiff(est, rho):
    """Camera inside a closed diffuse sphere of albedo rho that emits Le everywhere: the
    radiance is the same at every point and direction, L = Le + rho L, so L = Le / (1 - rho)
    (100 Le for rho = 0.99: paths average 100 bounces, and Russian roulette must not bias them).

    Uniform hemisphere sampling weighs a bounce by w = 2 rho cos(theta) with E[w^2] = 4 rho^2 / 3,
    which exceeds 1 for rho > 0.87: over paths of ~100 bounces its variance is unbounded, so the
    sample spread cannot judge it; it is checked at rho = 0.6 (E[w^2] = 0.48). "brdf" samples a
    Lambertian exactly as "cosine" does (same program), so it is not repeated."""
    le = 0.5
    sc = _scene([{"type": "sphere", "center": [0, 0, 0], "radius": 1.0, "material": "wall"}],
                {"wall": {"diffuse": [rho] * 3, "emission": [le] * 3}}, est=est, depth=-1, spp=4)
    means = _key_means(sc)
    # Path lengths are random, so the spread is never zero here; the floor only covers float32
    # accumulation over ~100 bounces (100 * 2^-24 relative).
    _check_unbiased(means, le / (1 - rho), floor_rel=1e-5, what=f"closed sphere, {est}")


@pytest.mark.parametrize("est", ("cosine", "nee", "mis"))
def test_closed_sphere_depth_counting(est):
    """max_depth = D counts segments as Mitsuba 3 does: the camera sees emitters on segments
    1..D, i.e. L_D = Le (1 + rho + ... + rho^(D-1)). Cosine sampling makes every path exactly
    that (zero variance); NEE/MIS reach the same mean through light samples."""
    rho, le, depth = 0.5, 1.0, 4
    sc = _scene([{"type": "sphere", "center": [0, 0, 0], "radius": 1.0, "material": "wall"}],
                {"wall": {"diffuse": [rho] * 3, "emission": [le] * 3}}, est=est, depth=depth, spp=4)
    exact = le * (1 - rho**depth) / (1 - rho)  # = 1.875
    means = _key_means(sc, keys=4 if est == "cosine" else KEYS)
    _check_unbiased(means, exact, floor_rel=1e-5, what=f"depth {depth}, {est}")
    if est == "cosine":
        assert means.std() < 1e-5 * exact  # deterministic: every path's value is exact


@pytest.mark.parametrize("est", ESTIMATORS)
def test_energy_conserving_scene_in_uniform_environment(est):
    """With albedo 1 everywhere (Lambertian rho = 1; 50 % mirror + 50 % white Lambertian; a
    clear glass sphere, whose Fresnel split conserves energy) and environment radiance Le, the
    constant L = Le solves the rendering equation for any geometry, so every pixel is Le."""
    le = 0.7
    objs = [
        {"type": "sphere", "center": [-0.6, -0.5, -3.0], "radius": 0.5, "material": "white"},
        {"type": "sphere", "center": [0.6, -0.5, -3.0], "radius": 0.5, "material": "glass"},
        {"type": "plane", "point": [0, -1, 0], "normal": [0, 1, 0], "size": 3.0, "material": "half_mirror"},
    ]
    mats = {"white": {"diffuse": [1, 1, 1]},
            "half_mirror": {"diffuse": [0.5, 0.5, 0.5], "mirror": [0.5, 0.5, 0.5]},
            "glass": {"diffuse": [0, 0, 0], "transmission": [1, 1, 1], "ior": 1.5}}
    cam = {"position": [0, 0.3, 0], "target": [0, -0.5, -3], "up": [0, 1, 0], "fov_y": 50}
    sc = _scene(objs, mats, est=est, depth=-1, spp=4, env=(le, le, le), camera=cam)
    means = _key_means(sc)
    _check_unbiased(means, le, floor_rel=1e-5, what=f"albedo-1 scene, {est}")


def test_convex_sphere_in_furnace():
    """A convex diffuse sphere filling the view in a uniform environment: L = rho Le exactly
    (the reflected ray always escapes). Uniform sampling has variance; cosine none."""
    rho, le = 0.6, 2.0
    cam = {"position": [0, 0, 3], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y": 10}
    for est in ("uniform", "cosine"):
        sc = _scene([{"type": "sphere", "center": [0, 0, 0], "radius": 1.0, "material": "m"}],
                    {"m": {"diffuse": [rho] * 3}}, est=est, depth=8, spp=4, env=(le,) * 3, camera=cam)
        means = _key_means(sc, keys=KEYS if est == "uniform" else 2)
        _check_unbiased(means, rho * le, floor_rel=1e-5, what=f"furnace, {est}")


def test_point_and_directional_lights_by_next_event_estimation():
    """Delta lights, which no ray can hit, reach every estimator through NEE.

    Point light of intensity I at the centre of a closed diffuse sphere of radius r: every wall
    point gets irradiance I / r^2 at normal incidence, so after one bounce L1 = rho/pi I/r^2, and
    with all bounces L = L1 / (1 - rho). A directional light of irradiance E on a floor that
    fills the view gives L = rho/pi E cos(theta) (only the floor, black sky, max_depth 2)."""
    rho, intensity, r = 0.5, 3.0, 2.0
    for est, depth in (("cosine", 2), ("mis", -1)):
        sc = _scene([{"type": "sphere", "center": [0, 0, 0], "radius": r, "material": "wall"}],
                    {"wall": {"diffuse": [rho] * 3}}, est=est, depth=depth, spp=4,
                    lights=[{"type": "point", "position": [0, 0, 0], "color": [intensity] * 3}],
                    camera={"position": [0, 0, 0.5], "target": [0, 0, -1], "up": [0, 1, 0], "fov_y": 60})
        l1 = rho / np.pi * intensity / r**2
        exact = l1 if depth == 2 else l1 / (1 - rho)
        means = _key_means(sc, keys=2 if depth == 2 else KEYS)
        # depth 2 with NEE to a point light is deterministic per pixel: float32 rounding only.
        _check_unbiased(means, exact, floor_rel=1e-5, what=f"point light, {est}, depth {depth}")

    e, tilt = 2.0, np.deg2rad(30)
    d = [0.0, -np.cos(tilt), -np.sin(tilt)]
    sc = _scene([{"type": "plane", "point": [0, 0, 0], "normal": [0, 1, 0], "material": "floor"}],
                {"floor": {"diffuse": [rho] * 3}}, est="mis", depth=2, spp=1,
                lights=[{"type": "directional", "direction": d, "color": [e] * 3}],
                camera={"position": [0, 1, 0], "target": [0, 0, 0], "up": [0, 0, -1], "fov_y": 60})
    img = np.asarray(_render(sc, jax.random.key(0)), np.float64)
    assert np.allclose(img, rho / np.pi * e * np.cos(tilt), rtol=1e-5)


# ----------------------------------------------------------------------------------------------
# Samplers


def test_samplers_unbiased_and_lower_variance():
    """Stratified and Owen-scrambled Sobol samples keep the furnace estimate unbiased (a convex
    sphere of albedo rho filling the view in a uniform environment: L = rho Le) and, on this
    smooth integrand (uniform hemisphere sampling: each path is 2 rho Le cos(theta)), reduce
    the spread of the image means compared with independent samples. With 16 samples per pixel
    stratification of the one 2D bounce is worth far more than the 1.5x margin asserted (the
    spreads themselves are estimated from 8 keys, ~25 % uncertain)."""
    rho, le = 0.6, 2.0
    cam = {"position": [0, 0, 3], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y": 10}
    spreads = {}
    for smp in ("independent", "stratified", "sobol"):
        sc = _scene([{"type": "sphere", "center": [0, 0, 0], "radius": 1.0, "material": "m"}],
                    {"m": {"diffuse": [rho] * 3}}, est="uniform", depth=2, spp=16, size=8,
                    env=(le,) * 3, camera=cam, sampler=smp)
        means = _key_means(sc)
        _check_unbiased(means, rho * le, what=f"{smp} sampler")
        spreads[smp] = means.std(ddof=1)
    assert spreads["stratified"] * 1.5 <= spreads["independent"], spreads
    assert spreads["sobol"] * 1.5 <= spreads["independent"], spreads


# ----------------------------------------------------------------------------------------------
# Any-time rendering, keys, sharding, gradients


def _small_bench_scene(**render):
    over = {"render": {"width": 16, "height": 16, "spp": 8, **render}}
    return load_scene("sphere-on-floor", overrides=over)


def test_progressive_matches_full_render_and_stops_early():
    sc = _small_bench_scene(spp=8, max_depth=3)
    key = jax.random.key(7)
    p = plan(sc, chunk=2)
    full = np.asarray(render_pathtrace(sc, key, chunk=2))
    seen = []
    img, stats = render_progressive(sc, key=key, progress=False, batch_spp=p.chunk, chunk=2,
                                    callback=lambda im, st: seen.append(st["spp_done"]))
    for k in ("compile_s", "render_s", "spp_done", "rel_stderr", "interrupted"):
        assert k in stats
    assert stats["spp_done"] == 8 and not stats["interrupted"]
    assert np.isfinite(stats["rel_stderr"]) and stats["rel_stderr"] > 0
    assert seen == list(range(p.chunk, 9, p.chunk))
    # Same per-sample keys, same order of additions: the same image (bit for bit in practice;
    # asserted to 1 float32 ulp per addition to allow a different fusion of the final divide).
    np.testing.assert_allclose(np.asarray(img), full, rtol=1e-6, atol=1e-7)

    # Ctrl-C after the first batch keeps the mean of the finished batches: that is the render
    # of the first batch's samples alone (same per-sample keys).
    def stop(im, st):
        raise KeyboardInterrupt

    img2, st2 = render_progressive(sc, key=key, progress=False, batch_spp=p.chunk, chunk=2,
                                   callback=stop)
    assert st2["interrupted"] and st2["spp_done"] == p.chunk
    first = np.asarray(render_pathtrace(sc.replace_render(spp=p.chunk), key, chunk=2))
    np.testing.assert_allclose(np.asarray(img2), first, rtol=1e-6, atol=1e-7)


def test_same_key_same_image_and_keys_differ():
    sc = _small_bench_scene(spp=2, max_depth=3)
    a = np.asarray(_render(sc, jax.random.key(3)))
    b = np.asarray(_render(sc, jax.random.key(3)))
    c = np.asarray(_render(sc, jax.random.key(4)))
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    assert a.dtype == np.float32 and a.shape == (16, 16, 3) and np.all(np.isfinite(a))


def test_bad_settings_raise_before_tracing():
    sc = _small_bench_scene()
    with pytest.raises(ValueError, match="render.estimator"):
        render_pathtrace(sc.replace_render(estimator="magic"), jax.random.key(0))
    with pytest.raises(ValueError, match="render.sampler"):
        render_pathtrace(sc.replace_render(sampler="halton"), jax.random.key(0))
    with pytest.raises(ValueError, match="batch_spp"):
        render_progressive(sc, key=jax.random.key(0), progress=False, batch_spp=0)


def test_gradient_matches_finite_differences():
    """With a fixed key and bounded depth the estimate is a smooth function of the albedo
    (diffuse-only scene: the sampled directions do not depend on it), so reverse-mode AD must
    match central differences. float64; h = 1e-4 makes the FD truncation error ~h^2 ~ 1e-8."""
    with jax.enable_x64(True):
        sc = load_scene("sphere-on-floor", dtype=jnp.float64,
                        overrides={"render": {"width": 8, "height": 8, "spp": 2, "max_depth": 3}})
        key = jax.random.key(1)

        def loss(a):
            img = render_pathtrace(sc.with_value("materials.diffuse.diffuse", a), key)
            return jnp.mean(img)

        a0 = jnp.asarray([0.5, 0.4, 0.3])
        g = jax.grad(loss)(a0)
        h = 1e-4
        fd = [(loss(a0.at[i].add(h)) - loss(a0.at[i].add(-h))) / (2 * h) for i in range(3)]
        np.testing.assert_allclose(np.asarray(g), np.asarray(fd), rtol=1e-6, atol=1e-9)
        assert np.all(np.asarray(g) > 0)  # brighter walls, brighter image


def test_sharded_render_equals_single_device():
    """Two host CPU devices (XLA_FLAGS) in a subprocess: sharding the sample chunks gives the
    single-device image."""
    code = textwrap.dedent("""
        import jax, numpy as np
        from jaxgfx.scene import load_scene
        from jaxgfx.pathtrace import render_pathtrace, render_pathtrace_sharded, plan
        assert len(jax.devices()) == 2, jax.devices()
        sc = load_scene("sphere-on-floor", overrides={"render": {"width": 16, "height": 16,
                        "spp": 6, "max_depth": 3}})
        key = jax.random.key(5)
        a = np.asarray(jax.jit(render_pathtrace, static_argnames="chunk")(sc, key, chunk=2))
        b = np.asarray(render_pathtrace_sharded(sc, key, chunk=2))
        print("chunks", plan(sc, chunk=2).n_chunks, "maxdiff", float(np.abs(a - b).max()))
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
    """)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
