"""Tests of exercise 01 (transforms); references from :mod:`jaxgfx.transforms`."""

from __future__ import annotations

import numpy as np

from ... import transforms as T
from ._case import EPS32, Case, arr, call, f32, f64

MODULE = "01_transforms"
REFERENCE = "jaxgfx.transforms (rotate_*, translate, scale, transform_points, local_to_world_affine, describe_matrix)"

# Exam answers 3's matrices (inputs, typed from the exam).
EXAM_MATRICES = {
    "T1": np.eye(4),
    "T2": np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1], [0, 0, 0, 1]], float),
    "T3": np.array([[0, 1, 0, 0], [-1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], float),
    "T4": np.array([[1, 0, 1, 0], [0, 1, 1, 0], [0, 0, 1, 0], [0, 0, 0, 1]], float),
}


def _letter(m: np.ndarray) -> str:
    """The MATRIX_CHOICES letter for a matrix, from the library's describe_matrix."""
    d = T.describe_matrix(m)
    if d.kind == "identity":
        return "A"
    if d.kind == "translation":
        t = np.asarray(d.translation)
        return "B" if np.allclose(t, [0, 0, 1]) else "C" if np.allclose(t, [1, 0, 0]) else "?"
    if d.kind == "rotation" and np.allclose(d.axis, [0, 0, 1]):
        return "D" if np.isclose(d.angle_deg, -90) else "E" if np.isclose(d.angle_deg, 90) else "?"
    if d.kind == "shear":
        # x' = x + z, y' = y + z: the linear part is I plus ones in column z above the diagonal.
        lin = np.asarray(m)[:3, :3]
        return "F" if np.allclose(lin, [[1, 0, 1], [0, 1, 1], [0, 0, 1]]) else "?"
    if d.kind == "scale":
        return "G"
    return "?"


