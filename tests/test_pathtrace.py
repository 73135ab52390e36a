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

from jaxgfx.pathtrace import render_pathtrace, render_progressive
from jaxgfx.scene import load_scene

# Compiling is most of this module's time: its programs are compiled unoptimised
# (tests/conftest.py, unoptimised_programs), but for the stiff sphere, whose paths of ~100
# bounces make running the program the larger part (optimised_programs).
pytestmark = pytest.mark.usefixtures("unoptimised_programs")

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


@pytest.mark.usefixtures("optimised_programs")
@pytest.mark.parametrize("est,rho", [("cosine", 0.99), ("nee", 0.99), ("mis", 0.99)])
def test_closed_emissive_sphere_stiff(est, rho):
    """Camera inside a closed diffuse sphere of albedo rho that emits Le everywhere: the
    radiance is the same at every point and direction, L = Le + rho L, so L = Le / (1 - rho)
    (100 Le for rho = 0.99: paths average 100 bounces, and Russian roulette must not bias them).

    Uniform hemisphere sampling weighs a bounce by w = 2 rho cos(theta) with E[w^2] = 4 rho^2 / 3,
    which exceeds 1 for rho > 0.87: over paths of ~100 bounces its variance is unbounded, so the
    sample spread cannot judge it; its unbounded paths (with Russian roulette) are checked in
    the albedo-1 scene below. "brdf" samples a Lambertian exactly as "cosine" does (same
    program), so it is not repeated."""
    le = 0.5
    sc = _scene([{"type": "sphere", "center": [0, 0, 0], "radius": 1.0, "material": "wall"}],
                {"wall": {"diffuse": [rho] * 3, "emission": [le] * 3}}, est=est, depth=-1, spp=4)
    means = _key_means(sc)
    # Path lengths are random, so the spread is never zero here; the floor only covers float32
    # accumulation over ~100 bounces (100 * 2^-24 relative).
    _check_unbiased(means, le / (1 - rho), floor_rel=1e-5, what=f"closed sphere, {est}")


@pytest.mark.parametrize("est", ("cosine", "mis"))
def test_closed_sphere_depth_counting(est):
    """max_depth = D counts segments as Mitsuba 3 does: the camera sees emitters on segments
    1..D, i.e. L_D = Le (1 + rho + ... + rho^(D-1)). Cosine sampling makes every path exactly
    that (zero variance); MIS reaches the same mean through light samples and BRDF hits
    ("nee" is the same code with other weights and is covered by the stiff case)."""
    rho, le, depth = 0.5, 1.0, 4
    sc = _scene([{"type": "sphere", "center": [0, 0, 0], "radius": 1.0, "material": "wall"}],
                {"wall": {"diffuse": [rho] * 3, "emission": [le] * 3}}, est=est, depth=depth, spp=4)
    exact = le * (1 - rho**depth) / (1 - rho)  # = 1.875
    means = _key_means(sc, keys=4 if est == "cosine" else KEYS)
    _check_unbiased(means, exact, floor_rel=1e-5, what=f"depth {depth}, {est}")
    if est == "cosine":
        assert means.std() < 1e-5 * exact  # deterministic: every path's value is exact


@pytest.mark.parametrize("est", ("uniform", "mis"))
def test_energy_conserving_scene_in_uniform_environment(est):
    """With albedo 1 everywhere (Lambertian rho = 1; 50 % mirror + 50 % white Lambertian; a
    clear glass sphere, whose Fresnel split conserves energy) and environment radiance Le, the
    constant L = Le solves the rendering equation for any geometry, so every pixel is Le.

    Only "uniform" and "mis" differ here: with no emitters and no delta lights there is nothing
    to sample by NEE, and without a Phong lobe "cosine", "brdf", "nee" and "mis" sample alike."""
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


