"""Triangle meshes: generators, face and vertex normals, and validation.

Conventions, shared by every function here:

- ``vertices`` is ``(V, 3)`` float, ``faces`` is ``(F, 3)`` integer indices into ``vertices``.
- Faces are counter-clockwise seen from outside, so ``cross(b - a, c - a)`` points outwards.
- Generators return numpy arrays (``float64`` vertices, ``int32`` faces): a mesh's topology is
  static, integer data; convert with ``jnp.asarray`` when positions should be traced.
  The JAX functions (``face_normals``, ``vertex_normals``) accept numpy or JAX arrays.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int

from .._safe import safe_norm, safe_normalize

__all__ = [
    "icosphere",
    "uv_sphere",
    "plane_mesh",
    "cube",
    "face_normals",
    "vertex_normals",
    "corner_normals",
    "face_areas",
    "edges_of",
    "face_adjacency",
    "euler_characteristic",
    "validate_mesh",
    "MeshReport",
]


# --------------------------------------------------------------------------------------------
# Shared numpy helpers (static topology)
# --------------------------------------------------------------------------------------------


def _as_faces(faces: ArrayLike, *, name: str = "faces") -> np.ndarray:
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"{name} must have shape (F, 3) (triangles), got {f.shape}")
    if f.size and not np.issubdtype(f.dtype, np.integer):
        if not np.all(np.equal(np.mod(f, 1), 0)):
            raise ValueError(f"{name} must hold integer vertex indices, got dtype {f.dtype}")
    return f.astype(np.int64)


def _as_vertices(vertices: ArrayLike, *, name: str = "vertices") -> np.ndarray:
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"{name} must have shape (V, 3), got {v.shape}")
    return v


def edges_of(faces: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Unique undirected edges of a triangle mesh.

    Returns ``(edges, face_edge)``: ``edges`` is ``(E, 2)`` int64 with ``edges[:, 0] < edges[:, 1]``,
    sorted lexicographically; ``face_edge`` is ``(F, 3)`` with ``face_edge[f, k]`` the index of the
    edge from corner ``k`` to corner ``k+1 (mod 3)`` of face ``f``.
    """
    f = _as_faces(faces)
    half = np.stack([f, np.roll(f, -1, axis=1)], axis=-1).reshape(
        -1, 2
    )  # (3F, 2): (a,b),(b,c),(c,a)
    und = np.sort(half, axis=1)
    edges, inverse = np.unique(und, axis=0, return_inverse=True)
    return edges.reshape(-1, 2), inverse.reshape(f.shape)


def _split_children(faces: np.ndarray, face_edge: np.ndarray, n_vertices: int) -> np.ndarray:
    """Faces of a 1-to-4 split in which edge ``e`` becomes vertex ``n_vertices + e``.

    Corner order is kept, so each child has its parent's orientation:
    ``(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)``; the children of face ``f`` are rows
    ``4f .. 4f+3``.
    """
    a, b, c = faces[:, 0], faces[:, 1], faces[:, 2]
    ab, bc, ca = (n_vertices + face_edge[:, k] for k in range(3))
    children = np.stack(
        [
            np.stack([a, ab, ca], 1),
            np.stack([b, bc, ab], 1),
            np.stack([c, ca, bc], 1),
            np.stack([ab, bc, ca], 1),
        ],
        axis=1,
    )
    return children.reshape(-1, 3)


