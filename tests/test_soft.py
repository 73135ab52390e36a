"""Soft rasterizer: an independent float64 SoftRas reference, the sigma -> 0 limit, stability at
sigma = gamma = 1e-9, gradients against central differences, and a silhouette fit."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgfx import transforms as T
from jaxgfx.geometry.mesh import icosphere
from jaxgfx.raster import rasterize, render_raster
from jaxgfx.scene import load_scene
from jaxgfx.soft import PROBABILITY_THRESHOLD, render_soft, soft_silhouette

# Compiling is most of this module's time: its programs are compiled unoptimised
# (tests/conftest.py, unoptimised_programs).
pytestmark = pytest.mark.usefixtures("unoptimised_programs")

H, W = 24, 32
PROJ = np.asarray(T.perspective_fov(50.0, W / H, 0.5, 20.0) @ T.look_at(
    jnp.asarray([0.0, 0.0, 3.0]), jnp.zeros(3), jnp.asarray([0.0, 1.0, 0.0])), np.float64)
_sil = jax.jit(lambda c, f, s: soft_silhouette(c, f, height=H, width=W, sigma=s))
# One float32 gradient program for the stability and the fitting test: d/d clip of
# sum((silhouette - target)^2).
_sil_loss_grad = jax.jit(jax.value_and_grad(
    lambda c, f, s, target: jnp.sum((soft_silhouette(c, f, height=H, width=W, sigma=s) - target) ** 2)))


def sphere_clip(offset=(0.0, 0.0, 0.0), level=1, radius=0.9):
    v, f = icosphere(level)
    p = radius * v + np.asarray(offset)
    return np.concatenate([p, np.ones((len(p), 1))], 1) @ PROJ.T, f


# --- Reference: SoftRas coverage from its definition, float64, every triangle ------------------

def _dist_point_segment(px, py, ax, ay, bx, by):
    dx, dy = bx - ax, by - ay
    t = np.clip(((px - ax) * dx + (py - ay) * dy) / (dx * dx + dy * dy), 0, 1)
    return (px - ax - t * dx) ** 2 + (py - ay - t * dy) ** 2


def reference_silhouette(clip, faces, sigma, height=H, width=W, square=True):
    """``1 - prod(1 - D_j)`` over all triangles (all in front of the camera), and the largest
    D of a triangle that is outside and beyond the cut-off (what the library may leave out).

    Distances are PyTorch3D's: measured in pixels scaled to units where the shorter image side
    is 2 long (a pixel is 2 / min(H, W) in both directions). ``square=False`` measures them in
    NDC instead (x and y each spanning [-1, 1]: a pixel 2 / W wide and 2 / H tall)."""
    m = min(height, width)
    ux, uy = (2.0 / m, 2.0 / m) if square else (2.0 / width, 2.0 / height)
    px, py = np.meshgrid((np.arange(width) + 0.5) * ux, (np.arange(height) + 0.5) * uy)
    keep = np.ones((height, width))
    omitted = np.zeros((height, width))
    cut2 = sigma * np.log(1 / PROBABILITY_THRESHOLD - 1)
    for face in faces:
        c = clip[face]
        assert np.all(c[:, 2] + c[:, 3] > 0)
        sx = (c[:, 0] / c[:, 3] + 1) * width / 2 * ux
        sy = (1 - c[:, 1] / c[:, 3]) * height / 2 * uy
        d2 = np.minimum.reduce([_dist_point_segment(px, py, sx[k], sy[k], sx[(k + 1) % 3], sy[(k + 1) % 3])
                                for k in range(3)])
        e = [(sx[(k + 1) % 3] - sx[k]) * (py - sy[k]) - (sy[(k + 1) % 3] - sy[k]) * (px - sx[k]) for k in range(3)]
        inside = (np.sign(e[0]) == np.sign(e[1])) & (np.sign(e[1]) == np.sign(e[2]))
        prob = 0.5 + 0.5 * np.tanh(np.where(inside, 1, -1) * d2 / (2 * sigma))  # sigmoid(delta d^2 / sigma)
        keep *= 1 - prob
        omitted += np.where(~inside & (d2 >= cut2), prob, 0.0)
    return 1 - keep, omitted


_sil_portrait = jax.jit(lambda c, f, s: soft_silhouette(c, f, height=W, width=H, sigma=s))


@pytest.mark.parametrize("shape", [(H, W), (W, H)])
def test_silhouette_matches_reference(shape):
    # Non-square images, landscape and portrait: distances with square pixels, as PyTorch3D.
    height, width = shape
    proj = np.asarray(T.perspective_fov(50.0, width / height, 0.5, 20.0) @ T.look_at(
        jnp.asarray([0.0, 0.0, 3.0]), jnp.zeros(3), jnp.asarray([0.0, 1.0, 0.0])), np.float64)
    v, faces = icosphere(1)
    rng = np.random.default_rng(height)
    p = 0.9 * v * rng.uniform(0.7, 1.3, (len(v), 1)) + [0.2, -0.1, 0.0]  # a lumpy sphere
    clip = np.concatenate([p, np.ones((len(p), 1))], 1) @ proj.T
    sil = _sil if shape == (H, W) else _sil_portrait
    for sigma in (1e-2, 1e-4):
        ours = np.asarray(sil(jnp.asarray(clip, jnp.float32), jnp.asarray(faces), jnp.float32(sigma)))
        ref, omitted = reference_silhouette(clip, faces, sigma, height, width)
        # Leaving out triangles with D < 1e-4 changes 1 - prod(1 - D) by at most their sum;
        # float32 adds ~1e-6 (sums of ~80 log terms of size <= 10, each good to 1e-7 relative).
        assert np.all(np.abs(ours - ref) <= omitted + 2e-5), np.abs(ours - ref - omitted).max()
        assert ref.max() > 0.99 and ref.min() < 1e-3
        # The test tells the conventions apart: NDC distances differ by far more than that.
        ndc, _ = reference_silhouette(clip, faces, sigma, height, width, square=False)
        assert np.abs(ours - ndc).max() > 0.05, np.abs(ours - ndc).max()


def test_iou_with_hard_coverage_tends_to_one():
    clip, faces = sphere_clip((0.3, 0.1, 0.0))  # the shared mesh shape: _sil compiles once
    c32, f32 = jnp.asarray(clip, jnp.float32), jnp.asarray(faces)
    hard = np.asarray(rasterize(c32, f32, height=H, width=W).tri_id >= 0)
    ious = []
    for sigma in (1e-2, 1e-3, 1e-5, 1e-7):
        soft = np.asarray(_sil(c32, f32, jnp.float32(sigma))) > 0.5
        ious.append((soft & hard).sum() / (soft | hard).sum())
    assert ious == sorted(ious)
    # At sigma = 1e-7 the cut-off is 1e-3 NDC = 0.016 px: D = 1/2 only on an edge, so the 0.5
    # level set is the hard coverage except for centres within rounding of an edge.
    assert ious[-1] >= 0.99 and ious[0] < 0.9, ious


def _soft_scene(**render):
    return {
        "render": {"method": "soft", "width": 24, "height": 20, "sigma": 1e-3, "gamma": 1e-2,
                   "background": [0.1, 0.2, 0.3], **render},
        "camera": {"position": [0, 0.3, 3.0], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y": 40},
        "lights": [{"type": "point", "position": [1.2, 2.0, 1.3], "color": [1, 1, 1]}],
        "materials": {"m": {"ambient": [0.2, 0.1, 0.1], "diffuse": [0.6, 0.5, 0.4],
                            "specular": [0.3, 0.3, 0.3], "shininess": 5.0}},
        "objects": [{"type": "sphere", "center": [0.1, 0, 0], "radius": 0.8, "material": "m",
                     "tessellation": 1}],
    }


def test_gradients_match_central_differences_and_forward_mode_float64():
    """Reverse mode (``jax.grad`` through the custom VJP), forward mode (``jax.jvp`` of
    ``mode="forward"``) and central differences agree on directional derivatives."""
    with jax.enable_x64(True):
        s = load_scene(_soft_scene(), dtype=jnp.float64)
        weights = jnp.asarray(np.random.default_rng(1).uniform(size=(20, 24, 3)))
        paths = ["objects[0].center", "lights[0].position", "materials.m.diffuse", "render.sigma",
                 "render.gamma"]
        x0 = [jnp.asarray(s.get(p)) for p in paths]

        def loss_of(mode):
            def loss(xs):
                sc = s
                for p, x in zip(paths, xs, strict=True):
                    sc = sc.with_value(p, x)
                return jnp.sum(render_soft(sc, mode=mode) * weights)
            return loss

        grads = jax.jit(jax.grad(loss_of("reverse")))(x0)
        # (value, directional derivative) in forward mode; its values serve the differences too
        # (one program less to compile).
        jvp = jax.jit(lambda xs, ds: jax.jvp(loss_of("forward"), (xs,), (ds,)))
        rng = np.random.default_rng(2)
        # Two random directions in all 11 numbers at once: a wrong component shows in both unless
        # the error is orthogonal to them (probability 0). sigma = 1e-3 and gamma = 1e-2 move by
        # 1e-3 of the positions' step, about the same relative size.
        scale = [1.0, 1.0, 1.0, 1e-3, 1e-3]
        h = 1e-6
        for _ in range(2):
            ds = [jnp.asarray(rng.normal(size=np.shape(x)) * c) for x, c in zip(x0, scale, strict=True)]
            rev = sum(float(jnp.sum(g * d)) for g, d in zip(grads, ds, strict=True))
            fwd = float(jvp(x0, ds)[1])
            xp = [x + h * d for x, d in zip(x0, ds, strict=True)]
            xm = [x - h * d for x, d in zip(x0, ds, strict=True)]
            fd = float(jvp(xp, ds)[0] - jvp(xm, ds)[0]) / (2 * h)
            # Central differences: truncation h^2 |f'''| / 6 ~ 1e-12 |f'''| and round-off
            # 1e-16 |f| / h ~ 3e-8 (|f| ~ 300): both far below 1e-5 of the derivative (~10..100).
            np.testing.assert_allclose(rev, fd, rtol=1e-5, atol=1e-6)
            # The two modes compute the same derivative in a different order: rounding only
            # (1e-16 times a few thousand terms).
            np.testing.assert_allclose(fwd, rev, rtol=1e-9, atol=1e-10)

        # The silhouette's gradient in the clip coordinates themselves (reverse mode; its forward
        # mode runs the same loop as render_soft's, checked above). One program: the values for
        # the differences come from value_and_grad too.
        clip, faces = sphere_clip((0.2, 0.0, 0.0))
        clip = jnp.asarray(clip)
        w = jnp.asarray(rng.uniform(size=(H, W)))
        sil_vg = jax.jit(jax.value_and_grad(
            lambda c: jnp.sum(soft_silhouette(c, faces, height=H, width=W, sigma=1e-3) * w)))
        g = sil_vg(clip)[1]
        d = jnp.asarray(rng.normal(size=clip.shape))
        fd = float(sil_vg(clip + h * d)[0] - sil_vg(clip - h * d)[0]) / (2 * h)
        np.testing.assert_allclose(float(jnp.sum(g * d)), fd, rtol=1e-5, atol=1e-7)


def test_tiny_sigma_and_gamma_stay_finite_and_tend_to_raster():
    s = load_scene(_soft_scene(sigma=1e-9, gamma=1e-9))
    soft_fn = eqx.filter_jit(render_soft)
    img = np.asarray(soft_fn(s))
    assert np.all(np.isfinite(img))
    # Gradient at sigma = 1e-9 in float32: log-space coverage keeps it finite (and non-zero at
    # the pixels within the 1e-4 NDC cut-off of an edge).
    clip, faces = sphere_clip((0.2, 0.0, 0.0))
    _, grad = _sil_loss_grad(jnp.asarray(clip, jnp.float32), jnp.asarray(faces), jnp.float32(1e-9),
                             jnp.zeros((H, W), jnp.float32))
    assert np.all(np.isfinite(np.asarray(grad)))
    hard = np.asarray(eqx.filter_jit(render_raster)(s))
    # sigma = 1e-9: the cut-off is 1e-4 NDC (1e-3 px), gamma = 1e-9: the nearest surface takes all
    # the weight (depth gaps here are > 1e-3). Only centres within 1e-3 px of an edge may differ.
    close = np.abs(img - hard).max(-1) < 1e-4
    assert close.mean() >= 0.99, close.mean()


def test_fit_translation_to_a_target_silhouette():
    v, faces = icosphere(1)
    target_offset = np.array([0.35, -0.2, 0.0])
    proj = np.asarray(PROJ, np.float32)

    def clip_of(t):
        p = 0.7 * v + np.asarray(t)
        return jnp.asarray(np.concatenate([p, np.ones((len(v), 1))], 1) @ proj.T, jnp.float32)

    sigma = jnp.float32(3e-3)
    target = _sil(clip_of(target_offset), jnp.asarray(faces), sigma)
    t = np.zeros(3)
    # Plain gradient descent on x, y with a normalised step (the loss is O(100) pixels). The
    # clip coordinates are linear in t: d clip_v / d t = proj[:, :3] for every vertex, so
    # dL/dt = (sum_v dL/d clip_v) @ proj[:, :3].
    first = None
    for _ in range(15):
        loss, g_clip = _sil_loss_grad(clip_of(t), jnp.asarray(faces), sigma, target)
        first = loss if first is None else first
        g = np.asarray(g_clip, np.float64).sum(0) @ proj[:, :3]
        g[2] = 0.0
        t = t - 0.05 * g / (np.linalg.norm(g) + 1e-12)
    err0 = np.linalg.norm(target_offset[:2])
    err = np.linalg.norm(t[:2] - target_offset[:2])
    assert float(loss) < 0.1 * float(first) and err < 0.25 * err0, (float(first), float(loss), err)