def test_point_and_directional_lights_by_next_event_estimation():
    """Delta lights, which no ray can hit, reach every estimator through NEE (here "cosine",
    which samples no area light). Both cases are deterministic per pixel at max_depth 2
    (direct light only), so they are checked to float32 rounding; multiple bounces under NEE
    are covered by the closed emissive sphere.

    Point light of intensity I at the centre of a closed diffuse sphere of radius r: every wall
    point gets irradiance I / r^2 at normal incidence, so L = rho/pi I/r^2. A directional light
    of irradiance E at 30 degrees from the normal of a floor that fills the view:
    L = rho/pi E cos(30 deg)."""
    rho, intensity, r = 0.5, 3.0, 2.0
    sc = _scene([{"type": "sphere", "center": [0, 0, 0], "radius": r, "material": "wall"}],
                {"wall": {"diffuse": [rho] * 3}}, est="cosine", depth=2, spp=1,
                lights=[{"type": "point", "position": [0, 0, 0], "color": [intensity] * 3}],
                camera={"position": [0, 0, 0.5], "target": [0, 0, -1], "up": [0, 1, 0], "fov_y": 60})
    img = np.asarray(_render(sc, jax.random.key(0)), np.float64)
    np.testing.assert_allclose(img, rho / np.pi * intensity / r**2, rtol=1e-5)

    e, tilt = 2.0, np.deg2rad(30)
    d = [0.0, -np.cos(tilt), -np.sin(tilt)]
    sc = _scene([{"type": "plane", "point": [0, 0, 0], "normal": [0, 1, 0], "material": "floor"}],
                {"floor": {"diffuse": [rho] * 3}}, est="cosine", depth=2, spp=1,
                lights=[{"type": "directional", "direction": d, "color": [e] * 3}],
                camera={"position": [0, 1, 0], "target": [0, 0, 0], "up": [0, 0, -1], "fov_y": 60})
    img = np.asarray(_render(sc, jax.random.key(0)), np.float64)
    np.testing.assert_allclose(img, rho / np.pi * e * np.cos(tilt), rtol=1e-5)


# ----------------------------------------------------------------------------------------------
# Samplers


