"""Safe math: functions whose value *and* gradient stay finite at their singular points.

Every function here uses the "double where" idiom (see the JAX FAQ, "gradients contain NaN where
using where"): the unsafe operation is first fed a harmless input where the true input is singular,
and the result is then selected. A single ``jnp.where`` is not enough, because the gradient of the
branch that was not selected is still computed and multiplied by zero, and ``0 * inf = nan``.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

__all__ = [
    "safe_norm",
    "safe_normalize",
    "safe_div",
    "safe_sqrt",
    "safe_pow",
    "safe_acos",
    "safe_log",
]


def _tiny(x: Array) -> Array:
    return jnp.asarray(jnp.finfo(x.dtype).tiny, x.dtype)


def _short_axis(op, reduce, x: ArrayLike, axis: int, keepdims: bool) -> Array:
    """``reduce(x, axis)``, computed for a short axis (1 to 4 components) by folding ``op`` over
    the components as elementwise operations. XLA on the CPU emits a reduction over a minor
    axis of 3 as a reduce loop of its own, which splits the elementwise fusion around it and
    writes the intermediates to memory; slices and adds stay inside one fused loop, so the
    shading around them stays one loop too."""
    x = jnp.asarray(x)
    n = x.shape[axis] if x.ndim else 0
    if not 1 <= n <= 4:
        return reduce(x, axis=axis, keepdims=keepdims)
    return functools.reduce(op, [jax.lax.index_in_dim(x, i, axis, keepdims=keepdims) for i in range(n)])


def axis_sum(x: ArrayLike, axis: int = -1, keepdims: bool = False) -> Array:
    """``jnp.sum(x, axis)``, unrolled for short axes (3-vectors): same value, faster on the CPU."""
    return _short_axis(jnp.add, jnp.sum, x, axis, keepdims)


def axis_max(x: ArrayLike, axis: int = -1, keepdims: bool = False) -> Array:
    """``jnp.max(x, axis)``, unrolled for short axes like :func:`axis_sum`."""
    return _short_axis(jnp.maximum, jnp.max, x, axis, keepdims)


def safe_norm(
    x: Float[ArrayLike, "... n"], *, axis: int = -1, keepdims: bool = False
) -> Float[Array, "..."]:
    """Euclidean norm with gradient 0 (not NaN) at x = 0.

    ``jnp.linalg.norm`` has gradient x / |x|, which is 0/0 at the origin.
    """
    x = jnp.asarray(x)
    sq = axis_sum(x * x, axis=axis, keepdims=keepdims)
    is_zero = sq <= _tiny(sq)
    # Inner where: sqrt never sees 0, so its derivative 1/(2 sqrt) stays finite.
    return jnp.where(is_zero, 0.0, jnp.sqrt(jnp.where(is_zero, 1.0, sq)))


def safe_normalize(
    x: Float[ArrayLike, "... n"], *, axis: int = -1, fallback: ArrayLike | None = None
) -> Float[Array, "... n"]:
    """``x / |x|``; at x = 0 returns ``fallback`` (zeros by default) with a finite gradient.

    The norm is also rescaled by the largest component first, so vectors of size 1e-30 or 1e30
    normalise correctly in float32 instead of underflowing or overflowing in ``x*x``.
    """
    x = jnp.asarray(x)
    # x / |x| does not depend on the scale, so its gradient is stopped: exact, and it keeps the
    # max reduction's tie-splitting out of the backward pass (with it, XLA's algebraic
    # simplifier turned jit(grad(render)) of a sphere scene into NaN on the CPU; the eager
    # evaluation of the same jaxpr is finite: the stability case gradient_inside_jit_is_finite_raytrace).
    scale = jax.lax.stop_gradient(axis_max(jnp.abs(x), axis=axis, keepdims=True))
    is_zero = scale <= _tiny(scale)
    safe_scale = jnp.where(is_zero, 1.0, scale)
    y = x / safe_scale
    # y has a component of magnitude 1 unless x = 0, so the sum is >= 1 there; the inner where
    # keeps sqrt's derivative finite in the zero case, the outer one selects the fallback.
    sq = axis_sum(y * y, axis=axis, keepdims=True)
    out = y / jnp.sqrt(jnp.where(is_zero, 1.0, sq))
    if fallback is None:
        fallback = jnp.zeros_like(x)
    return jnp.where(is_zero, jnp.broadcast_to(jnp.asarray(fallback, x.dtype), x.shape), out)


def safe_div(
    num: Float[ArrayLike, "..."], den: Float[ArrayLike, "..."], *, fallback: float = 0.0
) -> Float[Array, "..."]:
    """``num / den``, ``fallback`` where ``den == 0``, with finite gradients in both."""
    num = jnp.asarray(num)
    den = jnp.asarray(den)
    is_zero = den == 0
    # Inner where keeps d(num/den)/d(den) = -num/den^2 away from 1/0.
    return jnp.where(is_zero, fallback, num / jnp.where(is_zero, 1.0, den))


def safe_sqrt(x: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
    """``sqrt(max(x, 0))`` with gradient 0 (not inf) at and below 0."""
    x = jnp.asarray(x)
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def safe_pow(base: Float[ArrayLike, "..."], exponent: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
    """``max(base, 0) ** exponent`` for exponent >= 0, finite in value and gradient everywhere.

    The Phong term ``max(0, v.r)^f`` needs this: ``0**f`` has gradient ``f 0**(f-1)`` (inf for
    f < 1) in the base and ``0**f log 0`` (nan) in the exponent. We compute ``exp(f log b)`` for
    b > 0 and define the value as ``0**f`` (1 when f = 0, else 0) with zero gradient elsewhere.
    Very large exponents (1e4) are fine: ``exp`` of a large negative number is 0, not NaN.
    """
    base = jnp.asarray(base)
    exponent = jnp.asarray(exponent, base.dtype)
    pos = base > 0
    safe_base = jnp.where(pos, base, 1.0)
    value = jnp.exp(exponent * jnp.log(safe_base))
    zero_value = jnp.where(exponent == 0, 1.0, 0.0).astype(base.dtype)
    return jnp.where(pos, value, zero_value)


def safe_acos(x: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
    """``arccos`` of x clipped to [-1, 1], with a finite gradient at +-1 (where it is infinite).

    The derivative -1/sqrt(1 - x^2) is replaced by its value at the nearest float inside the domain.
    """
    x = jnp.asarray(x)
    one = jnp.asarray(1.0, x.dtype)
    limit = jnp.nextafter(one, jnp.zeros_like(one))
    return jnp.arccos(jnp.clip(x, -limit, limit))


def safe_log(x: Float[ArrayLike, "..."], *, floor: float | None = None) -> Float[Array, "..."]:
    """``log(max(x, floor))``; ``floor`` defaults to the smallest normal float of x's dtype."""
    x = jnp.asarray(x)
    f = _tiny(x) if floor is None else jnp.asarray(floor, x.dtype)
    ok = x > f
    return jnp.where(ok, jnp.log(jnp.where(ok, x, 1.0)), jnp.log(f))
