"""Tests of exercise 02 (camera, frustum); references from :mod:`jaxgfx.transforms`."""

from __future__ import annotations

import numpy as np

from ... import transforms as T
from .. import _refs
from ._case import Case, arr, call, f32, f64, unit

MODULE = "02_camera"
REFERENCE = ("jaxgfx.transforms (perspective_fov, perspective, look_at, pinhole, transform_points); "
             "in_frustum: jaxgfx.grading._refs")


def build(rng: np.random.Generator, *, hidden: bool, seed: int) -> list[Case]:
    cases = []
    fovs = f32(rng.uniform(20, 110, 5))
    aspects = [float(a) for a in rng.uniform(0.5, 2.0, 5)]
    exp = []
    for fov, asp in zip(fovs, aspects, strict=True):
        p = np.asarray(T.perspective_fov(f64(fov), asp, 1.0, 10.0))
        exp.append((1.0 / p[0, 0], 1.0 / p[1, 1]))  # the matrix holds 1/rx and 1/ry
    # tan of a float32 half angle in (10, 55) degrees: condition number x tan'(x)/tan(x) <= 2.2,
    # a few ulp after deg2rad: relative 2e-6 is ~16 ulp; a degrees-as-radians bug is off by O(1).
    cases.append(Case(
        "half_extents.values", "half_extents", 1.0, [call(f, a) for f, a in zip(fovs, aspects, strict=True)], exp,
        {"kind": "allclose", "atol": 1e-6, "rtol": 2e-6, "outputs": ["rx", "ry"], "partial": True},
        forbid=("jaxgfx.transforms.perspective_fov",),
        description="film half-extents from a vertical field of view in degrees",
    ))
    prm = [f32(x) for x in zip(rng.uniform(0.3, 2, 4), rng.uniform(0.3, 2, 4), rng.uniform(0.05, 1, 4),
                               rng.uniform(5, 200, 4), strict=True)]
    # Entries 1/r and (d0+d1)/(d0-d1), 2 d0 d1/(d0-d1): a division and a sum each, |entry| <= 20.
    cases.append(Case(
        "perspective.values", "perspective", 2.0, [call(*p) for p in prm],
        [arr(T.perspective(*(f64(x) for x in p))) for p in prm],
        {"kind": "allclose", "atol": 1e-6, "rtol": 4e-7 * 4, "partial": True},
        forbid=("jaxgfx.transforms.perspective", "jaxgfx.transforms.perspective_fov"),
        description="the lecture notes' perspective matrix",
    ))
    cases.append(Case(
        "perspective.jit", "perspective", 0.5, [call(*prm[0])], None,
        {"kind": "consistent", "atol": 1e-6, "rtol": 1e-6}, mode="jit", tags=("contract",),
        forbid=("jaxgfx.transforms.perspective",), description="traceable under jax.jit",
    ))
    calls, exp = [], []
    for _ in range(4):
        eye = rng.uniform(-6, 6, 3)
        target = eye + unit(rng) * rng.uniform(1, 5)
        back = (eye - target) / np.linalg.norm(eye - target)
        up = unit(rng)
        while abs(up @ back) > 0.85:  # keep the up vector at least ~30 degrees from the view axis
            up = unit(rng)
        c = [f32(eye), f32(target), f32(up)]
        calls.append(call(*c))
        exp.append(arr(T.look_at(*(f64(x) for x in c))))
    # Rotation entries (unit vectors, normalised crosses of vectors >= sin 30 degrees apart) to a
    # few ulp; the translation -R eye sums 3 products of |eye| <= 10.4: ~6 roundings of 10.
    cases.append(Case(
        "look_at.values", "look_at", 2.0, calls, exp,
        {"kind": "allclose", "atol": 1e-5, "rtol": 2e-6, "partial": True},
        forbid=("jaxgfx.transforms.look_at",), description="world-to-camera matrix",
    ))
    d0s = rng.uniform(0.1, 1, 3)
    d1s = rng.uniform(10, 100, 3)
    calls, exp = [], []
    for d0, d1 in zip(d0s, d1s, strict=True):
        z = f32(-np.exp(rng.uniform(np.log(d0), np.log(d1), 8)))
        calls.append(call(z, float(d0), float(d1)))
        pts = np.stack([np.zeros(8), np.zeros(8), f64(z)], axis=1)
        exp.append(arr(T.transform_points(T.perspective(1.0, 1.0, d0, d1), pts))[:, 2])
    # z_ndc = A + B / (-z), |A| ~ 1, |B / z| <= 2: the sum can cancel to ~0 from terms of size 2:
    # a few roundings of 2 -> 1e-6 absolute; 3e-6 leaves headroom.
    cases.append(Case(
        "ndc_depth.values", "ndc_depth", 1.0, calls, exp,
        {"kind": "allclose", "atol": 3e-6, "partial": True}, forbid=("jaxgfx.transforms.perspective",),
        description="camera-space depth to NDC depth",
    ))
    calls, exp = [], []
    for d0, d1 in zip(d0s, d1s, strict=True):
        z = f32([-d0, -d1])
        calls.append(call(z, float(d0), float(d1)))
        pts = np.stack([np.zeros(2), np.zeros(2), f64(z)], axis=1)
        exp.append(arr(T.transform_points(T.perspective(1.0, 1.0, d0, d1), pts))[:, 2])
    cases.append(Case(
        "ndc_depth.near_far", "ndc_depth", 1.0, calls, exp, {"kind": "allclose", "atol": 3e-6},
        forbid=("jaxgfx.transforms.perspective",),
        description="the near plane maps to NDC -1 and the far plane to +1",
    ))
    pts = rng.uniform(-2, 2, (24, 4))
    pts[:, 3] = rng.uniform(-0.5, 2.0, 24)  # some behind the camera (w < 0)
    pts = f32(pts)
    cases.append(Case(
        "in_frustum.values", "in_frustum", 1.0, [call(pts)], [_refs.in_frustum(pts)],
        {"kind": "allclose", "dtype": "bool"}, description="clip-space view-volume test",
    ))
    # The pinhole camera of lecture notes 3.1.1. Public: the notes' plain camera (h = 1, no
    # offset) first; hidden: drawn parameters only.
    films = [] if hidden else [(1.0, 0.0, 0.0)]
    films += [tuple(float(v) for v in f32([rng.uniform(0.5, 3), rng.uniform(-1, 1), rng.uniform(-1, 1)]))
              for _ in range(3)]
    # The entries are the inputs themselves (and 0, 1): exact in float32.
    cases.append(Case(
        "pinhole.values", "pinhole", 1.0, [call(*f) for f in films], [arr(T.pinhole(*f)) for f in films],
        {"kind": "allclose", "atol": 0.0, "rtol": 0.0, "partial": True},
        forbid=("jaxgfx.transforms.pinhole",),
        description="the pinhole matrix, with the film offset in the third column",
    ))
    calls, exp = [], []
    for f in films:
        pts = f32(np.stack([rng.uniform(-2, 2, 6), rng.uniform(-2, 2, 6), rng.uniform(0.5, 5, 6)], 1))
        calls.append(call(pts, *f))
        exp.append(arr(T.transform_points(T.pinhole(*f), f64(pts))))
    # h x / z + a in float32: two roundings of |h x / z| <= 12 and one of the sum (<= 13):
    # about 3 eps 13 = 5e-6 absolute; 1e-5. An offset divided by z (the notes' misprint) is off by
    # |a| |1 - 1/z| ~ 0.1 or more for these z.
    cases.append(Case(
        "pinhole_project.values", "pinhole_project", 1.5, calls, exp,
        {"kind": "allclose", "atol": 1e-5, "partial": True},
        forbid=("jaxgfx.transforms.pinhole",),
        description="film points P = (h x / z + a, h y / z + b, h)",
    ))
    cases.append(Case(
        "pinhole_project.jit", "pinhole_project", 0.5, [calls[-1]], None,
        {"kind": "consistent", "atol": 1e-6, "rtol": 1e-6}, mode="jit", tags=("contract",),
        forbid=("jaxgfx.transforms.pinhole",), description="traceable under jax.jit",
    ))
    return cases
