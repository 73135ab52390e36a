"""Cardinal cubic splines (lecture notes 1): evaluation, derivative, end handling, arc length.

Segment ``k`` of a curve through control points ``p[0..N-1]`` runs from ``p[k+1]`` (at ``t = 0``)
to ``p[k+2]`` (at ``t = 1``), with tangents ``f'(0) = s (p[k+2] - p[k])`` and
``f'(1) = s (p[k+3] - p[k+1])``. The global parameter is ``u = k + t``, so ``u`` in ``[0, N-3]``
covers the ``N - 3`` interior segments; ``s = 1/2`` is Catmull-Rom, ``s = 0`` gives zero tangents
(each segment eases in and out), larger ``s`` swings wider.

In Hermite form ``f(t) = h00 p1 + h10 m1 + h01 p2 + h11 m2`` with ``h00 = 2t^3 - 3t^2 + 1``,
``h10 = t^3 - 2t^2 + t``, ``h01 = -2t^3 + 3t^2``, ``h11 = t^3 - t^2``. Substituting the tangents,
``f(t) = [1, t, t^2, t^3] M [p0, p1, p2, p3]^T`` with the cardinal basis matrix
(see :func:`cardinal_basis_matrix`)::

        [  0     1      0      0 ]
    M = [ -s     0      s      0 ]
        [ 2s   s - 3  3 - 2s  -s ]
        [ -s   2 - s  s - 2    s ]

Outside ``[0, N-3]`` the parameter is clamped, so the curve stops at ``p[1]`` and ``p[N-2]``.
:func:`pad_ends` adds reflected end points ``2 p[0] - p[1]`` and ``2 p[N-1] - p[N-2]`` so that a
curve can pass through every given point; :func:`wrap_closed` makes a closed loop.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._safe import safe_norm

__all__ = [
    "cardinal_basis_matrix",
    "cardinal_spline",
    "cardinal_spline_derivative",
    "pad_ends",
    "wrap_closed",
    "arc_length_parameters",
    "arc_length_samples",
]


def cardinal_basis_matrix(s: float | ArrayLike = 0.5) -> Float[Array, "4 4"]:
    """The 4x4 matrix ``M`` of ``f(t) = [1, t, t^2, t^3] M [p_{k}, p_{k+1}, p_{k+2}, p_{k+3}]^T``."""
    s = jnp.asarray(s)
    if not jnp.issubdtype(s.dtype, jnp.floating):
        s = s.astype(jnp.float32)
    one, zero = jnp.ones_like(s), jnp.zeros_like(s)
    return jnp.stack(
        [
            jnp.stack([zero, one, zero, zero]),
            jnp.stack([-s, zero, s, zero]),
            jnp.stack([2 * s, s - 3, 3 - 2 * s, -s]),
            jnp.stack([-s, 2 - s, s - 2, s]),
        ]
    )


def _check_points(points: ArrayLike, least: int = 4) -> Array:
    p = jnp.asarray(points)
    if p.ndim != 2:
        raise ValueError(f"points must have shape (N, D), got {p.shape}")
    if p.shape[0] < least:
        raise ValueError(
            f"points needs at least {least} control points, got {p.shape[0]}; "
            "pad_ends(points) turns 2 or 3 points into a usable curve"
        )
    if not jnp.issubdtype(p.dtype, jnp.floating):
        p = p.astype(jnp.float32)
    return p


def _tension(s: float | ArrayLike, dtype) -> Array:
    s = jnp.asarray(s, dtype)
    if s.ndim != 0:
        # One tension for the whole curve; an array would fail inside the basis einsum.
        raise ValueError(f"s must be a scalar tension, got shape {s.shape}; for several tensions "
                         "use jax.vmap over s")
    return s


def _segment(points: Array, u: ArrayLike) -> tuple[Array, Array, Array]:
    """Clamped ``u`` split into segment index ``k`` in ``[0, N-4]`` and local ``t`` in ``[0, 1]``."""
    n_seg = points.shape[0] - 3
    u = jnp.asarray(u, points.dtype)
    u = jnp.clip(u, 0.0, float(n_seg))
    # floor has zero derivative, so dt/du = 1 and gradients in u flow through t.
    k = jnp.clip(jnp.floor(u), 0, n_seg - 1).astype(jnp.int32)
    t = u - k.astype(points.dtype)
    window = points[k[..., None] + jnp.arange(4)]  # (..., 4, D): p[k], ..., p[k+3]
    return window, t, k


def cardinal_spline(
    points: Float[ArrayLike, "N D"],
    u: Float[ArrayLike, "..."],
    *,
    s: float | ArrayLike = 0.5,
) -> Float[Array, "... D"]:
    """Points on the cardinal cubic spline with tension parameter ``s`` at parameters ``u``.

    ``u`` has any shape; ``u = k + t`` evaluates segment ``k`` (from ``points[k+1]`` to
    ``points[k+2]``) at ``t``, and is clamped to ``[0, N-3]``. Differentiable in ``points``, ``u``
    and ``s``. Needs ``N >= 4``.
    """
    p = _check_points(points)
    return _evaluate(p, jnp.asarray(u, p.dtype), _tension(s, p.dtype), False)


@functools.partial(jax.jit, static_argnums=3)
def _evaluate(p: Array, u: Array, s: Array, derivative: bool) -> Array:
    # One compiled program per shape (eager dispatch would compile each small op separately).
    window, t, _ = _segment(p, u)
    m = cardinal_basis_matrix(s)
    if derivative:
        powers = jnp.stack([jnp.zeros_like(t), jnp.ones_like(t), 2 * t, 3 * t * t], axis=-1)
    else:
        powers = jnp.stack([jnp.ones_like(t), t, t * t, t * t * t], axis=-1)  # (..., 4)
    return jnp.einsum("...i,ij,...jd->...d", powers, m, window)


def cardinal_spline_derivative(
    points: Float[ArrayLike, "N D"],
    u: Float[ArrayLike, "..."],
    *,
    s: float | ArrayLike = 0.5,
) -> Float[Array, "... D"]:
    """``df/du`` of :func:`cardinal_spline` (``u = k + t``, so ``df/du = df/dt``).

    Outside ``[0, N-3]`` it returns the tangent at the clamped end, not the zero derivative of the
    clamped (constant) curve, so that it can orient things placed at the ends.
    """
    p = _check_points(points)
    return _evaluate(p, jnp.asarray(u, p.dtype), _tension(s, p.dtype), True)


def pad_ends(points: Float[ArrayLike, "N D"]) -> Float[Array, "N+2 D"]:
    """Add reflected end points ``2 p[0] - p[1]`` before and ``2 p[-1] - p[-2]`` after.

    With the padded points, ``u`` in ``[0, N-1]`` runs through all ``N`` original points (``u = i``
    is ``points[i]``), and the end tangents are ``s (p[1] - (2 p[0] - p[1])) = 2 s (p[1] - p[0])``.
    """
    p = _check_points(points, least=2)
    return jnp.concatenate([2 * p[:1] - p[1:2], p, 2 * p[-1:] - p[-2:-1]])


def wrap_closed(points: Float[ArrayLike, "N D"]) -> Float[Array, "N+3 D"]:
    """Control points for a closed loop: ``[p[-1], p[0], ..., p[N-1], p[0], p[1]]``.

    ``u`` in ``[0, N]`` then goes once round, ``u = i`` at ``points[i]``, C1 everywhere, including
    where it closes.
    """
    p = _check_points(points, least=3)
    return jnp.concatenate([p[-1:], p, p[:2]])


def arc_length_parameters(
    points: Float[ArrayLike, "N D"],
    n: int,
    *,
    s: float | ArrayLike = 0.5,
    table_size: int = 256,
) -> Float[Array, " n"]:
    """``n`` parameters ``u`` equally spaced in arc length along ``u`` in ``[0, N-3]``.

    Builds a table of the curve at ``table_size`` points per segment, accumulates chord lengths
    (arc length to a relative error ``O(h^2)``, ``h = 1 / table_size``), and inverts it by linear
    interpolation. The first and last parameters are exactly ``0`` and ``N-3``.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
        raise ValueError(f"n must be an integer >= 2, got {n!r}")
    if isinstance(table_size, bool) or not isinstance(table_size, (int, np.integer)):
        raise ValueError(f"table_size must be an int >= 1, got {table_size!r}")
    if table_size < 1:
        raise ValueError(f"table_size must be >= 1, got {table_size}")
    p = _check_points(points)
    return _arc_length_parameters(p, _tension(s, p.dtype), n, table_size)


@functools.partial(jax.jit, static_argnums=(2, 3))
def _arc_length_parameters(p: Array, s: Array, n: int, table_size: int) -> Array:
    n_seg = p.shape[0] - 3
    u_table = jnp.linspace(0.0, float(n_seg), n_seg * table_size + 1, dtype=p.dtype)
    xyz = _evaluate(p, u_table, s, False)
    chord = safe_norm(jnp.diff(xyz, axis=0))  # safe: repeated points give zero-length chords
    length = jnp.concatenate([jnp.zeros((1,), p.dtype), jnp.cumsum(chord)])
    target = jnp.linspace(0.0, 1.0, n, dtype=p.dtype) * length[-1]
    return jnp.interp(target, length, u_table)


def arc_length_samples(
    points: Float[ArrayLike, "N D"],
    n: int,
    *,
    s: float | ArrayLike = 0.5,
    table_size: int = 256,
) -> Float[Array, "n D"]:
    """``n`` points on the curve equally spaced in arc length (see :func:`arc_length_parameters`)."""
    return cardinal_spline(
        points, arc_length_parameters(points, n, s=s, table_size=table_size), s=s
    )
