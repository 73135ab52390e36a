"""Safe math: value and gradient at every singular point (CONTRIBUTING.md, code style 7)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgfx import _safe as S


def finite(x):
    return bool(jnp.all(jnp.isfinite(x)))


def test_norm_at_zero_and_away():
    assert float(S.safe_norm(jnp.zeros(3))) == 0.0
    g = jax.grad(lambda x: S.safe_norm(x))(jnp.zeros(3))
    assert finite(g) and np.allclose(g, 0)
    x = jnp.array([3.0, 4.0, 0.0])
    assert np.isclose(float(S.safe_norm(x)), 5.0)
    # d|x|/dx = x/|x| away from 0.
    assert np.allclose(jax.grad(S.safe_norm)(x), x / 5.0, atol=1e-7)


def test_normalize_zero_tiny_huge():
    assert np.allclose(S.safe_normalize(jnp.zeros(3)), 0)
    g = jax.jacobian(S.safe_normalize)(jnp.zeros(3))
    assert finite(g)
    # 1e-30 squared underflows to 0 in float32, 1e30 squared overflows: rescaling avoids both.
    for s in (1e-30, 1e30):
        v = S.safe_normalize(jnp.array([s, s, 0.0], jnp.float32))
        assert np.allclose(v, [2**-0.5, 2**-0.5, 0], atol=1e-6), v
    assert np.allclose(S.safe_normalize(jnp.zeros(3), fallback=jnp.array([0, 0, 1.0])), [0, 0, 1])


def test_div_sqrt_at_zero():
    assert float(S.safe_div(1.0, 0.0)) == 0.0
    gn, gd = jax.grad(lambda a, b: S.safe_div(a, b), argnums=(0, 1))(1.0, 0.0)
    assert finite(gn) and finite(gd)
    assert np.isclose(float(S.safe_div(3.0, 2.0)), 1.5)
    assert float(S.safe_sqrt(-1.0)) == 0.0 and float(jax.grad(S.safe_sqrt)(0.0)) == 0.0
    assert np.isclose(float(jax.grad(S.safe_sqrt)(4.0)), 0.25)  # 1 / (2 sqrt 4)


@pytest.mark.parametrize("f", [0.0, 0.5, 1.0, 10.0, 1e4])
def test_pow_phong_exponents(f):
    # Value: max(b, 0)^f, with 0^0 = 1; gradients in base and exponent finite at b = 0.
    for b in (0.0, -0.3, 1e-30, 0.5, 1.0):
        val = float(S.safe_pow(jnp.float32(b), jnp.float32(f)))
        expect = max(b, 0.0) ** f if not (b <= 0 and f == 0) else 1.0
        assert np.isclose(val, expect, rtol=1e-5, atol=1e-30), (b, f, val, expect)
        gb, gf = jax.grad(lambda bb, ff: S.safe_pow(bb, ff), argnums=(0, 1))(jnp.float32(b), jnp.float32(f))
        assert finite(gb) and finite(gf), (b, f, gb, gf)


def test_pow_gradient_matches_analytic():
    b, f = 0.7, 3.0
    gb, gf = jax.grad(lambda bb, ff: S.safe_pow(bb, ff), argnums=(0, 1))(b, f)
    assert np.isclose(float(gb), f * b ** (f - 1), rtol=1e-5)
    assert np.isclose(float(gf), b**f * np.log(b), rtol=1e-5)


def test_acos_log_at_domain_edges():
    for x in (-1.0, 1.0, 1.5):
        assert finite(S.safe_acos(x)) and finite(jax.grad(S.safe_acos)(x))
    assert np.isclose(float(S.safe_acos(0.0)), np.pi / 2)
    assert finite(S.safe_log(0.0)) and finite(jax.grad(S.safe_log)(0.0))
    assert np.isclose(float(S.safe_log(np.e)), 1.0)


@pytest.mark.parametrize("shape,axis", [((3,), -1), ((5, 4, 3), -1), ((2, 3, 7), 1), ((4, 2), 0), ((6, 5), -1)])
def test_axis_sum_and_max_equal_the_reductions(shape, axis):
    # Unrolled for axes of 1-4 components, jnp.sum/jnp.max beyond: the same values either way,
    # and the same gradients (sum: ones; max: the arg-max component).
    x = jnp.asarray(np.random.default_rng(0).normal(size=shape), jnp.float32)
    for keepdims in (False, True):
        s = S.axis_sum(x, axis, keepdims=keepdims)
        ref = jnp.sum(x, axis=axis, keepdims=keepdims)
        assert s.shape == ref.shape and np.allclose(s, ref, rtol=1e-6, atol=1e-6)
        m = S.axis_max(x, axis, keepdims=keepdims)
        assert np.array_equal(m, jnp.max(x, axis=axis, keepdims=keepdims))
    assert np.allclose(jax.grad(lambda v: S.axis_sum(v, axis).sum())(x), 1.0)
    g = jax.grad(lambda v: S.axis_max(v, axis).sum())(x)
    assert np.array_equal(g, jax.grad(lambda v: jnp.max(v, axis=axis).sum())(x))


def test_axis_sum_compiles_to_no_reduction_for_vectors():
    # The point of unrolling: a dot product of 3-vectors fuses as elementwise work, with no
    # reduce operation in the program.
    a = jnp.ones((64, 3))
    text = jax.jit(lambda a: S.axis_sum(a * a, -1)).lower(a).as_text()
    assert "reduce" not in text
    assert "reduce" in jax.jit(lambda a: jnp.sum(a * a, -1)).lower(a).as_text()