def _midpoint_split(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """One 1-to-4 split: returns ``(edges, new_faces)``; edge ``e`` becomes vertex ``n_vertices + e``."""
    edges, face_edge = edges_of(faces)
    return edges, _split_children(faces, face_edge, n_vertices)


def _orient_outward(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Flip faces of a convex solid around the origin so that their normals point away from it."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    outward = np.einsum("fi,fi->f", np.cross(b - a, c - a), a + b + c) > 0
    return np.where(outward[:, None], faces, faces[:, [0, 2, 1]])


# --------------------------------------------------------------------------------------------
# Generators
# --------------------------------------------------------------------------------------------


def icosphere(level: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Unit sphere made by splitting an icosahedron ``level`` times and projecting to radius 1.

    Level 0 is the regular icosahedron (12 vertices, 20 faces); level ``k`` has ``20 * 4**k``
    faces and ``10 * 4**k + 2`` vertices. Faces are counter-clockwise seen from outside.

    Returns ``(vertices, faces)``: ``(V, 3)`` float64 on the unit sphere, ``(F, 3)`` int32.
    """
    if isinstance(level, bool) or not isinstance(level, (int, np.integer)) or level < 0:
        raise ValueError(f"level must be an integer >= 0, got {level!r}")
    if level > 9:
        raise ValueError(f"level={level} would make {20 * 4**level} faces; use level <= 9")
    phi = (1.0 + math.sqrt(5.0)) / 2.0
    # The 12 vertices are the cyclic permutations of (0, +-1, +-phi).
    base = np.array(
        [[-1, phi, 0], [1, phi, 0], [-1, -phi, 0], [1, -phi, 0],
         [0, -1, phi], [0, 1, phi], [0, -1, -phi], [0, 1, -phi],
         [phi, 0, -1], [phi, 0, 1], [-phi, 0, -1], [-phi, 0, 1]],
        dtype=np.float64,
    )  # fmt: skip
    faces = np.array(
        [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
         [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
         [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
         [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]],
        dtype=np.int64,
    )  # fmt: skip
    vertices = base / np.linalg.norm(base, axis=1, keepdims=True)
    faces = _orient_outward(vertices, faces)
    for _ in range(level):
        edges, faces = _midpoint_split(faces, len(vertices))
        mid = vertices[edges[:, 0]] + vertices[edges[:, 1]]
        vertices = np.concatenate([vertices, mid / np.linalg.norm(mid, axis=1, keepdims=True)])
    return vertices, faces.astype(np.int32)


def uv_sphere(n_lat: int = 16, n_lon: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """Unit latitude-longitude sphere around the z axis (poles at ``z = +-1``).

    ``n_lat >= 2`` bands of latitude, ``n_lon >= 3`` meridians. There is one vertex at each pole,
    so it has ``(n_lat - 1) n_lon + 2`` vertices and ``2 n_lon (n_lat - 1)`` faces (the two polar
    caps are triangle fans, the other bands quads split in two). Faces are CCW seen from outside.
    """
    for name, value, least in (("n_lat", n_lat, 2), ("n_lon", n_lon, 3)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
            raise ValueError(f"{name} must be an integer >= {least}, got {value!r}")
    theta = np.pi * np.arange(1, n_lat) / n_lat  # polar angle of the rings, from +z
    lon = 2 * np.pi * np.arange(n_lon) / n_lon
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    ring = np.stack(
        [st * np.cos(lon)[None], st * np.sin(lon)[None], np.broadcast_to(ct, (n_lat - 1, n_lon))],
        axis=-1,
    ).reshape(-1, 3)
    vertices = np.concatenate([[[0.0, 0.0, 1.0]], ring, [[0.0, 0.0, -1.0]]])
    north, south = 0, len(vertices) - 1

    def idx(i: np.ndarray, j: np.ndarray) -> np.ndarray:  # ring i (0-based), meridian j
        return 1 + i * n_lon + np.mod(j, n_lon)

    j = np.arange(n_lon)
    cap_n = np.stack([np.full(n_lon, north), idx(0, j), idx(0, j + 1)], 1)
    cap_s = np.stack([np.full(n_lon, south), idx(n_lat - 2, j + 1), idx(n_lat - 2, j)], 1)
    i, jj = np.meshgrid(np.arange(n_lat - 2), j, indexing="ij")
    i, jj = i.ravel(), jj.ravel()
    a, b, c, d = idx(i, jj), idx(i + 1, jj), idx(i + 1, jj + 1), idx(i, jj + 1)
    bands = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    faces = np.concatenate([cap_n, bands, cap_s])
    return vertices, faces.astype(np.int32)


def plane_mesh(size: float = 1.0, n: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Square in the plane ``z = 0`` covering ``[-size, size]^2`` (``size`` is the half-extent,
    as the ``size`` key of a scene's plane), facing ``+z``.

    An ``n x n`` grid of quads, each split in two: ``(n+1)^2`` vertices, ``2 n^2`` faces, CCW seen
    from ``+z``. Vertex ``i (n+1) + j`` sits at ``x = -size + 2 size j / n``, ``y = -size + 2 size i / n``.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    if not (np.isfinite(size) and size > 0):
        raise ValueError(f"size must be a finite half-extent > 0, got {size!r}")
    t = np.linspace(-size, size, n + 1)
    yy, xx = np.meshgrid(t, t, indexing="ij")
    vertices = np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], axis=1)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a = (i * (n + 1) + j).ravel()
    b, c, d = a + 1, a + n + 2, a + n + 1  # a=(i,j), b=(i,j+1), c=(i+1,j+1), d=(i+1,j)
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return vertices, faces.astype(np.int32)


def cube() -> tuple[np.ndarray, np.ndarray]:
    """The cube ``[-1, 1]^3``: 8 vertices, 12 triangles (two per side), CCW seen from outside.

    Each side is split along a diagonal through vertex 0 ``(-1,-1,-1)`` or vertex 7 ``(1,1,1)``, so
    those two have valence 6 and the other six valence 4: a small closed mesh with extraordinary
    vertices, handy for Loop subdivision.
    """
    vertices = np.array(
        [[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)]
    )  # index = 4 [x>0] + 2 [y>0] + [z>0]
    quads = np.array(
        [[0, 1, 3, 2], [4, 6, 7, 5],  # x = -1, x = +1
         [0, 4, 5, 1], [2, 3, 7, 6],  # y = -1, y = +1
         [0, 2, 6, 4], [1, 5, 7, 3]],  # z = -1, z = +1
    )  # fmt: skip
    faces = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    faces = _orient_outward(vertices, faces)
    return vertices, faces.astype(np.int32)


# --------------------------------------------------------------------------------------------
# Normals (JAX, differentiable in the positions)
# --------------------------------------------------------------------------------------------


def _floating(vertices: ArrayLike) -> Array:
    v = jnp.asarray(vertices)
    if not jnp.issubdtype(v.dtype, jnp.floating):
        v = v.astype(jnp.float32)
    return v


def _checked(vertices: ArrayLike, faces: ArrayLike, fn: str) -> tuple[Array, Array]:
    """``(vertices, faces)`` for the jitted per-face functions, checked before tracing.

    The gathers below clamp out-of-range indices and the scatter-adds drop them, so a bad face
    would give a plausible-looking wrong normal instead of an error.
    """
    v = _floating(vertices)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"{fn}: vertices must have shape (V, 3), got {v.shape}")
    if isinstance(faces, jax.core.Tracer):
        f = faces
    else:
        f = _as_faces(faces, name=f"{fn}: faces").astype(np.int32)
        if f.size and (f.min() < 0 or f.max() >= v.shape[0]):
            raise ValueError(f"{fn}: faces index vertices {f.min()}..{f.max()}, but there are "
                             f"{v.shape[0]} vertices (0-based indices in [0, {v.shape[0]}))")
        f = jnp.asarray(f)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"{fn}: faces must have shape (F, 3) (triangles), got {f.shape}")
    if not jnp.issubdtype(f.dtype, jnp.integer):
        raise ValueError(f"{fn}: faces must hold integer vertex indices, got dtype {f.dtype}")
    return v, f


def _face_cross(v: Array, f: Array) -> Float[Array, "F 3"]:
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return jnp.cross(b - a, c - a)  # length = 2 * area, direction = CCW normal


@jax.jit
def _face_normals(v: Array, f: Array) -> Array:
    return safe_normalize(_face_cross(v, f))


@jax.jit
def _face_areas(v: Array, f: Array) -> Array:
    return 0.5 * safe_norm(_face_cross(v, f))


@jax.jit
def _vertex_normals(v: Array, f: Array) -> Array:
    cross = _face_cross(v, f)
    acc = jnp.zeros(v.shape, cross.dtype)
    for k in range(3):  # three scatter-adds, one per corner
        acc = acc.at[f[:, k]].add(cross)
    return safe_normalize(acc)


def face_normals(
    vertices: Float[ArrayLike, "V 3"], faces: Int[ArrayLike, "F 3"]
) -> Float[Array, "F 3"]:
    """Unit normal of each face, ``normalize(cross(b - a, c - a))``; ``0`` for a zero-area face."""
    return _face_normals(*_checked(vertices, faces, "face_normals"))


def face_areas(
    vertices: Float[ArrayLike, "V 3"], faces: Int[ArrayLike, "F 3"]
) -> Float[Array, " F"]:
    """Area of each face, ``|cross(b - a, c - a)| / 2`` (gradient-safe at zero area)."""
    return _face_areas(*_checked(vertices, faces, "face_areas"))


def vertex_normals(
    vertices: Float[ArrayLike, "V 3"], faces: Int[ArrayLike, "F 3"]
) -> Float[Array, "V 3"]:
    """Area-weighted vertex normals: ``normalize(sum over incident faces of area * face normal)``.

    The sum uses the raw ``cross(b - a, c - a)`` (which is ``2 area n``), so zero-area faces add
    nothing and no face normal is ever divided by zero; a vertex in no face (or only in zero-area
    faces) gets the zero vector, with finite gradients (``safe_normalize``). Differentiable in
    ``vertices``; jitted, and traceable inside an outer ``jit``.
    """
    return _vertex_normals(*_checked(vertices, faces, "vertex_normals"))


def corner_normals(
    vertices: Float[ArrayLike, "V 3"],
    faces: Int[ArrayLike, "F 3"],
    *,
    shading: str = "smooth",
    normals: Float[ArrayLike, "F 3 3"] | None = None,
) -> Float[Array, "F 3 3"]:
    """The unit shading normal at each corner of each face, the one rule of every renderer.

    ``shading="flat"``: the face normal at all three corners, so interpolation gives the geometric
    normal. ``"smooth"``: the mesh's own ``normals`` (per corner, e.g. OBJ ``vn``) when given, else
    area-weighted :func:`vertex_normals` gathered per corner. A corner whose smooth normal is zero
    (a vertex only in zero-area faces, or a zero ``vn``) takes its face's normal instead, so no
    fragment of a face with area is shaded with a zero normal. Differentiable in ``vertices``.
    """
    v = _floating(vertices)
    f = jnp.asarray(faces)
    if shading not in ("smooth", "flat"):
        raise ValueError(f"corner_normals: shading must be 'smooth' or 'flat', got {shading!r}")
    face = _face_normals(v, f)[:, None, :]  # (F, 1, 3)
    if shading == "flat":
        return jnp.broadcast_to(face, (f.shape[0], 3, 3))
    if normals is None:
        smooth = _vertex_normals(v, f)[f]
    else:
        smooth = safe_normalize(jnp.asarray(normals, v.dtype))
    zero = jnp.sum(smooth * smooth, -1, keepdims=True) == 0
    return jnp.where(zero, face, smooth)


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class MeshReport:
    """What :func:`validate_mesh` found. Index arrays are numpy ``int64``; empty when all is well.

    ``errors`` problems make the mesh unusable (bad indices, non-finite positions);
    ``warnings`` are legal but suspicious (degenerate or zero-area faces, non-manifold edges).
    """

    n_vertices: int
    n_faces: int
    out_of_range_faces: np.ndarray  # faces with an index < 0 or >= V
    nonfinite_vertices: np.ndarray  # vertices with a NaN or inf coordinate
    repeated_index_faces: np.ndarray  # faces naming one vertex twice
    zero_area_faces: np.ndarray  # faces with area <= area_tol (includes the repeated-index ones)
    nonmanifold_edges: np.ndarray  # (k, 2) vertex pairs shared by 3 or more faces
    n_boundary_edges: int  # edges in exactly one face (0 for a closed mesh)
    unused_vertices: np.ndarray  # vertices in no face

    @property
    def ok(self) -> bool:
        """True when there are neither errors nor warnings."""
        return not (self.errors or self.warnings)

    @property
    def errors(self) -> list[str]:
        out = []
        if self.out_of_range_faces.size:
            out.append(
                f"faces {_head(self.out_of_range_faces)} have vertex indices outside "
                f"[0, {self.n_vertices})"
            )
        if self.nonfinite_vertices.size:
            out.append(f"vertices {_head(self.nonfinite_vertices)} have NaN or inf coordinates")
        return out

    @property
    def warnings(self) -> list[str]:
        out = []
        if self.repeated_index_faces.size:
            out.append(f"faces {_head(self.repeated_index_faces)} repeat a vertex index")
        if self.zero_area_faces.size:
            out.append(f"faces {_head(self.zero_area_faces)} have zero area")
        if len(self.nonmanifold_edges):
            e = self.nonmanifold_edges[0]
            out.append(
                f"{len(self.nonmanifold_edges)} edges are shared by 3 or more faces "
                f"(non-manifold), first ({e[0]}, {e[1]})"
            )
        return out

    @property
    def closed(self) -> bool:
        """Every edge in exactly two faces."""
        return self.n_boundary_edges == 0 and len(self.nonmanifold_edges) == 0

    def __str__(self) -> str:
        lines = [f"mesh: {self.n_vertices} vertices, {self.n_faces} faces, "
                 f"{self.n_boundary_edges} boundary edges"]  # fmt: skip
        lines += [f"error: {m}" for m in self.errors] + [f"warning: {m}" for m in self.warnings]
        return "\n".join(lines)


def _head(idx: np.ndarray, k: int = 5) -> str:
    shown = ", ".join(str(int(i)) for i in idx[:k])
    return f"[{shown}{', ...' if len(idx) > k else ''}] ({len(idx)} in all)"


def validate_mesh(
    vertices: Float[ArrayLike, "V 3"],
    faces: Int[ArrayLike, "F 3"],
    *,
    area_tol: float = 0.0,
) -> MeshReport:
    """Check a triangle mesh and report each problem by index (numpy, nothing raised for content).

    Shapes that are not ``(V, 3)`` / ``(F, 3)`` raise ``ValueError``; everything else is reported:
    indices out of range, non-finite coordinates, faces that repeat a vertex, faces with area
    ``<= area_tol``, edges shared by 3+ faces, boundary edges, vertices no face uses.
    """
    v = _as_vertices(vertices)
    f = _as_faces(faces)
    n_v = len(v)
    bad_range = np.flatnonzero(np.any((f < 0) | (f >= n_v), axis=1))
    nonfinite = np.flatnonzero(~np.all(np.isfinite(v), axis=1))
    repeated = np.flatnonzero((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0]))
    good = np.setdiff1d(np.arange(len(f)), bad_range)
    fc = f[good]
    if len(fc):
        a, b, c = (v[fc[:, k]] for k in range(3))
        with np.errstate(invalid="ignore"):
            area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
        zero = good[area <= area_tol]
        edges, face_edge = edges_of(fc)
        count = np.bincount(face_edge.ravel(), minlength=len(edges))
        nonmanifold = edges[count >= 3]
        n_boundary = int(np.sum(count == 1))
        used = np.zeros(n_v, bool)
        used[fc.ravel()] = True
    else:
        zero = np.zeros(0, np.int64)
        nonmanifold = np.zeros((0, 2), np.int64)
        n_boundary = 0
        used = np.zeros(n_v, bool)
    return MeshReport(
        n_vertices=n_v,
        n_faces=len(f),
        out_of_range_faces=bad_range,
        nonfinite_vertices=nonfinite,
        repeated_index_faces=repeated,
        zero_area_faces=zero.astype(np.int64),
        nonmanifold_edges=nonmanifold,
        n_boundary_edges=n_boundary,
        unused_vertices=np.flatnonzero(~used),
    )


def euler_characteristic(faces: Int[ArrayLike, "F 3"], n_vertices: int | None = None) -> int:
    """``V - E + F`` (2 for a closed genus-0 surface). ``V`` defaults to the vertices faces use."""
    f = _as_faces(faces)
    edges, _ = edges_of(f)
    n_v = len(np.unique(f)) if n_vertices is None else int(n_vertices)
    return n_v - len(edges) + len(f)


def face_adjacency(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For edge ``k`` of each face (from corner ``k+1`` to ``k+2``): the face across it and that
    face's vertex off the edge, ``-1`` and the face's own corner ``k`` on a boundary; two
    ``(F, 3)`` int32 arrays, in numpy, by sorting the undirected edges (an edge equal to its
    neighbour in that order has that neighbour's face across it). The host form of
    :func:`jaxgfx.raster.edge_neighbours`, for a loader that computes it once per topology."""
    faces = np.asarray(faces, np.int32)
    n = faces.shape[0]
    a = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0]])
    b = np.concatenate([faces[:, 2], faces[:, 0], faces[:, 1]])
    own = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2]])
    face = np.tile(np.arange(n, dtype=np.int32), 3)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    order = np.lexsort((hi, lo))
    slo, shi, sown, sface = lo[order], hi[order], own[order], face[order]
    same_next = np.append((slo[1:] == slo[:-1]) & (shi[1:] == shi[:-1]), False)
    same_prev = np.concatenate([[False], same_next[:-1]])

    def across(v, none):
        nxt = np.append(v[1:], 0)
        prv = np.concatenate([[0], v[:-1]]).astype(v.dtype)
        return np.where(same_next, nxt, np.where(same_prev, prv, none))

    opp = np.zeros_like(own)
    opp[order] = across(sown, sown)
    nbr = np.zeros_like(own)
    nbr[order] = across(sface, np.full_like(sface, -1))
    return nbr.reshape(3, n).T.copy(), opp.reshape(3, n).T.copy()
