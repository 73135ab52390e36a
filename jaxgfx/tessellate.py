"""Scene objects as triangles, for the rasterizers and the shadow maps.

The rasterizers only draw triangles, so every object of a scene is turned into a triangle list
here, once, with the same rules everywhere:

- a sphere becomes an icosphere (``jaxgfx.geometry.mesh.icosphere``) of level
  ``Sphere.tessellation`` or, when that is unset, ``render.tessellation``, with the exact sphere
  normals ``(p - c) / r`` at its vertices (smooth shading);
- a bounded plane becomes its square, two triangles;
- an unbounded plane becomes a large square centred on the camera's foot point on the plane,
  with half-size ``2 * camera.far``: every point of the plane nearer than the far plane lies
  inside it for view directions up to 60 degrees off the plane's foot point, and the rasterizer's
  near-plane clipper and far-plane depth test cut it to what the camera sees. The square is
  nested squares (:data:`UNBOUNDED_PLANE_RINGS` rings, sizes growing geometrically from the
  camera's height above the plane), each ring eight quads: a triangle then spans about as much
  as its distance from the camera, so float32 interpolation across it stays exact enough at any
  ``camera.far`` (two triangles of half-size ``2 * far`` lose the floor's depth beyond a far of
  about 1e6);
- a mesh with ``shading = "smooth"`` and no normals of its own is used as given, with
  area-weighted vertex normals (skipped by :func:`scene_normals` for a mesh the camera cannot
  see, given the rasterizer's trivial reject); a flat-shaded mesh, or one with its own normals,
  gets one vertex per face corner carrying that corner's normal
  (:func:`jaxgfx.geometry.corner_normals`, the rule the tracers use too).

The topology (how many vertices, which faces) depends only on static fields, so it is numpy;
the positions are JAX expressions of the scene's leaves, so gradients reach sphere centres and
radii, plane points and mesh vertices.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .scene._types import Mesh, Plane, Scene, Sphere

__all__ = ["scene_triangles", "scene_normals", "scene_edge_neighbours", "face_objects", "sphere_level",
           "UNBOUNDED_PLANE_SCALE", "UNBOUNDED_PLANE_RINGS"]

UNBOUNDED_PLANE_SCALE = 2.0  # half-size of an unbounded plane's square, in units of camera.far
UNBOUNDED_PLANE_RINGS = 8  # rings of nested squares in an unbounded plane's tessellation
# The eight points of a ring in the plane's (t, b) frame, counter-clockwise seen from +n
# ((t, b, n) is right-handed): the square's edge midpoints and corners.
_RING = np.array([[1, 0], [1, 1], [0, 1], [-1, 1], [-1, 0], [-1, -1], [0, -1], [1, -1]], np.float64)


@functools.cache
def _ring_faces(rings: int) -> np.ndarray:
    """Faces of the ringed square: vertex 0 the centre, then ``rings + 1`` rings of eight; a fan
    around the centre, then two triangles per quad between rings, all counter-clockwise."""
    j = np.arange(8)
    faces = [np.stack([np.zeros(8, np.int64), 1 + j, 1 + (j + 1) % 8], 1)]
    for k in range(rings):
        a, a2 = 1 + 8 * k + j, 1 + 8 * k + (j + 1) % 8
        c, c2 = a + 8, a2 + 8
        faces += [np.stack([a, c, c2], 1), np.stack([a, c2, a2], 1)]
    return np.concatenate(faces).astype(np.int32)


@functools.lru_cache(maxsize=16)
def _unit_icosphere(level: int) -> tuple[np.ndarray, np.ndarray]:
    # Pure function of ``level``; cached because level 6+ takes a noticeable time in numpy.
    from .geometry.mesh import icosphere

    v, f = icosphere(level)
    v.setflags(write=False)
    f.setflags(write=False)
    return v, f


def sphere_level(scene: Scene, sphere: Sphere) -> int:
    """The icosphere level used for ``sphere``: its own ``tessellation`` or ``render.tessellation``."""
    return scene.render.tessellation if sphere.tessellation is None else sphere.tessellation


def _sphere(scene: Scene, o: Sphere):
    unit, faces = _unit_icosphere(sphere_level(scene, o))
    unit_j = jnp.asarray(unit, scene.dtype)
    return o.center + o.radius * unit_j, jnp.broadcast_to(unit_j, unit_j.shape), faces


def _plane(scene: Scene, o: Plane):
    n = o.normal
    t = o.tangent
    b = jnp.cross(n, t)
    if o.bounded:
        centre, half = o.point, o.size
    else:
        # Foot point of the camera on the plane, so the squares are centred under the viewer.
        cam = scene.camera.position
        height = jnp.dot(cam - o.point, n)
        centre = cam - height * n
        half = UNBOUNDED_PLANE_SCALE * scene.camera.far
        k = UNBOUNDED_PLANE_RINGS
        inner = jax.lax.stop_gradient(jnp.clip(jnp.abs(height), half * 1e-8, half))
        growth = (jax.lax.stop_gradient(half) / inner) ** (1.0 / k)
        sizes = jnp.concatenate([inner * growth ** jnp.arange(k, dtype=inner.dtype), jnp.reshape(half, (1,))])
        ring = jnp.asarray(_RING, centre.dtype)
        offsets = ring[:, :1] * t + ring[:, 1:] * b  # (8, 3)
        points = centre + sizes[:, None, None] * offsets  # (k + 1, 8, 3)
        corners = jnp.concatenate([centre[None], points.reshape(-1, 3)])
        return corners, jnp.broadcast_to(n, corners.shape), _ring_faces(k)
    corners = jnp.stack([centre + half * (sx * t + sy * b) for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    # (t, b, n) is right-handed, so (-,-), (+,-), (+,+) runs counter-clockwise seen from +n.
    faces = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    return corners, jnp.broadcast_to(n, (4, 3)), faces


def _per_corner(o: Mesh) -> bool:
    """Whether the mesh's triangles get one vertex per face corner (flat shading, or normals of
    its own) rather than its own shared vertices."""
    return not (o.shading == "smooth" and o.normals is None)


def _mesh(o: Mesh):
    # Mesh faces are an array leaf (traced under ``filter_jit``), so stay in jnp here.
    faces = jnp.asarray(o.faces, jnp.int32)
    if not _per_corner(o):
        return o.vertices, (lambda: _mesh_normals(o.vertices, faces)), faces
    # Flat shading, or normals of the mesh's own, differ per face corner: give every corner its
    # own vertex. The positions are gathered, so corners shared in the mesh stay bit-identical
    # and the fill rule keeps it watertight; gradients still reach ``o.vertices``.
    n_faces = int(faces.shape[0])
    corners = np.arange(3 * n_faces, dtype=np.int32).reshape(n_faces, 3)
    return (o.vertices[faces].reshape(-1, 3),
            (lambda: _corner_normals(o).reshape(-1, 3)), corners)


def _mesh_normals(vertices, faces):
    from .geometry.mesh import vertex_normals

    return vertex_normals(vertices, faces).astype(vertices.dtype)


def _corner_normals(o: Mesh):
    from .world import mesh_corner_normals

    return mesh_corner_normals(o).astype(o.vertices.dtype)


def _pieces(scene: Scene):
    """Per object: the object, its positions, its normals (an array, or for a mesh a function
    that computes them) and its faces."""
    out = []
    for o in scene.objects:
        if isinstance(o, Sphere):
            p, n, f = _sphere(scene, o)
        elif isinstance(o, Plane):
            p, n, f = _plane(scene, o)
        elif isinstance(o, Mesh):
            p, n, f = _mesh(o)
        else:  # pragma: no cover - the loader only makes the three types
            raise TypeError(f"scene_triangles: unsupported object type {type(o).__name__}")
        out.append((o, jnp.asarray(p, scene.dtype), n, f))
    return out


def scene_normals(scene: Scene, *, live: Bool[Array, " F"] | None = None) -> Float[Array, "V 3"]:
    """The vertex normals of :func:`scene_triangles`.

    With ``live`` (one flag per face of :func:`scene_triangles`), a mesh none of whose faces is
    live gets zeros instead of its area-weighted normals (a ``lax.cond``: the sum over its faces
    is not run). The rasterizer passes the faces that survive its trivial reject: a face that
    does not is never drawn, and a mesh's faces only use its own vertices, so no normal it would
    have had is ever read. Spheres and planes have their normals in closed form anyway.
    """
    pieces = _pieces(scene)
    if not pieces:
        return jnp.zeros((0, 3), scene.dtype)
    normals, offset = [], 0
    for _, p, n, f in pieces:
        nf = int(f.shape[0])
        if callable(n):
            if live is None or nf == 0:
                n = n()
            else:
                n = jax.lax.cond(jnp.any(live[offset:offset + nf]), lambda n=n: n(),
                                 lambda p=p: jnp.zeros_like(p))
        normals.append(jnp.asarray(n, scene.dtype))
        offset += nf
    return jnp.concatenate(normals)


def scene_triangles(
    scene: Scene, *, with_normals: bool = True,
) -> tuple[Float[Array, "V 3"], Float[Array, "V 3"], Int[Array, "F 3"], Int[Array, " F"]]:
    """All objects of ``scene`` as one triangle mesh, in object order (world space).

    Returns:
      positions: ``(V, 3)`` world-space vertex positions (differentiable in the scene's leaves).
      normals: ``(V, 3)`` unit vertex normals (shading normals; interpolate them per fragment).
      faces: ``(F, 3)`` int32 vertex indices; the face index is the triangle id of ``rasterize``.
      face_material: ``(F,)`` int32 index into ``scene.material_names`` (``MaterialTable`` rows).

    ``face_material`` and the sphere and plane faces depend only on static fields (concrete even
    under ``jit``); mesh faces are the scene's own (integer) leaves. A scene without objects gives
    zero-length arrays. ``with_normals=False`` returns ``None`` for the normals (not computed;
    :func:`scene_normals` gives them, optionally only for meshes the camera can see).
    """
    names = scene.material_names
    positions, normals, faces, materials = [], [], [], []
    offset = 0
    for o, p, n, f in _pieces(scene):
        positions.append(p)
        if with_normals:
            normals.append(jnp.asarray(n() if callable(n) else n, scene.dtype))
        faces.append(jnp.asarray(f, jnp.int32) + offset)
        materials.append(np.full(f.shape[0], names.index(o.material), np.int32))
        offset += int(p.shape[0])
    if not positions:
        z = jnp.zeros((0, 3), scene.dtype)
        return z, z, jnp.zeros((0, 3), jnp.int32), jnp.zeros((0,), jnp.int32)
    return (
        jnp.concatenate(positions),
        jnp.concatenate(normals) if with_normals else None,
        jnp.concatenate(faces),
        jnp.asarray(np.concatenate(materials)),
    )


def _mesh_adjacency(o: Mesh) -> tuple[Array, Array]:
    """Across each edge of ``o.faces``: the face and its vertex off the edge (mesh numbering):
    the loader's ``o.edges``, or matched now for a mesh built without them."""
    if o.edges is None:
        from .raster import edge_neighbours

        return edge_neighbours(jnp.asarray(o.faces, jnp.int32))
    return o.edges[..., 0], o.edges[..., 1]


def scene_edge_neighbours(scene: Scene) -> tuple[Int[Array, "F 3"], Int[Array, "F 3"]]:
    """:func:`jaxgfx.raster.edge_neighbours` of :func:`scene_triangles`' faces, object by object
    (no edge joins two objects) and by each object's own topology: a flat-shaded mesh, whose
    corners get vertices of their own in :func:`scene_triangles`, still has its faces joined
    across the edges it shares (in corner numbering), so only its outline is a silhouette.
    Spheres and planes are matched in numpy (static faces); meshes use ``Mesh.edges``."""
    from .geometry.mesh import face_adjacency

    nbrs, opps = [], []
    face0 = vert0 = 0
    for o, p, _, f in _pieces(scene):
        nf = int(f.shape[0])
        if isinstance(o, Mesh):
            nbr, opp = _mesh_adjacency(o)
            if nf and _per_corner(o):
                # One vertex per corner (corner c of face g is vertex 3 g + c): the vertex off
                # the edge as the corner of the face across that holds it.
                g = jnp.where(nbr >= 0, nbr, jnp.arange(nf, dtype=jnp.int32)[:, None])
                corner = jnp.argmax(jnp.asarray(o.faces, jnp.int32)[g] == opp[..., None], -1)
                opp = (3 * g + corner).astype(jnp.int32)
        else:
            nbr, opp = (jnp.asarray(a) for a in face_adjacency(np.asarray(f)))
        nbrs.append(jnp.where(nbr >= 0, nbr + face0, -1))
        opps.append(opp + vert0)
        face0 += nf
        vert0 += int(p.shape[0])
    if not nbrs:
        z = jnp.zeros((0, 3), jnp.int32)
        return z, z
    return jnp.concatenate(nbrs).astype(jnp.int32), jnp.concatenate(opps).astype(jnp.int32)


def face_objects(scene: Scene) -> np.ndarray:
    """``(F,)`` int32: the index into ``scene.objects`` of each face of :func:`scene_triangles`
    (static: it depends only on the scene's structure). Maps a fragment's ``tri_id`` to the
    object it belongs to, e.g. for picking or for finding object edges in an image."""
    counts = [int(f.shape[0]) for _, _, _, f in _pieces(scene)]
    return np.repeat(np.arange(len(counts), dtype=np.int32), counts)
