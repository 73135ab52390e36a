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
"""

import jax
import jax.numpy as jnp
import numpy as np


def loop_beta(n):
    """Loop's neighbour weight beta(n) for an interior vertex of valence ``n`` (elementwise)."""
    n = jnp.asarray(n, jnp.result_type(float))
    return (5.0 / 8.0 - (3.0 / 8.0 + jnp.cos(2 * jnp.pi / n) / 4.0) ** 2) / n


def odd_vertex(a, b, c, d):
    """New vertex on the interior edge (a, b) with opposite vertices c, d (each (3,))."""
    a, b, c, d = (jnp.asarray(x) for x in (a, b, c, d))
    return 3.0 / 8.0 * (a + b) + 1.0 / 8.0 * (c + d)


def even_vertex(v, neighbours):
    """New position of the interior vertex ``v`` (3,) with its ring ``neighbours`` (n, 3)."""
    nb = jnp.asarray(neighbours)
    n = nb.shape[0]
    beta = loop_beta(n)
    return (1 - n * beta) * jnp.asarray(v) + beta * jnp.sum(nb, axis=0)


def boundary_odd(a, b):
    """New vertex on the boundary edge (a, b): its midpoint."""
    return 0.5 * (jnp.asarray(a) + jnp.asarray(b))


def boundary_even(v, b1, b2):
    """New position of the boundary vertex ``v`` with boundary neighbours ``b1``, ``b2``."""
    return 0.125 * jnp.asarray(b1) + 0.75 * jnp.asarray(v) + 0.125 * jnp.asarray(b2)


def subdivide(vertices, faces):
    """One Loop step of a manifold triangle mesh (closed or with boundary).

    Args:
      vertices: (V, 3) positions.
      faces: (F, 3) int vertex indices, counter-clockwise (numpy: the connectivity is not traced).
    Returns:
      (new_vertices, new_faces): (V + E, 3) positions (the V moved old vertices first, in their
      order, then one per edge in any order) and (4 F, 3) int32 faces.
    """
    v = jnp.asarray(vertices)
    f = np.asarray(faces, np.int64)
    nv, nf = v.shape[0], f.shape[0]
    half = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])  # slot-major half-edges
    opposite = np.concatenate([f[:, 2], f[:, 0], f[:, 1]])
    edges, edge_of = np.unique(np.sort(half, axis=1), axis=0, return_inverse=True)
    edge_of = edge_of.reshape(-1)
    ne = len(edges)
    boundary_edge = np.bincount(edge_of, minlength=ne) == 1
    a, b = edges[:, 0], edges[:, 1]

    src = np.concatenate([a, b])
    dst = np.concatenate([b, a])
    valence = np.bincount(src, minlength=nv)
    bmask = np.concatenate([boundary_edge, boundary_edge])
    is_boundary = np.bincount(src[bmask], minlength=nv) > 0
    n = np.maximum(valence, 1)
    beta = (5.0 / 8.0 - (3.0 / 8.0 + np.cos(2 * np.pi / n) / 4.0) ** 2) / n
    positions = _positions(v, a, b, opposite, edge_of, boundary_edge, src, dst, bmask, beta, valence,
                           is_boundary)
    e01, e12, e20 = (nv + edge_of[k * nf:(k + 1) * nf] for k in range(3))
    v0, v1, v2 = f[:, 0], f[:, 1], f[:, 2]
    new_faces = np.concatenate([
        np.stack([v0, e01, e20], 1), np.stack([e01, v1, e12], 1),
        np.stack([e20, e12, v2], 1), np.stack([e01, e12, e20], 1),
    ]).astype(np.int32)
    return positions, new_faces


@jax.jit
def _positions(v, a, b, opposite, edge_of, boundary_edge, src, dst, bmask, beta, valence, is_boundary):
    """The new positions from the (numpy) connectivity: one compiled program per mesh size."""
    ne, nv = boundary_edge.shape[0], v.shape[0]
    opp_sum = jax.ops.segment_sum(v[opposite], edge_of, num_segments=ne)
    interior_odd = 3.0 / 8.0 * (v[a] + v[b]) + 1.0 / 8.0 * opp_sum
    odd = jnp.where(boundary_edge[:, None], 0.5 * (v[a] + v[b]), interior_odd)
    nbr_sum = jax.ops.segment_sum(v[dst], src, num_segments=nv)
    # Boundary neighbours only: the masked sum over the same directed edges.
    bnd_sum = jax.ops.segment_sum(jnp.where(bmask[:, None], v[dst], 0.0), src, num_segments=nv)
    n = jnp.maximum(valence, 1).astype(v.dtype)
    interior_even = (1 - n * beta)[:, None] * v + beta[:, None] * nbr_sum
    even = jnp.where(is_boundary[:, None], 0.75 * v + 0.125 * bnd_sum, interior_even)
    even = jnp.where((valence == 0)[:, None], v, even)
    return jnp.concatenate([even, odd])