def build(rng: np.random.Generator, *, hidden: bool, seed: int) -> list[Case]:
    cases = []
    # Angles include pi/2 (right-handedness: x -> y for R_z) and values beyond 2 pi.
    fixed = [0.0, np.pi / 2, -np.pi / 3] if not hidden else []
    angles = f32(np.concatenate([fixed, rng.uniform(-7.0, 7.0, 8 - len(fixed))]))
    # Entries are sin and cos of a float32 angle, |entry| <= 1: float32 sin/cos are within a few
    # ulp (~2.4e-7) after argument reduction; 1e-6 allows ~8 ulp and is 10^5 times smaller than
    # the error of any wrong sign or swapped entry.
    for axis in "xyz":
        fn = getattr(T, f"rotate_{axis}")
        cases.append(Case(
            f"rotate_{axis}.values", f"rotate_{axis}", 1.0, [call(a) for a in angles],
            [arr(fn(f64(a))) for a in angles],
            {"kind": "allclose", "atol": 1e-6, "partial": True},
            forbid=(f"jaxgfx.transforms.rotate_{axis}", "jaxgfx.transforms.rotate_axis"),
            description=f"4x4 rotation about {axis} at {len(angles)} angles",
        ))
    cases.append(Case(
        "rotate_z.jit", "rotate_z", 0.5, [call(a) for a in angles[:2]], None,
        {"kind": "consistent", "atol": 1e-6, "rtol": 1e-6}, mode="jit",
        forbid=("jaxgfx.transforms.rotate_z",), tags=("contract",),
        description="traceable under jax.jit (no Python control flow on the angle)",
    ))
    cases.append(Case(
        "rotate_z.vmap", "rotate_z", 0.5, [call(angles)], None,
        {"kind": "consistent", "atol": 1e-6, "rtol": 1e-6}, mode="vmap", in_axes=[0],
        forbid=("jaxgfx.transforms.rotate_z",), tags=("contract",),
        description="jax.vmap over a batch of angles gives the stacked single results",
    ))
    ts = f32(rng.uniform(-5, 5, (4, 3)))
    # Translation copies t into the matrix: exact, up to a float32 rounding of t itself.
    cases.append(Case(
        "translate.values", "translate", 1.0, [call(t) for t in ts], [arr(T.translate(f64(t))) for t in ts],
        {"kind": "allclose", "atol": 1e-6, "rtol": 2 * EPS32}, forbid=("jaxgfx.transforms.translate",),
        description="4x4 translation",
    ))
    # Three different factors, so diag(s1, s1, s3) (the notes' typo) is caught.
    ss = f32(rng.uniform(0.2, 3.0, (4, 3)))
    cases.append(Case(
        "scale.values", "scale", 1.0, [call(s) for s in ss], [arr(T.scale(f64(s))) for s in ss],
        {"kind": "allclose", "atol": 1e-6, "rtol": 2 * EPS32}, forbid=("jaxgfx.transforms.scale",),
        description="4x4 scale diag(s1, s2, s3, 1)",
    ))
    # Projective matrices (bottom row not [0 0 0 1], w in [0.5, 1.5]) so the divide matters and a
    # transposed matrix gives a visibly different point.
    ms = rng.uniform(-2, 2, (5, 4, 4))
    ms[:, 3] = np.concatenate([rng.uniform(-0.1, 0.1, (5, 3)), np.ones((5, 1))], axis=1)
    ms[:2, 3] = [0, 0, 0, 1]  # two affine ones
    ms = f32(ms)
    ps = f32(rng.uniform(-1.5, 1.5, (5, 3)))
    # |m p| <= 4 * 2 * 1.5 = 12 over w >= 0.5: about 8 float32 roundings of values up to 24:
    # 8 * 24 * 1.2e-7 ~ 2.3e-5; 5e-5 on results of size ~10.
    cases.append(Case(
        "transform_point.values", "transform_point", 1.0, [call(m, p) for m, p in zip(ms, ps, strict=True)],
        [arr(T.transform_points(f64(m), f64(p))) for m, p in zip(ms, ps, strict=True)],
        {"kind": "allclose", "atol": 5e-5, "rtol": 1e-5, "partial": True},
        forbid=("jaxgfx.transforms.transform_points",),
        description="homogeneous multiply and divide by w",
    ))
    rots = [f64(T.rotate_axis(f64(rng.normal(size=3)), float(rng.uniform(-3, 3))))[:3, :3] for _ in range(3)]
    rots = [f32(r) for r in rots]
    trans = f32(rng.uniform(-4, 4, (3, 3)))
    pts = f32(rng.uniform(-2, 2, (3, 6, 3)))
    # |R p| <= 3.5, |t| <= 4: three products and two sums per entry, ~6 roundings of values <= 8.
    cases.append(Case(
        "local_to_world.values", "local_to_world", 1.5,
        [call(r, t, p) for r, t, p in zip(rots, trans, pts, strict=True)],
        [arr(T.local_to_world_affine(f64(r), f64(t), f64(p))) for r, t, p in zip(rots, trans, pts, strict=True)],
        {"kind": "allclose", "atol": 1e-5, "rtol": 1e-6, "partial": True},
        forbid=("jaxgfx.transforms.local_to_world_affine", "jaxgfx.transforms.local_to_world",
                "jaxgfx.transforms.transform_points"),
        description="p_world = R p_local + t for a batch of points",
    ))
    # Public: exam 3's question (no argument). Hidden: other matrices, none with its public letter.
    if hidden:
        mats = [T.rotate_z(np.pi / 2), T.translate(np.array([1.0, 0, 0])), T.scale(np.array([1.0, 1, 2])),
                np.eye(4)]
        order = rng.permutation(4)
        while any(_letter(f64(mats[o])) == _letter(m) for o, m in zip(order, EXAM_MATRICES.values(), strict=True)):
            order = rng.permutation(4)
        question = {k: f32(mats[o]) for k, o in zip(EXAM_MATRICES, order, strict=True)}
        quiz_calls, key = [call(matrices=question)], {k: _letter(f64(m)) for k, m in question.items()}
    else:
        quiz_calls, key = [call()], {k: _letter(m) for k, m in EXAM_MATRICES.items()}
    cases.append(Case(
        "describe_exam_matrices.quiz", "describe_exam_matrices", 2.0, quiz_calls, [key],
        {"kind": "choice", "partial": True}, forbid=("jaxgfx.transforms.describe_matrix",),
        tags=("concept",), description="exam 3: what T1..T4 do (key from jaxgfx.transforms.describe_matrix)",
    ))
    return cases
