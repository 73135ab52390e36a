"""Exercise 12: cardinal cubic splines (lecture notes 1).

A segment between p_i and p_{i+1} is a cubic f(t), t in [0, 1], with f(0) = p_i, f(1) = p_{i+1},
f'(0) = m_i and f'(1) = m_{i+1}, where the cardinal tangents are m_i = s (p_{i+1} - p_{i-1})
(s = 1/2: Catmull-Rom). In Hermite form

    f(t) = h00(t) p_i + h10(t) m_i + h01(t) p_{i+1} + h11(t) m_{i+1}
    h00 = 2t^3 - 3t^2 + 1,  h10 = t^3 - 2t^2 + t,  h01 = -2t^3 + 3t^2,  h11 = t^3 - t^2.

A curve through control points p_0 .. p_{N-1} has N - 3 segments: segment k (k = 0 .. N-4) runs
from p_{k+1} to p_{k+2} and uses p_k .. p_{k+3}. The global parameter u in [0, N-3] picks segment
k = floor(u) (the last segment for u = N - 3) and t = u - k; u outside the range is clamped.
"""

import jax.numpy as jnp


def hermite_basis(t):
    """The four Hermite functions (h00, h10, h01, h11) at ``t``, shape (4,) (or (..., 4))."""
    t = jnp.asarray(t, jnp.result_type(float))
    t2, t3 = t * t, t * t * t
    return jnp.stack([2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + t, -2 * t3 + 3 * t2, t3 - t2], axis=-1)


def cardinal_tangents(points, *, s):
    """Tangents m_i = s (p_{i+1} - p_{i-1}) at the interior points i = 1 .. N-2: shape (N-2, D)."""
    p = jnp.asarray(points)
    return s * (p[2:] - p[:-2])


def cardinal_segment(p0, p1, p2, p3, t, *, s):
    """The point at ``t`` (scalar in [0, 1]) of the segment from p1 to p2 with neighbours p0, p3."""
    p0, p1, p2, p3 = (jnp.asarray(x) for x in (p0, p1, p2, p3))
    h = hermite_basis(t)
    m1 = s * (p2 - p0)
    m2 = s * (p3 - p1)
    return h[0] * p1 + h[1] * m1 + h[2] * p2 + h[3] * m2


def cardinal_spline(points, u, *, s):
    """Points of the whole curve at parameters ``u`` (M,): shape (M, D) (see above)."""
    p = jnp.asarray(points)
    n_seg = p.shape[0] - 3
    u = jnp.clip(jnp.asarray(u, p.dtype), 0.0, float(n_seg))
    k = jnp.clip(jnp.floor(u), 0, n_seg - 1).astype(jnp.int32)
    t = u - k
    h = hermite_basis(t)  # (M, 4)
    p0, p1, p2, p3 = p[k], p[k + 1], p[k + 2], p[k + 3]
    m1 = s * (p2 - p0)
    m2 = s * (p3 - p1)
    return h[:, 0:1] * p1 + h[:, 1:2] * m1 + h[:, 2:3] * p2 + h[:, 3:4] * m2
