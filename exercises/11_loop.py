"""Exercise 11: Loop subdivision (Loop 1987; lecture notes 1).

One step splits every triangle into four, adding one new ("odd") vertex per edge, and moves the
old ("even") vertices. The new positions are fixed weighted averages (masks):

- odd vertex of an interior edge (a, b) whose two triangles have the opposite vertices c and d:
  3/8 (a + b) + 1/8 (c + d);
- odd vertex of a boundary edge (only one triangle): 1/2 (a + b);
- even interior vertex v of valence n (n neighbours v_i): (1 - n beta(n)) v + beta(n) sum v_i with
  beta(n) = (1/n) (5/8 - (3/8 + cos(2 pi / n) / 4)^2)   (beta(3) = 3/16, beta(6) = 1/16);
- even boundary vertex v with its two boundary neighbours b1, b2: 1/8 b1 + 3/4 v + 1/8 b2
  (the boundary becomes a cubic B-spline curve, independent of the interior).

Triangle (v0, v1, v2) with edge vertices e01, e12, e20 becomes (v0, e01, e20), (e01, v1, e12),
(e20, e12, v2) and (e01, e12, e20), keeping the orientation.

Graded tests (10 points; run ``jaxgfx grade`` to check your work):

- ``loop_beta``: loop_beta.values (1.5)
- ``odd_vertex``: odd_vertex.values (1.5)
- ``even_vertex``: even_vertex.values (1.5)
- ``boundary_odd``: boundary_odd.values (1)
- ``boundary_even``: boundary_even.values (1)
- ``subdivide``: subdivide.closed (2), subdivide.open (1.5)
"""

import jax  # noqa: F401 (for your solution)
import jax.numpy as jnp  # noqa: F401 (for your solution)
import numpy as np  # noqa: F401 (for your solution)


def loop_beta(n):
    """Loop's neighbour weight beta(n) for an interior vertex of valence ``n`` (elementwise)."""
    raise NotImplementedError('loop_beta: not implemented yet (see the docstring above)')


def odd_vertex(a, b, c, d):
    """New vertex on the interior edge (a, b) with opposite vertices c, d (each (3,))."""
    raise NotImplementedError('odd_vertex: not implemented yet (see the docstring above)')


def even_vertex(v, neighbours):
    """New position of the interior vertex ``v`` (3,) with its ring ``neighbours`` (n, 3)."""
    raise NotImplementedError('even_vertex: not implemented yet (see the docstring above)')


def boundary_odd(a, b):
    """New vertex on the boundary edge (a, b): its midpoint."""
    raise NotImplementedError('boundary_odd: not implemented yet (see the docstring above)')


def boundary_even(v, b1, b2):
    """New position of the boundary vertex ``v`` with boundary neighbours ``b1``, ``b2``."""
    raise NotImplementedError('boundary_even: not implemented yet (see the docstring above)')


def subdivide(vertices, faces):
    """One Loop step of a manifold triangle mesh (closed or with boundary).

    Args:
      vertices: (V, 3) positions.
      faces: (F, 3) int vertex indices, counter-clockwise (numpy: the connectivity is not traced).
    Returns:
      (new_vertices, new_faces): (V + E, 3) positions (the V moved old vertices first, in their
      order, then one per edge in any order) and (4 F, 3) int32 faces.
    """
    raise NotImplementedError('subdivide: not implemented yet (see the docstring above)')
