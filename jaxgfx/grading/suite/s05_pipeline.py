"""Tests of exercise 05 (pipeline stages); references from :mod:`jaxgfx.transforms`."""

from __future__ import annotations

import numpy as np

from ... import camera as C
from ... import transforms as T
from ._case import Case, arr, call, f32, f64, unit

MODULE = "05_pipeline"
REFERENCE = "jaxgfx.transforms (compose, to_homogeneous, from_homogeneous, viewport, transform_points)"


def _scene(rng):
    """A random model matrix, a camera looking at the object and a perspective matrix."""
    model = np.asarray(T.compose(T.translate(rng.uniform(-1, 1, 3)),
                                 T.rotate_axis(rng.normal(size=3), float(rng.uniform(-3, 3))),
                                 T.scale(rng.uniform(0.5, 1.5, 3))))
    eye = unit(rng) * rng.uniform(4, 7)
    up = unit(rng)
    while abs(up @ eye) / np.linalg.norm(eye) > 0.8:
        up = unit(rng)
    view = np.asarray(T.look_at(eye, np.zeros(3), up))
    proj = np.asarray(T.perspective_fov(float(rng.uniform(35, 70)), float(rng.uniform(0.75, 1.5)), 0.5, 50.0))
    return f32(model), f32(view), f32(proj)


def build(rng: np.random.Generator, *, hidden: bool, seed: int) -> list[Case]:
    cases = []
    scenes = [_scene(rng) for _ in range(3)]
    # Two 4x4 products of entries <= ~10: each output entry ~8 roundings of values <= 40.
    cases.append(Case(
        "mvp.values", "mvp", 1.5, [call(*s) for s in scenes],
        [arr(T.compose(f64(p), f64(v), f64(m))) for m, v, p in scenes],
        {"kind": "allclose", "atol": 5e-5, "rtol": 1e-5, "partial": True},
        forbid=("jaxgfx.transforms.compose",), description="projection @ view @ model (order matters)",
    ))
    mats = [f32(arr(T.compose(f64(p), f64(v), f64(m)))) for m, v, p in scenes]
    verts = [f32(rng.uniform(-1, 1, (6, 3))) for _ in scenes]
    cases.append(Case(
        "to_clip.values", "to_clip", 1.0, [call(m, v) for m, v in zip(mats, verts, strict=True)],
        [arr(T.to_homogeneous(f64(v)) @ f64(m).T) for m, v in zip(mats, verts, strict=True)],
        {"kind": "allclose", "atol": 5e-5, "rtol": 1e-5, "partial": True},
        forbid=("jaxgfx.transforms.transform_points",), description="append w = 1 and multiply",
    ))
    clips = []
    for _ in range(3):
        c = rng.uniform(-3, 3, (6, 4))
        c[:, 3] = rng.uniform(0.5, 5, 6)
        clips.append(f32(c))
    # A division by w >= 0.5 of values <= 3: results <= 6 to 1 ulp.
    cases.append(Case(
        "perspective_divide.values", "perspective_divide", 1.5, [call(c) for c in clips],
        [arr(T.from_homogeneous(f64(c))) for c in clips],
        {"kind": "allclose", "atol": 2e-6, "rtol": 2e-7, "partial": True},
        forbid=("jaxgfx.transforms.from_homogeneous", "jaxgfx.transforms.transform_points"),
        description="clip to NDC: divide by w",
    ))
    calls, exp = [], []
    for h, w in [(6, 8), (5, 7)]:
        centres = np.asarray(C.pixel_centers_ndc(h, w)).reshape(-1, 2)[:10].astype(np.float64)
        ndc = np.concatenate([centres, rng.uniform(-1, 1, (10, 1))], axis=1)
        ndc = np.concatenate([ndc, rng.uniform(-1, 1, (4, 3))])
        ndc = f32(ndc)
        calls.append(call(ndc, w, h))
        exp.append(arr(T.transform_points(T.viewport(w, h), f64(ndc))))
    # Window coordinates up to 8 pixels: (x + 1) W / 2 is 2-3 roundings of values <= 8.
    cases.append(Case(
        "ndc_to_window.values", "ndc_to_window", 1.5, calls, exp,
        {"kind": "allclose", "atol": 5e-6, "partial": True}, forbid=("jaxgfx.transforms.viewport",),
        description="viewport: pixel centres land on (j + 0.5, i + 0.5), row 0 at the top",
    ))
    calls, exp = [], []
    for (m, v, p) in scenes[:2]:
        verts = f32(rng.uniform(-1, 1, (8, 3)))
        w, h = 64, 48
        calls.append(call(verts, m, v, p, w, h))
        full = f64(T.viewport(w, h)) @ f64(p) @ f64(v) @ f64(m)
        exp.append(arr(T.transform_points(full, f64(verts))))
    # Window coordinates up to 64 px: NDC errors ~1e-6 relative (w >= 2 here, vertices 4-7 units
    # away) times 32 px per NDC unit; 2e-3 px is a 250th of the half-pixel slips it must catch.
    cases.append(Case(
        "project.values", "project", 2.0, calls, exp, {"kind": "allclose", "atol": 2e-3, "partial": True},
        forbid=("jaxgfx.transforms.viewport", "jaxgfx.transforms.transform_points"),
        description="the whole chain, object space to window coordinates",
    ))
    cases.append(Case(
        "project.jit", "project", 0.5, calls[:1], None, {"kind": "consistent", "atol": 1e-3, "rtol": 1e-5},
        mode="jit", tags=("contract",), description="traceable under jax.jit",
    ))
    cases.append(Case(
        "project.pure", "project", 0.5, calls[:1], None, {"kind": "consistent"}, mode="pure",
        tags=("contract",), description="same inputs, same output; the inputs are not modified",
    ))
    return cases
