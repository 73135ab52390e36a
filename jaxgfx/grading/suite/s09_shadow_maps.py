"""Tests of exercise 09 (shadow maps); float64 references from :mod:`jaxgfx.grading._refs`
(the library's raster shadow maps work on whole scenes; these are the per-point kernels)."""

from __future__ import annotations

import numpy as np

from .. import _refs
from . import _quiz
from ._case import Case, call, f32

MODULE = "09_shadow_maps"
REFERENCE = "jaxgfx.grading._refs (float64 loops)"


def _points_away_from_texel_edges(rng, n, size, lo=0.0, hi=1.0):
    """uv whose texel is unambiguous in float32 (at least 1e-3 texel from a texel border)."""
    uv = rng.uniform(lo, hi, (n, 2))
    frac = uv * size - np.floor(uv * size)
    uv = np.where(np.minimum(frac, 1 - frac) < 1e-3, uv + 0.5 / size * 0.01, uv)
    return uv


def build(rng: np.random.Generator, *, hidden: bool, seed: int) -> list[Case]:
    cases = []
    size = 8
    calls, exp = [], []
    for _ in range(2):
        uv = f32(_points_away_from_texel_edges(rng, 60, size, -0.15, 1.15))  # some outside the map
        depth = f32(rng.uniform(0.1, 1.0, 60))
        calls.append(call(uv, depth, size=size))
        exp.append(_refs.depth_map(uv, depth, size))
    # A minimum of float32 inputs is one of them, exactly; empty texels are +inf.
    cases.append(Case(
        "depth_map.values", "depth_map", 2.0, calls, exp, {"kind": "allclose", "atol": 0.0, "image": True},
        description="per-texel nearest depth, +inf where empty (the z-buffer seen from the light)",
    ))
    cases.append(Case(
        "depth_map.jit", "depth_map", 0.5, calls[:1], None, {"kind": "consistent", "atol": 0.0},
        mode="jit", tags=("contract",), description="traceable with a static size",
    ))
    smap = f32(rng.uniform(0.2, 1.0, (size, size)))
    bias = 0.01
    calls, exp = [], []
    for uv in f32(_points_away_from_texel_edges(rng, 12, size)):
        stored = float(smap[int(uv[1] * size), int(uv[0] * size)])
        # Depths well away from stored + bias (>= 0.02), in front of or behind the occluder.
        depth = f32(stored + bias + rng.choice([-1, 1]) * rng.uniform(0.02, 0.2))
        calls.append(call(smap, uv, depth, bias=bias))
        exp.append(np.float64(_refs.shadow_test(smap, uv, float(depth), bias)))
    cases.append(Case(
        "shadow_test.values", "shadow_test", 1.5, calls, exp,
        {"kind": "allclose", "atol": 0.0, "partial": True}, description="1 lit, 0 in shadow",
    ))
    calls, exp = [], []
    for uv in f32(_points_away_from_texel_edges(rng, 6, size)):
        stored = float(smap[int(uv[1] * size), int(uv[0] * size)])
        # The surface that wrote the map, seen again with depth rounding error (0 to bias / 2):
        # must be lit. And a point 3 biases behind it: must be in shadow.
        for depth, lit in ((stored + rng.uniform(0, bias / 2), 1.0), (stored + 3 * bias, 0.0)):
            d32 = f32(depth)
            calls.append(call(smap, uv, d32, bias=bias))
            exp.append(np.float64(_refs.shadow_test(smap, uv, float(d32), bias)))
            assert exp[-1] == lit
    cases.append(Case(
        "shadow_test.self_shadow", "shadow_test", 1.5, calls, exp, {"kind": "allclose", "atol": 0.0},
        description="the bias keeps a surface from shadowing itself (acne), yet real occluders still shadow",
    ))
    calls, exp = [], []
    for kernel in (3, 5):
        for uv in f32(_points_away_from_texel_edges(rng, 4, size)):
            depth = f32(rng.uniform(0.2, 1.0))
            calls.append(call(smap, uv, depth, bias=bias, kernel=kernel))
            exp.append(np.float64(_refs.pcf(smap, uv, float(depth), bias, kernel)))
    # A mean of 9 or 25 zeros and ones: exact up to one rounding.
    cases.append(Case(
        "pcf.values", "pcf", 1.5, calls, exp, {"kind": "allclose", "atol": 1e-6, "partial": True},
        description="percentage-closer filtering: the lit fraction over k x k texels",
    ))
    calls, exp = [], []
    for uv in f32([[0.01, 0.01], [0.99, 0.02], [0.5, 0.995], [0.999, 0.999]]):
        depth = f32(rng.uniform(0.3, 0.9))
        calls.append(call(smap, uv, depth, bias=bias, kernel=3))
        exp.append(np.float64(_refs.pcf(smap, uv, float(depth), bias, 3)))
    cases.append(Case(
        "pcf.edges", "pcf", 0.5, calls, exp, {"kind": "allclose", "atol": 1e-6},
        description="at the map's border the neighbours are clamped to the edge texels",
    ))
    # Answer keys: exam answers 4 (steps 1-5; advantages listed under shadow maps and shadow
    # volumes; depth bias against z-fighting, filtering against aliasing).
    # Hidden: the same steps, statements and fixes under other letters (the steps shuffled; of the
    # advantages, those whose letter then has the other answer).
    steps, advantages = "CEADB", {"A": "map", "B": "map", "C": "map", "D": "map", "E": "volume",
                                  "F": "volume", "G": "volume", "H": "map"}
    fixes = {"acne": "A", "aliasing": "B"}
    step_calls, advantage_calls, fix_calls = [call()], [call()], [call()]
    if hidden:
        question, steps = _quiz.relettered(rng, _quiz.STEP_CHOICES, steps)
        step_calls = [call(steps=question)]
        question, advantages = _quiz.relettered(rng, _quiz.ADVANTAGE_STATEMENTS, advantages, keyed_by_letter=True)
        advantage_calls = [call(statements=question)]
        question, fixes = _quiz.relettered(rng, _quiz.FIX_CHOICES, fixes)
        fix_calls = [call(choices=question)]
    cases.append(Case(
        "shadow_mapping_steps.quiz", "shadow_mapping_steps", 1.0, step_calls, [steps], {"kind": "choice"},
        tags=("concept",), description="the order of the basic algorithm's steps",
    ))
    cases.append(Case(
        "shadow_advantages.quiz", "shadow_advantages", 1.5, advantage_calls, [advantages],
        {"kind": "choice", "partial": True}, tags=("concept",),
        description="shadow maps versus shadow volumes",
    ))
    cases.append(Case(
        "shadow_fixes.quiz", "shadow_fixes", 0.5, fix_calls, [fixes],
        {"kind": "choice", "partial": True}, tags=("concept",), description="fixes for acne and aliasing",
    ))
    return cases
