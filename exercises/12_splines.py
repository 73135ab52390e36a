"""Exercise 12: cardinal cubic splines (lecture notes 1).

A segment between p_i and p_{i+1} is a cubic f(t), t in [0, 1], with f(0) = p_i, f(1) = p_{i+1},
f'(0) = m_i and f'(1) = m_{i+1}, where the cardinal tangents are m_i = s (p_{i+1} - p_{i-1})
(s = 1/2: Catmull-Rom). In Hermite form

    f(t) = h00(t) p_i + h10(t) m_i + h01(t) p_{i+1} + h11(t) m_{i+1}
    h00 = 2t^3 - 3t^2 + 1,  h10 = t^3 - 2t^2 + t,  h01 = -2t^3 + 3t^2,  h11 = t^3 - t^2.

A curve through control points p_0 .. p_{N-1} has N - 3 segments: segment k (k = 0 .. N-4) runs
from p_{k+1} to p_{k+2} and uses p_k .. p_{k+3}. The global parameter u in [0, N-3] picks segment
k = floor(u) (the last segment for u = N - 3) and t = u - k; u outside the range is clamped.

Graded tests (8.5 points; run ``jaxgfx grade`` to check your work):

- ``hermite_basis``: hermite_basis.values (1.5)
- ``cardinal_tangents``: cardinal_tangents.values (1.5)
- ``cardinal_segment``: cardinal_segment.values (2)
- ``cardinal_spline``: cardinal_spline.values (2), cardinal_spline.interpolates (1), cardinal_spline.jit (0.5)
"""

import jax.numpy as jnp  # noqa: F401 (for your solution)


def hermite_basis(t):
    """The four Hermite functions (h00, h10, h01, h11) at ``t``, shape (4,) (or (..., 4))."""
    raise NotImplementedError('hermite_basis: not implemented yet (see the docstring above)')


def cardinal_tangents(points, *, s):
    """Tangents m_i = s (p_{i+1} - p_{i-1}) at the interior points i = 1 .. N-2: shape (N-2, D)."""
    raise NotImplementedError('cardinal_tangents: not implemented yet (see the docstring above)')


def cardinal_segment(p0, p1, p2, p3, t, *, s):
    """The point at ``t`` (scalar in [0, 1]) of the segment from p1 to p2 with neighbours p0, p3."""
    raise NotImplementedError('cardinal_segment: not implemented yet (see the docstring above)')


def cardinal_spline(points, u, *, s):
    """Points of the whole curve at parameters ``u`` (M,): shape (M, D) (see above)."""
    raise NotImplementedError('cardinal_spline: not implemented yet (see the docstring above)')
