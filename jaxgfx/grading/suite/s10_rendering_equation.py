"""Tests of exercise 10 (rendering equation, Monte Carlo): statistical tests over PRNG keys
against analytic values (:mod:`jaxgfx.grading._refs`; the library's Monte Carlo module is used
for nothing here, so that the estimators are checked against the integrals themselves).

Sample counts are set so that a correct estimator's standard error is well under 1% of the
value: a 5% bias is then more than 5 standard errors away and fails the z-test, while a correct
estimator fails with probability below 1e-5 (|z| <= 4.5).
"""

from __future__ import annotations

import numpy as np

from .. import _refs
from . import _quiz
from ._case import Case, call, f32, unit

MODULE = "10_rendering_equation"
REFERENCE = "analytic integrals (jaxgfx.grading._refs), cross-checked with jaxgfx.montecarlo at build"


def _cross_check_library(expected: float, n, base: float, grad, seed: int) -> None:
    """The analytic irradiance and its per-sample spread (:func:`_refs.linear_sky_uniform_std`)
    must agree with the library's estimator (jaxgfx.montecarlo)."""
    try:
        import jax
        import jax.numpy as jnp

        from ...montecarlo import estimate_irradiance
    except ImportError:  # the library part is optional here: the integral is analytic
        return
    g = jnp.asarray(np.asarray(grad, np.float64))
    est, se = estimate_irradiance(jax.random.key(seed), 4096, jnp.asarray(np.asarray(n, np.float64)),
                                  lambda w: base + w @ g, estimator="uniform")
    if abs(float(est) - expected) > 6 * float(se) + 1e-9:
        raise RuntimeError(f"jaxgfx.montecarlo.estimate_irradiance gives {float(est)} +- {float(se)}, "
                           f"the analytic irradiance is {expected}: one of them is wrong")
    std = _refs.linear_sky_uniform_std(n, base, grad)
    if abs(float(se) * 64 - std) > 0.1 * std + 1e-9:  # 4096 samples: se * sqrt(4096) is the std
        raise RuntimeError(f"jaxgfx.montecarlo.estimate_irradiance's spread {float(se) * 64} per sample, the "
                           f"analytic one {std}: one of them is wrong")


def build(rng: np.random.Generator, *, hidden: bool, seed: int) -> list[Case]:
    cases = []
    key_seed = int(rng.integers(0, 2**31 - 1))
    normals = [unit(rng), np.array([0.0, 0.0, -1.0]), unit(rng)]  # -z is the basis' awkward case
    mean_cos, mean_cos2 = _refs.uniform_hemisphere_moments()
    cases.append(Case(
        "sample_hemisphere.distribution", "sample_hemisphere", 2.0, [call(f32(n)) for n in normals],
        [{"normal": n, "mean_cos": mean_cos, "mean_cos2": mean_cos2, "cos_power": 1.0} for n in normals],
        {"kind": "hemisphere", "unit_atol": 1e-5, "z_max": 4.5}, mode="keys",
        keys={"seed": key_seed, "count": 4096}, tags=("monte-carlo",),
        description="unit directions, above the surface, uniform: E[cos] = 1/2, E[cos^2] = 1/3",
    ))
    calls, exp = [], []
    for _ in range(3):
        n = unit(rng)
        base = float(f32(rng.uniform(0.5, 2.0)))  # the float32 value the student receives
        grad = unit(rng) * rng.uniform(0, 0.5) * base  # keeps L = base + g . w > 0
        calls.append(call(f32(n), f32(base), f32(grad), n_samples=64))
        e = _refs.linear_sky_irradiance(f32(n), base, f32(grad))
        _cross_check_library(e, f32(n), base, f32(grad), seed)
        # A correct estimator's spread over keys (64 samples each): an answer without the
        # asked-for noise (the closed form itself) is not the estimator asked for.
        exp.append({"mean": np.float64(e), "std": np.float64(_refs.linear_sky_uniform_std(f32(n), base, f32(grad)) / 8)})
    # 512 keys x 64 samples: per-key standard deviation ~ 2 pi base / 8 -> standard error over
    # the keys ~ 0.012 base, 0.4% of E ~ pi base.
    cases.append(Case(
        "irradiance_mc.unbiased", "irradiance_mc", 2.5, calls, exp, {"kind": "ztest", "z_max": 4.5, "std_ratio": 4 / 3},
        mode="keys", keys={"seed": key_seed + 1, "count": 512}, tags=("monte-carlo",),
        description="the mean over keys equals pi base + (2 pi / 3) g . n",
    ))
    calls, exp = [], []
    for albedo, emission, depth in ((0.5, 1.0, 4), (float(f32(rng.uniform(0.6, 0.85))), float(f32(rng.uniform(0.5, 2))), 8)):
        calls.append(call(albedo=f32(albedo), emission=f32(emission), max_depth=depth))
        exp.append({"mean": np.float64(_refs.furnace_radiance(albedo, emission, depth))})
    # 8192 paths: throughput variance per bounce E[(2 rho cos)^2] = 4 rho^2 / 3, so the estimate's
    # standard deviation is ~Le; its standard error ~Le / 90, about 1% of the value ~3 Le.
    cases.append(Case(
        "furnace.unbiased", "furnace", 2.5, calls, exp, {"kind": "ztest", "z_max": 4.5}, mode="keys",
        keys={"seed": key_seed + 2, "count": 8192}, tags=("monte-carlo",),
        description="path tracing the furnace: mean Le (1 - rho^D) / (1 - rho)",
    ))
    cases.append(Case(
        "furnace.depth1", "furnace", 0.5, [call(albedo=f32(0.75), emission=f32(1.25), max_depth=1)],
        [{"mean": np.float64(_refs.furnace_radiance(0.75, 1.25, 1))}], {"kind": "ztest", "z_max": 4.5},
        mode="keys", keys={"seed": key_seed + 3, "count": 64}, tags=("monte-carlo",),
        description="max_depth = 1 sees only the emitter: exactly Le",
    ))
    # Answer keys: exam answers 2 (A emitted, B incoming, C scattered fraction, D cosine; the
    # reasons it is hard: L on both sides, no closed form, shadowing, choosing samples).
    terms, reasons = {"A": "a", "B": "b", "C": "c", "D": "d"}, frozenset({"A", "B", "C", "E"})
    term_calls, reason_calls = [call()], [call()]
    if hidden:  # the same meanings and statements under other letters
        question, terms = _quiz.relettered(rng, _quiz.TERM_CHOICES, terms)
        term_calls = [call(choices=question)]
        question, reasons = _quiz.relettered(rng, _quiz.DIFFICULTY_STATEMENTS, reasons)
        reason_calls = [call(statements=question)]
    cases.append(Case(
        "rendering_equation_terms.quiz", "rendering_equation_terms", 1.5, term_calls, [terms],
        {"kind": "choice", "partial": True}, tags=("concept",), description="terms A-D of the rendering equation",
    ))
    cases.append(Case(
        "why_hard.quiz", "why_hard", 1.0, reason_calls, [reasons], {"kind": "choice"},
        tags=("concept",), description="why the rendering equation is hard to solve",
    ))
    return cases
