"""Loop subdivision of triangle meshes (Loop 1987), split into static topology and a JAX update.

One step splits every triangle into four and computes the new positions as a fixed linear map of
the old ones, ``new = S @ old``. ``S`` depends only on the connectivity, so it is built once, in
numpy, by :func:`loop_topology`; :func:`loop_apply` then evaluates it with one gather and one
``segment_sum``, which is jittable for a fixed topology and differentiable in the positions.

The rows of ``S`` (Loop 1987, the masks of his thesis, Section 3.2):

- odd (new, edge) vertex on an interior edge ``(a, b)`` with opposite vertices ``c, d``:
  ``3/8 (a + b) + 1/8 (c + d)``; on a boundary edge: ``1/2 (a + b)``.
- even (old) interior vertex ``v`` of valence ``n`` with neighbours ``v_i``:
  ``(1 - n beta(n)) v + beta(n) sum v_i``,
  ``beta(n) = (1/n) (5/8 - (3/8 + cos(2 pi / n) / 4)^2)``;
- even boundary vertex with boundary neighbours ``b_1, b_2``: ``1/8 b_1 + 3/4 v + 1/8 b_2``
  (the cubic B-spline rule, so the boundary is a B-spline curve that ignores the interior).

The limit positions (:func:`loop_limit_topology`, ``limit=True``) use the left eigenvector of the
local subdivision matrix for eigenvalue 1 (derived in docs/geometry.md; the same masks as Loop 1987
and Hoppe et al. 1994, "Piecewise smooth surface reconstruction", with ``omega(n) = 3 / (8 beta)``):

- interior: ``(1 - n chi) v + chi sum v_i`` with ``chi(n) = 1 / (3 / (8 beta(n)) + n)``
  (``n = 6``: ``1/2`` and ``1/12``);
- boundary: ``1/6 b_1 + 2/3 v + 1/6 b_2`` (the limit of the cubic B-spline at a knot).
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from .mesh import _as_faces, _split_children, edges_of

__all__ = [
    "LoopTopology",
    "loop_beta",
    "loop_limit_chi",
    "loop_topology",
    "loop_limit_topology",
    "loop_apply",
    "loop_subdivide",
    "loop_limit_positions",
]


def loop_beta(n: ArrayLike) -> np.ndarray:
    """Loop's (1987) neighbour weight for an interior vertex of valence ``n`` (float64, numpy).

    ``beta(n) = (1/n) (5/8 - (3/8 + cos(2 pi / n) / 4)^2)``; ``beta(3) = 3/16``, ``beta(6) = 1/16``.
    """
    n = np.asarray(n, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return (5.0 / 8.0 - (3.0 / 8.0 + np.cos(2.0 * np.pi / n) / 4.0) ** 2) / n


def loop_limit_chi(n: ArrayLike) -> np.ndarray:
    """Neighbour weight of the interior limit mask, ``chi(n) = 1 / (3 / (8 beta(n)) + n)``."""
    n = np.asarray(n, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return 1.0 / (3.0 / (8.0 * loop_beta(n)) + n)


class LoopTopology(eqx.Module):
    """The static part of one Loop step (or of the limit projection), as numpy arrays.

    The position map is ``out[rows[k]] += weights[k] * in[cols[k]]`` (a sparse ``S``, rows sorted).
    ``faces`` are the faces of the output mesh: the 1-to-4 split, in which edge ``e`` becomes
    vertex ``n_vertices + e`` (for a limit topology: the input faces, unchanged).
    """

    rows: Int[np.ndarray, " K"]
    cols: Int[np.ndarray, " K"]
    weights: Float[np.ndarray, " K"]
    faces: Int[np.ndarray, "F_out 3"]
    edges: Int[np.ndarray, "E 2"]
    valence: Int[np.ndarray, " V"]
    boundary_vertex: Bool[np.ndarray, " V"]
    boundary_edge: Bool[np.ndarray, " E"]
    n_vertices: int = eqx.field(static=True)
    n_out: int = eqx.field(static=True)


def _check_faces(faces: ArrayLike, n_vertices: int) -> np.ndarray:
    if isinstance(faces, jax.core.Tracer):
        raise ValueError(
            "faces must be concrete (numpy or a JAX array outside jit): the topology is static; "
            "build it with loop_topology(faces, n_vertices) outside the traced function"
        )
    f = _as_faces(faces)
    if isinstance(n_vertices, bool) or not isinstance(n_vertices, (int, np.integer)):
        raise ValueError(f"n_vertices must be an int, got {n_vertices!r}")
    if n_vertices < 0:
        raise ValueError(f"n_vertices must be >= 0, got {n_vertices}")
    bad = np.flatnonzero(np.any((f < 0) | (f >= n_vertices), axis=1))
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"faces[{i}] = {f[i].tolist()} has a vertex index outside [0, {n_vertices}) "
            f"({bad.size} such faces); indices are 0-based into vertices"
        )
    rep = np.flatnonzero((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0]))
    if rep.size:
        i = int(rep[0])
        raise ValueError(
            f"faces[{i}] = {f[i].tolist()} repeats a vertex; remove degenerate faces before "
            "subdividing"
        )
    return f


def _adjacency(f: np.ndarray, n_vertices: int):
    """Edges, edge-face counts, valences and boundary flags; refuses non-manifold input."""
    edges, face_edge = edges_of(f)
    count = np.bincount(face_edge.ravel(), minlength=len(edges))
    if np.any(count > 2):
        e = int(np.flatnonzero(count > 2)[0])
        owners = np.flatnonzero(np.any(face_edge == e, axis=1)).tolist()
        raise ValueError(
            f"faces: edge ({edges[e, 0]}, {edges[e, 1]}) is shared by {count[e]} faces {owners}; "
            "Loop subdivision needs a manifold mesh (every edge in one or two faces)"
        )
    boundary_edge = count == 1
    valence = np.bincount(edges.ravel(), minlength=n_vertices)
    n_boundary = np.bincount(edges[boundary_edge].ravel(), minlength=n_vertices)
    if np.any((n_boundary != 0) & (n_boundary != 2)):
        v = int(np.flatnonzero((n_boundary != 0) & (n_boundary != 2))[0])
        raise ValueError(
            f"faces: vertex {v} lies on {n_boundary[v]} boundary edges (non-manifold vertex, e.g. "
            "two fans touching at a point); Loop's boundary rule needs exactly two"
        )
    return edges, face_edge, boundary_edge, valence, n_boundary > 0


def _even_entries(edges, boundary_edge, valence, boundary_vertex, self_interior, self_boundary,
                  nbr_interior, nbr_boundary):  # fmt: skip
    """Rows for the old vertices: a self weight and one weight per (directed) edge neighbour."""
    n_v = len(valence)
    isolated = valence == 0
    w_self = np.where(isolated, 1.0, np.where(boundary_vertex, self_boundary, self_interior))
    src = np.concatenate([edges[:, 0], edges[:, 1]])  # row (the vertex being moved)
    dst = np.concatenate([edges[:, 1], edges[:, 0]])  # column (its neighbour)
    on_boundary = np.concatenate([boundary_edge, boundary_edge])
    w_nbr = np.where(
        boundary_vertex[src], np.where(on_boundary, nbr_boundary, 0.0), nbr_interior[src]
    )
    keep = w_nbr != 0.0
    rows = np.concatenate([np.arange(n_v), src[keep]])
    cols = np.concatenate([np.arange(n_v), dst[keep]])
    return rows, cols, np.concatenate([w_self, w_nbr[keep]])


def _sorted(rows, cols, weights):
    order = np.argsort(rows, kind="stable")
    return rows[order].astype(np.int32), cols[order].astype(np.int32), weights[order]


def loop_topology(faces: Int[ArrayLike, "F 3"], n_vertices: int) -> LoopTopology:
    """Everything about one Loop step that does not depend on positions (numpy, computed once).

    Raises ``ValueError`` for indices outside ``[0, n_vertices)``, faces that repeat a vertex, an
    edge shared by 3 or more faces, or a vertex on more than two boundary edges.
    """
    f = _check_faces(faces, n_vertices)
    edges, face_edge, boundary_edge, valence, boundary_vertex = _adjacency(f, n_vertices)
    n_e = len(edges)

    # Odd vertices: the two endpoints of each edge, then the vertex opposite each half-edge.
    e_ids = np.arange(n_e)
    rows_odd = [n_vertices + e_ids, n_vertices + e_ids]
    cols_odd = [edges[:, 0], edges[:, 1]]
    w_end = np.where(boundary_edge, 0.5, 3.0 / 8.0)
    w_odd = [w_end, w_end]
    half_edge = face_edge.ravel()  # half-edge (f, k) runs f[k] -> f[k+1]; its opposite is f[k+2]
    opposite = np.roll(f, -2, axis=1).ravel()
    interior = ~boundary_edge[half_edge]
    rows_odd.append(n_vertices + half_edge[interior])
    cols_odd.append(opposite[interior])
    w_odd.append(np.full(int(interior.sum()), 1.0 / 8.0))

    beta = np.where(valence > 0, loop_beta(np.maximum(valence, 1)), 0.0)
    rows_even, cols_even, w_even = _even_entries(
        edges, boundary_edge, valence, boundary_vertex,
        self_interior=1.0 - valence * beta, self_boundary=3.0 / 4.0,
        nbr_interior=beta, nbr_boundary=1.0 / 8.0,
    )  # fmt: skip
    rows, cols, weights = _sorted(
        np.concatenate([rows_even, *rows_odd]),
        np.concatenate([cols_even, *cols_odd]),
        np.concatenate([w_even, *w_odd]),
    )
    return LoopTopology(
        rows=rows,
        cols=cols,
        weights=weights,
        faces=_split_children(f, face_edge, n_vertices).astype(np.int32),
        edges=edges.astype(np.int32),
        valence=valence.astype(np.int32),
        boundary_vertex=boundary_vertex,
        boundary_edge=boundary_edge,
        n_vertices=int(n_vertices),
        n_out=int(n_vertices + n_e),
    )


def loop_limit_topology(faces: Int[ArrayLike, "F 3"], n_vertices: int) -> LoopTopology:
    """The map from a mesh's control points to their positions on the Loop limit surface.

    Interior: ``(1 - n chi) v + chi sum v_i``, ``chi = 1 / (3 / (8 beta) + n)``; boundary:
    ``1/6, 2/3, 1/6``; vertices in no face stay. ``faces`` of the result are the input faces.
    """
    f = _check_faces(faces, n_vertices)
    edges, _, boundary_edge, valence, boundary_vertex = _adjacency(f, n_vertices)
    chi = np.where(valence > 0, loop_limit_chi(np.maximum(valence, 1)), 0.0)
    rows, cols, weights = _sorted(
        *_even_entries(
            edges, boundary_edge, valence, boundary_vertex,
            self_interior=1.0 - valence * chi, self_boundary=2.0 / 3.0,
            nbr_interior=chi, nbr_boundary=1.0 / 6.0,
        )
    )  # fmt: skip
    return LoopTopology(
        rows=rows,
        cols=cols,
        weights=weights,
        faces=f.astype(np.int32),
        edges=edges.astype(np.int32),
        valence=valence.astype(np.int32),
        boundary_vertex=boundary_vertex,
        boundary_edge=boundary_edge,
        n_vertices=int(n_vertices),
        n_out=int(n_vertices),
    )


def loop_apply(vertices: Float[ArrayLike, "V 3"], topo: LoopTopology) -> Float[Array, "V_out 3"]:
    """New positions ``S @ vertices`` for a topology from :func:`loop_topology` (pure JAX).

    Linear in ``vertices``, so ``jax.grad`` flows through it; jit it with ``topo`` closed over or
    passed as an argument. Vertices may have any trailing width (``(V, D)``), e.g. colours.
    """
    v = jnp.asarray(vertices)
    if not jnp.issubdtype(v.dtype, jnp.floating):
        v = v.astype(jnp.float32)
    if v.ndim != 2 or v.shape[0] != topo.n_vertices:
        raise ValueError(
            f"vertices must have shape ({topo.n_vertices}, D) to match the topology, got {v.shape}"
        )
    return _apply_stencil(
        v, jnp.asarray(topo.rows), jnp.asarray(topo.cols), jnp.asarray(topo.weights), topo.n_out
    )


@functools.partial(jax.jit, static_argnums=4)
def _apply_stencil(v: Array, rows: Array, cols: Array, weights: Array, n_out: int) -> Array:
    # One compiled gather + multiply + segment_sum (eager dispatch would compile each op apart).
    gathered = weights.astype(v.dtype)[:, None] * v[cols]
    return jax.ops.segment_sum(gathered, rows, num_segments=n_out, indices_are_sorted=True)


def _check_vertices(vertices: ArrayLike) -> Array:
    if isinstance(vertices, jax.core.Tracer):
        v = vertices
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"vertices must have shape (V, 3), got {v.shape}")
        # Inside jit the values are unknown until run time: a checked error instead of NaN output.
        return eqx.error_if(v, ~jnp.all(jnp.isfinite(v)), "vertices contain NaN or inf")
    vn = np.asarray(vertices)
    if vn.ndim != 2 or vn.shape[1] != 3:
        raise ValueError(f"vertices must have shape (V, 3), got {vn.shape}")
    bad = np.flatnonzero(~np.all(np.isfinite(vn), axis=1))
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"vertices[{i}] = {vn[i].tolist()} is not finite ({bad.size} such vertices); "
            "subdivision would spread the NaN/inf to its neighbours"
        )
    return jnp.asarray(vertices)


def loop_subdivide(
    vertices: Float[ArrayLike, "V 3"],
    faces: Int[ArrayLike, "F 3"],
    *,
    iterations: int = 1,
    limit: bool = False,
) -> tuple[Float[Array, "V_out 3"], Int[np.ndarray, "F_out 3"]]:
    """Loop-subdivide a triangle mesh ``iterations`` times (closed or with boundary).

    ``faces`` must be concrete (the topology is computed in numpy); ``vertices`` may be traced.
    With ``limit=True`` the final vertices are moved onto the limit surface
    (:func:`loop_limit_topology`). Returns ``(vertices, faces)``: a JAX array with
    ``V + E_1 + ...`` rows (old vertices first, then one per edge of each level) and numpy int32
    faces, ``4**iterations * F`` of them.
    """
    if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)):
        raise ValueError(f"iterations must be an int >= 0, got {iterations!r}")
    if iterations < 0:
        raise ValueError(f"iterations must be >= 0, got {iterations}")
    v = _check_vertices(vertices)
    f = _check_faces(faces, v.shape[0])
    for _ in range(iterations):
        topo = loop_topology(f, v.shape[0])
        v, f = loop_apply(v, topo), topo.faces
    if limit:
        v = loop_apply(v, loop_limit_topology(f, v.shape[0]))
    return v, f.astype(np.int32)


def loop_limit_positions(
    vertices: Float[ArrayLike, "V 3"], faces: Int[ArrayLike, "F 3"]
) -> Float[Array, "V 3"]:
    """Positions on the Loop limit surface of a control mesh's vertices (no subdivision)."""
    v = _check_vertices(vertices)
    return loop_apply(v, loop_limit_topology(faces, v.shape[0]))