@pytest.mark.parametrize("sampler", ("stratified", "sobol"))
def test_samplers_unbiased_and_lower_variance(sampler):
    """A convex sphere of albedo rho filling the view in a uniform environment Le: L = rho Le,
    and with uniform hemisphere sampling every sample is X = 2 rho Le cos(theta), cos(theta)
    uniform on [0, 1], whatever the pixel. So with independent samples the image mean of
    P pixels x S samples has standard deviation 2 rho Le / sqrt(12 P S) exactly. Stratified and
    Owen-scrambled Sobol samples must stay unbiased and, on this smooth 1D integrand, beat that
    spread clearly (asserted: by 2x; the observed spread of 8 keys is ~25 % uncertain)."""
    rho, le, size, spp = 0.6, 2.0, 8, 16
    cam = {"position": [0, 0, 3], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y": 10}
    sc = _scene([{"type": "sphere", "center": [0, 0, 0], "radius": 1.0, "material": "m"}],
                {"m": {"diffuse": [rho] * 3}}, est="uniform", depth=2, spp=spp, size=size,
                env=(le,) * 3, camera=cam, sampler=sampler)
    means = _key_means(sc)
    _check_unbiased(means, rho * le, what=f"{sampler} sampler")
    independent = 2 * rho * le / np.sqrt(12 * size * size * spp)
    assert means.std(ddof=1) * 2 <= independent, (means.std(ddof=1), independent)


# ----------------------------------------------------------------------------------------------
# Any-time rendering, keys, sharding, gradients


def _small_bench_scene(**render):
    over = {"render": {"width": 16, "height": 16, "spp": 8, "max_depth": 3, **render}}
    return load_scene("sphere-on-floor", overrides=over)


_render_chunk2 = jax.jit(lambda sc, key: render_pathtrace(sc, key, chunk=2))


def test_progressive_matches_full_render_and_stops_early():
    sc = _small_bench_scene()
    key = jax.random.key(7)
    full = np.asarray(_render_chunk2(sc, key))
    seen = []
    img, stats = render_progressive(sc, key=key, progress=False, batch_spp=2, chunk=2,
                                    callback=lambda im, st: seen.append((st["spp_done"], im)))
    for k in ("compile_s", "render_s", "spp_done", "rel_stderr", "interrupted"):
        assert k in stats
    assert stats["spp_done"] == 8 and not stats["interrupted"] and stats["batch_spp"] == 2
    assert np.isfinite(stats["rel_stderr"]) and stats["rel_stderr"] > 0
    assert stats["rel_stderr_text"] == f"{stats['rel_stderr']:.3g}" and stats["batches"] == 4
    assert [n for n, _ in seen] == [2, 4, 6, 8]
    # Same per-sample keys and the same order of additions: the same image up to rounding.
    # The two programs run the same per-sample code, fused differently; and the batch program
    # has the scene's small arrays compiled in as constants, which XLA's rewrites of
    # arithmetic on known constants round differently from the full render of a traced scene.
    # Measured: the largest difference is 2.4e-7 with and without the constants, but with
    # them it falls on a pixel of 0.45 (5.3e-7 relative), beyond an rtol of 2e-7.
    np.testing.assert_allclose(np.asarray(img), full, rtol=1e-6, atol=1e-7)

    # Ctrl-C after the first batch keeps the mean of the finished batches: the image the
    # uninterrupted run showed after its first batch. The compiled batch program is reused.
    def stop(im, st):
        raise KeyboardInterrupt

    img2, st2 = render_progressive(sc, key=key, progress=False, batch_spp=2, chunk=2, callback=stop)
    assert st2["interrupted"] and st2["spp_done"] == 2 and st2["compile_s"] == 0.0
    np.testing.assert_array_equal(np.asarray(img2), seen[0][1].astype(np.float32))

    # And the key decides the image: same key, same image; another key, another image.
    again = np.asarray(_render_chunk2(sc, key))
    other = np.asarray(_render_chunk2(sc, jax.random.key(8)))
    assert np.array_equal(full, again) and not np.array_equal(full, other)
    assert full.dtype == np.float32 and full.shape == (16, 16, 3) and np.all(np.isfinite(full))


def test_progress_with_one_batch_shows_no_nan(capsys):
    """With a single batch there is no spread of batch means to estimate the error from: the
    bar and the stats say so instead of showing NaN. (spp 2 in one chunk of 2: the same
    compiled batch program as above, which the independent sampler shares across spp.)"""
    sc = _small_bench_scene(spp=2)
    img, stats = render_progressive(sc, key=jax.random.key(7), progress=True, batch_spp=2, chunk=2)
    err = capsys.readouterr().err
    assert stats["batches"] == 1 and stats["spp_done"] == 2
    assert np.isnan(stats["rel_stderr"]) and stats["rel_stderr"] is not None
    assert stats["rel_stderr_text"] == "n/a (one batch)"
    assert "rel_err=n/a (one batch)" in err and "nan" not in err.lower(), err
    assert np.all(np.isfinite(np.asarray(img)))


def test_bad_settings_raise_before_tracing():
    sc = _small_bench_scene()
    with pytest.raises(ValueError, match="render.estimator"):
        render_pathtrace(sc.replace_render(estimator="magic"), jax.random.key(0))
    with pytest.raises(ValueError, match="render.sampler"):
        render_pathtrace(sc.replace_render(sampler="halton"), jax.random.key(0))
    with pytest.raises(ValueError, match="chunk"):
        render_pathtrace(sc, jax.random.key(0), chunk=3)
    with pytest.raises(ValueError, match="batch_spp"):
        render_progressive(sc, key=jax.random.key(0), progress=False, batch_spp=0)


def test_gradients_forward_reverse_and_finite_differences():
    """render_pathtrace is a custom_jvp (the queue's value, the scan's tangent), so forward mode
    works and reverse mode transposes the same linear map. One float64 program gives the image,
    its jvp along a random tangent t and the gradient of <w, image> for a random cotangent w,
    over two leaves: the albedo of the "diffuse" material (sphere and floor) and the lamp's
    emission.

    * Forward against reverse: <w, J t> from jax.jvp must equal <J^T w, t> from jax.grad. Both
      are the same float64 products summed in another order: ~1e-14 relative; 1e-9 asserted.
    * Against central differences: at max_depth 2 (direct light by NEE and BRDF-sampled lamp
      hits, MIS-weighted) with a purely diffuse material and a fixed key, the sampled directions
      and MIS weights do not depend on the albedo, so the image is linear in it (and in the
      emission), for which a central difference is exact: with h = 0.1 only float64 rounding remains, ~eps |L| / h ~ 1e-14;
      1e-9 relative is asserted.

    (Geometry leaves such as the lamp's radius would add a reverse pass through the
    intersections, the costliest program of this module to compile; their
    reverse-mode derivatives are checked in tests/test_stability.py.)"""
    with jax.enable_x64(True):
        sc = load_scene("sphere-on-floor", dtype=jnp.float64,
                        overrides={"render": {"width": 4, "height": 4, "spp": 2, "max_depth": 2}})
        key = jax.random.key(3)
        paths = ("materials.diffuse.diffuse", "materials.light.emission")
        x0 = tuple(sc.get(p) for p in paths)

        def image(xs):
            s = sc
            for p, x in zip(paths, xs, strict=True):
                s = s.with_value(p, x)
            return render_pathtrace(s, key)

        rng = np.random.default_rng(0)
        t = tuple(jnp.asarray(rng.normal(size=np.shape(x))) for x in x0)
        w = jnp.asarray(rng.normal(size=(4, 4, 3)))

        @jax.jit
        def both(xs, ts):
            y, ty = jax.jvp(image, (xs,), (ts,))
            g = jax.grad(lambda xs: jnp.sum(w * image(xs)))(xs)
            return jnp.sum(w * y), jnp.sum(w * ty), sum(jnp.sum(a * b) for a, b in zip(g, ts, strict=True)), g

        _, fwd, rev, g = both(x0, t)
        fwd, rev = float(fwd), float(rev)
        assert abs(fwd) > 1e-3  # not trivially zero
        assert abs(fwd - rev) <= 1e-9 * abs(fwd), (fwd, rev)

        h = 0.1
        for leaf in range(2):
            for i in range(3):
                def loss(sign, leaf=leaf, i=i):
                    xs = list(x0)
                    xs[leaf] = xs[leaf].at[i].add(sign * h)
                    return float(both(tuple(xs), t)[0])

                fd = (loss(1) - loss(-1)) / (2 * h)
                gi = float(g[leaf][i])
                assert abs(gi - fd) <= 1e-9 * max(abs(fd), 1e-3), (paths[leaf], i, gi, fd)


def test_distribution_ray_tracer():
    """The branching tracer: its ray counts are pixels * spp * N^(k-1) per level, and on the
    benchmark scene its image mean agrees with the path tracer's (both unbiased for the same
    max_depth) within 5 combined standard errors over 4 keys each."""
    from jaxgfx.distribution import ray_counts, render_distribution

    counts = ray_counts(64, 2, 3, 3)
    assert counts["per_level"] == [128, 384, 1152] and counts["shadow_rays"] == 512
    sc = _small_bench_scene()
    with pytest.raises(ValueError, match="bounded depth"):
        render_distribution(sc.replace_render(max_depth=-1))
    runs = [render_distribution(sc, jax.random.key(20 + i), branching=2) for i in range(4)]
    assert runs[0][1]["per_level"] == [256 * 8, 256 * 8 * 2, 256 * 8 * 4]
    dist = np.array([float(np.mean(np.asarray(img))) for img, _ in runs])
    path = np.array([float(np.mean(np.asarray(_render_chunk2(sc, jax.random.key(30 + i))))) for i in range(4)])
    se = np.sqrt(dist.var(ddof=1) / 4 + path.var(ddof=1) / 4)
    assert abs(dist.mean() - path.mean()) <= 5 * se, (dist.mean(), path.mean(), se)


def test_sharded_render_equals_single_device():
    """Two host CPU devices (XLA_FLAGS) in a subprocess: sharding the sample chunks gives the
    single-device image."""
    code = textwrap.dedent("""
        import jax, numpy as np
        from jaxgfx.scene import load_scene
        from jaxgfx.pathtrace import render_pathtrace, render_pathtrace_sharded, plan
        assert len(jax.devices()) == 2, jax.devices()
        sc = load_scene("furnace", overrides={"render": {"width": 8, "height": 8, "spp": 6,
                        "max_depth": 3, "estimator": "uniform"}})
        key = jax.random.key(5)
        a = np.asarray(jax.jit(render_pathtrace, static_argnames="chunk")(sc, key, chunk=2))
        b = np.asarray(render_pathtrace_sharded(sc, key, chunk=2))
        print("chunks", plan(sc, chunk=2).n_chunks, "maxdiff", float(np.abs(a - b).max()))
        # 3 chunks over 2 devices (one padded chunk dropped); same per-sample code and the same
        # order of additions, so equal up to 1 float32 ulp from a different fusion.
        np.testing.assert_allclose(a, b, rtol=2e-7, atol=1e-7)
    """)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr


def test_mesh_queue_equals_scan(tmp_path):
    """On a mesh (through the BVH), the queue, which traces each step's shadow rays and the next
    segments' closest hits in one walk, renders what the scan renders with two walks."""
    from jaxgfx.bench.pathtrace import mesh_scene
    from jaxgfx.pathtrace import render_pathtrace_scan

    sc = mesh_scene(str(tmp_path), 200, render={"width": 16, "height": 16, "spp": 4, "max_depth": 3})
    assert sc.accel is not None
    key = jax.random.key(3)
    queue = np.asarray(jax.jit(render_pathtrace)(sc, key))
    scan = np.asarray(jax.jit(render_pathtrace_scan)(sc, key))
    assert np.all(np.isfinite(queue)) and queue.mean() > 0.05
    # The same per-sample code, fused differently: equal up to float32 rounding, as for the
    # progressive render against the full one above.
    np.testing.assert_allclose(queue, scan, rtol=1e-6, atol=1e-7)
