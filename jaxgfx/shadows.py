"""Shadow maps for the ``raster`` method (Williams 1978), with bias, percentage-closer filtering
(Reeves, Salesin & Cook 1987), shadow-map fitting and cube maps for point lights.

The algorithm of exam answers 4, and where each step lives:

1. Render the scene from the light: :func:`depth_pass` runs the camera's rasterizer
   (:func:`jaxgfx.raster.rasterize`) from every shadow-casting light. A directional light looks
   through an orthographic box fitted to what it must cover (:func:`fit_directional`); a point
   light looks through the six 90-degree faces of a cube (:func:`cube_faces`).
2. Keep the depth buffer. A :class:`ShadowMap` keeps the rasterizer's *winning triangle* of every
   texel; its depth is evaluated from that triangle's plane along the texel's ray when a texel
   is looked up (:func:`plane_depth`). That is the number a float depth buffer would hold, but it is
   linear (distance along the light's ray, not the rasterizer's non-linear NDC z), exact to
   rounding, and differentiable in the light and the geometry (the winner is discrete, its plane
   is not; the ray tracer recomputes its hits the same way). :func:`depth_map` expands the whole
   buffer, for pictures and tests.
3. Render from the camera: the rasterizer does that, and hands every visible point and normal to
   :func:`shadow_visibility`.
4. Take each point to light space: :func:`locate` gives its map (cube face) and continuous texel
   coordinates.
5. Compare: the point is in shadow when the stored depth plus a bias is nearer the light than the
   point (:func:`visibility_at`).

Against acne (a surface shadowing itself because a texel's single depth stands for a patch of
surface that is tilted away from the light), three things work together:

- **receiver-plane depth** (Isidoro 2006, "Shadow mapping: GPU-based tips and techniques"): every
  percentage-closer tap compares the occluder's depth with the depth of the *receiver's tangent
  plane* along the same texel ray, instead of the receiver's own depth. For a flat receiver the
  two are the same plane, so they agree to rounding whatever the slope and the kernel width.
  (``receiver="point"`` gives the textbook comparison with the point's own depth.)
- a **constant bias** ``render.shadow_bias`` in world units of depth,
- a **slope-scaled bias** on top: ``bias * tan(theta)``, theta the angle between the normal and
  the light, saturating at ``tan = SLOPE_LIMIT``. Total: ``bias * (1 + min(tan theta, 10))``.

Percentage-closer filtering averages ``pcf x pcf`` depth comparisons around the point (box
filter; ``pcf = 1`` is one comparison). That is a step function of the light position, with zero
gradient almost everywhere. With ``render.smooth_shadows`` the map instead chooses candidate
occluders (the winners of the texels around the point and their mesh neighbours) and each is
tested against the point's own ray to the light with a sigmoid in depth (temperature) and a
sigmoid of the ray's distance to the triangle's outline (softness ``pcf / 4`` texels), so shadow
edges move with the light and the geometry and the gradient sees it; see :func:`visibility_at`.

Depth is "linear": for a directional light, the distance along the light direction from the
fitted box's eye plane; for a point light, the distance from the light along the texel's ray
(the same for all six faces, so seams compare consistently).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from . import transforms as T
from ._safe import safe_norm, safe_normalize, safe_sqrt
from .raster._rasterize import rasterize
from .scene._types import DirectionalLight, PointLight, Scene

__all__ = [
    "ShadowMap",
    "SLOPE_LIMIT",
    "CUBE_AXES",
    "CUBE_UPS",
    "shadow_visibility",
    "shadow_maps",
    "maps_visibility",
    "light_visibility",
    "depth_pass",
    "fit_directional",
    "cube_faces",
    "locate",
    "texel_ray",
    "plane_depth",
    "depth_map",
    "visibility_at",
    "slope_bias",
    "texel_footprint",
    "casts_shadows",
    "edge_neighbours",
]

SLOPE_LIMIT = 10.0  # tan(theta) of the slope-scaled bias saturates at about 84 degrees
# Beyond this many units of depth per unit of sideways offset a receiver plane is treated as
# parallel to the tap's ray (89.4 degrees); its depth there is clamped, not taken at face value.
_PLANE_SLOPE_CLAMP = 100.0
_TEMPERATURE_PER_BIAS = 1 / 8
_CROSSING_MIN_CONTRAST = 1e-3  # taps closer than this in visibility need no crossing  # smooth comparison: sigmoid(8) = 0.9997 on a lit flat receiver

# Cube-map faces: the axis each face looks along and an up vector perpendicular to it. Any such
# choice works, because lookups use the same matrices as the depth pass.
CUBE_AXES = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], np.float64)
CUBE_UPS = np.array([[0, 1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1], [0, 1, 0], [0, 1, 0]], np.float64)
# A point light's cube map: near plane over far plane (see cube_faces).
CUBE_NEAR_OVER_FAR = 1e-9


class ShadowMap(eqx.Module):
    """The depth buffer(s) of one light: ``M = 1`` map for a directional light, 6 for a point light.

    ``tri_id`` is the rasterizer's winning triangle per texel (row 0 at the top, -1 where no
    geometry); the depth of a texel is the winner's plane along the texel's ray
    (:func:`plane_depth`). Texel ``(i, j)`` of map ``m`` has its centre at the map's NDC
    ``x = 2 (j + 0.5) / S - 1``, ``y = 1 - 2 (i + 0.5) / S``, like the camera's pixels.
    """

    world_to_light: Float[Array, "M 4 4"]  # rigid: world to each map's light camera (looks down -z)
    projection: Float[Array, "M 4 4"]  # light camera to clip space (orthographic or 90-degree perspective)
    tri_id: Int[Array, "M S S"]
    triangles: Float[Array, "F 3 3"]  # world space; the source of every stored depth
    neighbours: Int[Array, "F 3"]  # triangle across edge k (v_k, v_k+1), -1 on a boundary
    origin: Float[Array, "3"]  # point light: its position; directional: the fitted box's eye
    kind: str = eqx.field(static=True)  # "point" | "directional"

    @property
    def size(self) -> int:
        return self.tri_id.shape[-1]


def casts_shadows(light) -> bool:
    """Whether ``light`` needs a depth pass (a static fact of the scene: its ``cast_shadows``;
    the kind of map is its class's ``shadow_map``)."""
    if not getattr(light, "cast_shadows", False) or light.ambient() is not None:
        return False
    if light.shadow_map not in ("point", "directional"):
        raise ValueError(f"{type(light).__name__} casts shadows but has no shadow map for the raster methods "
                         "(shadow_map = 'point' or 'directional'); set cast_shadows = false for it or use raytrace")
    return True


# --------------------------------------------------------------------------------------------
# Step 1: the light's cameras.


def _up_hint(direction: Array) -> Array:
    """An up vector not parallel to ``direction`` (switches from +y to +x near the y axis)."""
    y = jnp.asarray([0.0, 1.0, 0.0], direction.dtype)
    x = jnp.asarray([1.0, 0.0, 0.0], direction.dtype)
    return jnp.where(jnp.abs(direction[1]) < 0.9, y, x)


def _masked_bounds(q: Array, mask: Array) -> tuple[Array, Array]:
    big = jnp.asarray(jnp.finfo(q.dtype).max, q.dtype)
    lo = jnp.min(jnp.where(mask[:, None], q, big), axis=0)
    hi = jnp.max(jnp.where(mask[:, None], q, -big), axis=0)
    return lo, hi


def fit_directional(
    direction: Float[Array, "3"],
    positions: Float[Array, "V 3"],
    *,
    size: int,
    receivers: Float[Array, "R 3"] | None = None,
    receiver_mask: Array | None = None,
    pcf: int = 1,
) -> tuple[Float[Array, "4 4"], Float[Array, "4 4"], Float[Array, "3"]]:
    """``(world_to_light, projection, eye)`` of a directional light's orthographic shadow map.

    Fitting (exam answers 4, "shadow map fitting"): the box is the light-space bounding box of
    the scene's geometry in depth (every possible caster is in range), and across the light of
    the *receivers* the camera sees, when they are given: the visible points, intersected with the
    geometry's box. A caster outside that cross-section cannot shadow a visible point (a directional
    light's shadows run along its depth axis), so no texel is spent on it. A margin of
    ``pcf / 2 + 2`` texels keeps every filter tap of a visible point inside the map.

    The box is a sampling choice, not part of the scene, so it is held constant under
    differentiation (``stop_gradient``); the light's orientation is not.
    """
    dtype = positions.dtype
    d = safe_normalize(direction)
    lo_w, hi_w = jnp.min(positions, 0), jnp.max(positions, 0)
    eye = jax.lax.stop_gradient((lo_w + hi_w) / 2)
    view = T.look_along(eye, d, _up_hint(d))
    q = T.transform_points(view, positions)
    glo, ghi = jnp.min(q, 0), jnp.max(q, 0)
    lo_xy, hi_xy = glo[:2], ghi[:2]
    if receivers is not None:
        rq = T.transform_points(view, receivers.reshape(-1, 3))
        mask = jnp.ones(rq.shape[0], bool) if receiver_mask is None else receiver_mask.reshape(-1)
        mask = mask & jnp.all(jnp.isfinite(rq), -1)
        rlo, rhi = _masked_bounds(rq[:, :2], mask)
        rlo, rhi = jnp.maximum(rlo, lo_xy), jnp.minimum(rhi, hi_xy)
        ok = jnp.any(mask) & jnp.all(rhi > rlo)
        lo_xy, hi_xy = jnp.where(ok, rlo, lo_xy), jnp.where(ok, rhi, hi_xy)
    scale = jnp.maximum(jnp.max(ghi - glo), jnp.asarray(1e-6, dtype))
    extent = jnp.maximum(hi_xy - lo_xy, 1e-6 * scale)
    margin_texels = pcf / 2 + 2
    pad = extent * margin_texels / max(size - 2 * margin_texels, 1)
    lo_xy, hi_xy = lo_xy - pad, hi_xy + pad
    # Camera space looks down -z: depth along the light is -z. Pad the depth range a little so
    # the nearest and farthest geometry are not clipped by rounding.
    near = -ghi[2] - 1e-3 * scale
    far = -glo[2] + 1e-3 * scale
    box = jax.lax.stop_gradient(jnp.stack([lo_xy[0], hi_xy[0], lo_xy[1], hi_xy[1], near, far]))
    proj = T.orthographic(*box)
    return view, proj.astype(dtype), eye


def cube_faces(
    position: Float[Array, "3"], triangles: Float[Array, "F 3 3"]
) -> tuple[Float[Array, "6 4 4"], Float[Array, "6 4 4"]]:
    """``(world_to_light, projection)`` of the six 90-degree faces of a point light's cube map
    over the world-space ``triangles``.

    Far is just beyond the farthest corner of the triangles' bounding box. Near is half the
    distance from the light to the nearest triangle's bounding box (a lower bound of the
    distance to the triangle itself), so no triangle is clipped by the near plane, however
    far away the far plane is pushed (by a large floor, say), and at least
    :data:`CUBE_NEAR_OVER_FAR` of far (a light on a surface). That ratio can be that small
    because the depth pass orders fragments by clip-space ``z`` (:func:`depth_pass`), linear in
    the distance from the light and as precise in float32 at any near/far ratio. Both are held
    constant under differentiation.
    """
    dtype = triangles.dtype
    tri = jax.lax.stop_gradient(triangles)
    p = jax.lax.stop_gradient(position)
    lo, hi = jnp.min(tri, 1), jnp.max(tri, 1)  # (F, 3) per-triangle boxes
    lo_w, hi_w = jnp.min(lo, 0), jnp.max(hi, 0)
    corners = jnp.stack(jnp.meshgrid(*[jnp.stack([lo_w[k], hi_w[k]]) for k in range(3)], indexing="ij"), -1)
    far = jnp.max(safe_norm(corners.reshape(-1, 3) - p)) * 1.01 + 1e-6
    nearest = jnp.min(safe_norm(jnp.maximum(jnp.maximum(lo - p, p - hi), 0.0)))
    near = jnp.maximum(0.5 * nearest, far * CUBE_NEAR_OVER_FAR)
    axes = jnp.asarray(CUBE_AXES, dtype)
    ups = jnp.asarray(CUBE_UPS, dtype)
    views = jax.vmap(lambda a, u: T.look_along(position, a, u))(axes, ups)
    one = jnp.ones((), dtype)
    proj = T.perspective(one, one, near, far).astype(dtype)
    return views, jnp.broadcast_to(proj, (6, 4, 4))


def edge_neighbours(faces: Int[Array, "F 3"]) -> Int[Array, "F 3"]:
    """The triangle across each edge ``(v_k, v_{k+1})`` of every triangle, -1 where the edge is
    a boundary or shared by more than two triangles (sorting the 3F edges: O(F log F), in JAX)."""
    n_faces = faces.shape[0]
    a, b = faces, jnp.roll(faces, -1, axis=1)
    lo, hi = jnp.minimum(a, b).reshape(-1), jnp.maximum(a, b).reshape(-1)
    order = jnp.lexsort((hi, lo))
    slo, shi = lo[order], hi[order]
    same = (slo[:-1] == slo[1:]) & (shi[:-1] == shi[1:])
    nxt = jnp.concatenate([same, jnp.zeros(1, bool)])
    prv = jnp.concatenate([jnp.zeros(1, bool), same])
    partner = jnp.where(nxt & ~prv, jnp.roll(order, -1), jnp.where(prv & ~nxt, jnp.roll(order, 1), -1))
    # A run of three or more equal edges is non-manifold: treat all of it as boundary.
    run3 = jnp.concatenate([jnp.zeros(1, bool), same[:-1] & same[1:], jnp.zeros(1, bool)])
    bad = run3 | jnp.roll(run3, 1) | jnp.roll(run3, -1)
    partner = jnp.where(bad, -1, partner)
    flat = jnp.zeros(3 * n_faces, partner.dtype).at[order].set(partner)
    return jnp.where(flat >= 0, flat // 3, -1).reshape(n_faces, 3).astype(jnp.int32)


def depth_pass(
    light: PointLight | DirectionalLight,
    positions: Float[Array, "V 3"],
    faces: Int[Array, "F 3"],
    *,
    size: int,
    **fit,
) -> ShadowMap:
    """Rasterize the world-space triangles from ``light`` into a :class:`ShadowMap` of ``size``.

    Uses the camera's rasterizer (:func:`jaxgfx.raster.rasterize`), once for a directional light
    and over the six cube faces (``lax.map``: compiled once) for a point light. ``fit`` are
    :func:`fit_directional`'s ``receivers``, ``receiver_mask`` and ``pcf`` (a directional
    light's map is fitted to them; a point light's cube map needs no fit).
    """
    dtype = positions.dtype
    triangles = positions[faces]
    # The maps are fitted to the corners of the triangles: a vertex that no face uses (a stray
    # point in a mesh file) must not stretch them.
    corners = triangles.reshape(-1, 3)
    neighbours = edge_neighbours(faces)
    hom = T.to_homogeneous(positions)
    if light.shadow_map == "directional":
        view, proj, eye = fit_directional(light.direction, corners, size=size, **fit)
        clip = hom @ (proj @ view).T
        frags = rasterize(clip, faces, height=size, width=size)
        tri_id = frags.tri_id[None]
        return ShadowMap(view[None], proj[None], tri_id.astype(jnp.int32), triangles, neighbours,
                         eye.astype(dtype), kind="directional")
    if light.shadow_map == "point":
        views, projs = cube_faces(light.position, triangles)

        def one_face(m):
            # Every vertex of a face comes through its one perspective matrix, so clip z orders
            # the fragments as NDC z does (jaxgfx.raster.rasterize), without NDC z's loss of
            # precision far from a near plane close to the light.
            clip = hom @ m.T
            return rasterize(clip, faces, height=size, width=size, depth_key="clip_z").tri_id

        tri_id = jax.lax.map(one_face, projs @ views)
        return ShadowMap(views, projs, tri_id.astype(jnp.int32), triangles, neighbours,
                         light.position, kind="point")
    raise TypeError(f"depth_pass: light must have a shadow map kind ('point' or 'directional'), "
                    f"{type(light).__name__} has {light.shadow_map!r}")


# --------------------------------------------------------------------------------------------
# Texels, rays and depths.


def _texel_ndc(i, j, size: int, dtype):
    x = 2 * (jnp.asarray(j, dtype) + 0.5) / size - 1
    y = 1 - 2 * (jnp.asarray(i, dtype) + 0.5) / size
    return x, y


def _ray_from_ndc(sm: ShadowMap, m, x, y) -> tuple[Array, Array]:
    view = sm.world_to_light[m]
    rot, trans = view[:3, :3], view[:3, 3]
    if sm.kind == "point":
        w = safe_normalize(jnp.stack([x, y, -jnp.ones_like(x)]) @ rot)
        return sm.origin, w
    proj = sm.projection[m]
    xc = (x - proj[0, 3]) / proj[0, 0]
    yc = (y - proj[1, 3]) / proj[1, 1]
    o = (jnp.stack([xc, yc, jnp.zeros_like(xc)]) - trans) @ rot
    return o, -rot[2]


def texel_ray(sm: ShadowMap, m, i, j) -> tuple[Float[Array, "3"], Float[Array, "3"]]:
    """World-space ray ``(origin, unit direction)`` through the centre of texel ``(i, j)`` of map
    ``m``. Indices outside ``[0, S)`` extrapolate (used for taps across cube-face seams)."""
    x, y = _texel_ndc(i, j, sm.size, sm.triangles.dtype)
    return _ray_from_ndc(sm, m, x, y)


def locate(sm: ShadowMap, p: Float[Array, "3"]) -> tuple[Int[Array, ""], Float[Array, ""], Float[Array, ""]]:
    """``(map, u, v)``: the map (cube face) that sees world point ``p`` and its continuous texel
    coordinates, ``u`` along a row (column index + fraction), ``v`` down the columns; texel
    ``(i, j)`` covers ``[j, j+1) x [i, i+1)``. A point light's face is the major axis of
    ``p - light``."""
    size = sm.size
    if sm.kind == "point":
        return _locate_direction(sm, p - sm.origin)
    else:
        m = jnp.zeros((), jnp.int32)
        c = sm.world_to_light[0] @ jnp.concatenate([p, jnp.ones(1, p.dtype)])
        ndc = sm.projection[0] @ c
        x, y = ndc[0], ndc[1]
    return m.astype(jnp.int32), (x + 1) / 2 * size, (1 - y) / 2 * size


def _locate_direction(sm: ShadowMap, w: Float[Array, "3"]):
    """:func:`locate` for a point light, of the direction ``w`` from the light (any length):
    taking a direction, not ``light + w``, keeps it exact far from the origin."""
    m = jnp.argmax(jnp.asarray(CUBE_AXES, w.dtype) @ w)
    q = sm.world_to_light[m][:3, :3] @ w
    den = -q[2]  # = the major-axis component, > 0 unless w is zero
    ok = den > 0
    den = jnp.where(ok, den, 1.0)
    x, y = jnp.where(ok, q[0] / den, 0.0), jnp.where(ok, q[1] / den, 0.0)
    return m.astype(jnp.int32), (x + 1) / 2 * sm.size, (1 - y) / 2 * sm.size


def _fetch(sm: ShadowMap, m, i, j):
    """Texel ``(i, j)`` of map ``m`` (possibly beyond the map's edge): ``(origin, direction,
    triangle index (clamped to >= 0), occupied)``. A point light's taps beyond a face edge
    continue on the neighbouring face, found from the tap's direction."""
    size = sm.size
    if sm.kind == "point":
        _, w = texel_ray(sm, m, i, j)
        m2, u, v = _locate_direction(sm, w)
        i2 = jnp.clip(jnp.floor(v).astype(jnp.int32), 0, size - 1)
        j2 = jnp.clip(jnp.floor(u).astype(jnp.int32), 0, size - 1)
        o, w = texel_ray(sm, m2, i2, j2)
        tri = sm.tri_id[m2, i2, j2]
        return o, w, jnp.maximum(tri, 0), tri >= 0
    inside = (i >= 0) & (i < size) & (j >= 0) & (j < size)
    ic, jc = jnp.clip(i, 0, size - 1), jnp.clip(j, 0, size - 1)
    tri = sm.tri_id[0, ic, jc]
    o, w = texel_ray(sm, 0, i, j)
    return o, w, jnp.maximum(tri, 0), inside & (tri >= 0)


def plane_depth(o: Float[Array, "3"], w: Float[Array, "3"], tri: Float[Array, "3 3"]) -> Float[Array, ""]:
    """Distance along the unit ray ``o + t w`` to the plane of ``tri`` (inf when parallel).

    This is the stored depth of a texel whose winner is ``tri``: exact, linear, and
    differentiable in the ray (the light) and the triangle (the geometry)."""
    n = jnp.cross(tri[1] - tri[0], tri[2] - tri[0])
    den = jnp.dot(n, w)
    ok = jnp.abs(den) > jnp.finfo(w.dtype).tiny
    # Double where: a ray parallel to the plane must not put 1/0 into the gradient.
    return jnp.where(ok, jnp.dot(n, tri[0] - o) / jnp.where(ok, den, 1.0), jnp.inf)


def depth_map(sm: ShadowMap) -> Float[Array, "M S S"]:
    """The whole linear depth buffer (inf where empty), for pictures and tests."""
    size = sm.size
    ii, jj = jnp.meshgrid(jnp.arange(size), jnp.arange(size), indexing="ij")

    def one(m, i, j):
        o, w = texel_ray(sm, m, i, j)
        tri = sm.tri_id[m, i, j]
        d = plane_depth(o, w, sm.triangles[jnp.maximum(tri, 0)])
        return jnp.where(tri >= 0, d, jnp.inf)

    ms = jnp.arange(sm.tri_id.shape[0])
    f = jax.vmap(jax.vmap(jax.vmap(one, (None, 0, 0)), (None, 0, 0)), (0, None, None))
    return f(ms, ii, jj)


# --------------------------------------------------------------------------------------------
# Step 5: the comparison.


def _own_depth(sm: ShadowMap, p: Array) -> Array:
    if sm.kind == "point":
        return safe_norm(p - sm.origin)
    _, w = texel_ray(sm, 0, 0, 0)
    return jnp.dot(p - sm.origin, w)


def _to_light(sm: ShadowMap, p: Array) -> Array:
    """Unit direction from ``p`` towards the light."""
    if sm.kind == "point":
        return safe_normalize(sm.origin - p)
    _, w = texel_ray(sm, 0, 0, 0)
    return -w


def _light_ray_dir(sm: ShadowMap, p: Array) -> Array:
    """Unit direction of the light's ray that reaches ``p`` (from the light towards ``p``)."""
    if sm.kind == "point":
        return safe_normalize(p - sm.origin)
    _, w = texel_ray(sm, 0, 0, 0)
    return w


def slope_bias(bias: Float[Array, ""], n: Float[Array, "3"], to_light: Float[Array, "3"]) -> Float[Array, ""]:
    """Constant plus slope-scaled bias: ``bias * (1 + min(tan(theta), SLOPE_LIMIT))``.

    theta is the angle between the surface normal and the direction to the light: the depth of a
    surface tilted by theta changes by ``tan(theta)`` per unit of sideways offset, so the error
    of standing one depth for a patch grows with it (and without bound at grazing light, hence
    the limit)."""
    c = jnp.abs(jnp.dot(n, to_light))
    c = jnp.clip(c, 1 / np.sqrt(1 + SLOPE_LIMIT**2), 1.0)  # tan(theta) <= SLOPE_LIMIT
    tan = safe_sqrt(1 - c * c) / c
    return bias * (1 + tan)


def _receiver_depth(p, n, o, w, own, receiver: str, kind: str):
    """Depth of the receiver along the tap ray ``(o, w)``: its tangent plane's (``"plane"``) or
    its own (``"point"``)."""
    if receiver == "point":
        return own
    rel = p - o
    along = jnp.dot(rel, w)
    side = safe_norm(rel - along * w)
    num, den = jnp.dot(n, rel), jnp.dot(n, w)
    ok = jnp.abs(den) > jnp.finfo(w.dtype).tiny
    t = jnp.where(ok, num / jnp.where(ok, den, 1.0), own)  # double where: a parallel tap ray
    if kind == "point":
        ok = ok & (t > 0)  # the plane lies behind the light along this ray
    # A tap ray that misses the receiver plane falls back to the point's own depth; one that
    # meets it at a grazing angle is clamped (the plane stands for a curved surface only nearby).
    lim = side * _PLANE_SLOPE_CLAMP
    return jnp.where(ok, jnp.clip(t, along - lim, along + lim), own)


def _tap_rays(sm: ShadowMap, m, ii, jj):
    return jax.vmap(lambda i, j: _fetch(sm, m, i, j))(ii.reshape(-1), jj.reshape(-1))


def _texel_scale(sm: ShadowMap, m, u, v) -> Array:
    """Size of one texel at texel position ``(u, v)`` of map ``m``: radians for a point light
    (it shrinks towards a cube face's corners), world units for a directional light."""
    size = sm.size
    x, y = 2 * u / size - 1, 1 - 2 * v / size
    if sm.kind == "point":
        _, w0 = _ray_from_ndc(sm, m, x, y)
        _, w1 = _ray_from_ndc(sm, m, x + 2.0 / size, y)
        _, w2 = _ray_from_ndc(sm, m, x, y + 2.0 / size)
        return jnp.sqrt(safe_norm(w1 - w0) * safe_norm(w2 - w0))
    proj = sm.projection[0]
    return 2.0 / size / jnp.sqrt(jnp.abs(proj[0, 0] * proj[1, 1]))


def _segment_distance(a: Array, b: Array) -> Array:
    """Distance from the origin to the 2D segment ``a b``."""
    ab = b - a
    den = jnp.dot(ab, ab)
    t = jnp.clip(jnp.where(den > 0, -jnp.dot(a, ab) / jnp.where(den > 0, den, 1.0), 0.0), 0.0, 1.0)
    return safe_norm(a + t * ab)


def _soft_cover(sm: ShadowMap, f, o, w, own, b, temp, softness, texel):
    """How much candidate triangle ``f`` blocks the ray from ``o`` along unit ``w`` (the point's
    own ray to the light; the point at depth ``own``).

    In depth: ``sigmoid((own - b - depth_f) / temp)``, depth_f from the triangle's plane. Across:
    ``sigmoid(d / softness)`` with d the signed distance in texels from the ray to the triangle
    as the light sees it (> 0 inside; SoftRas, Liu et al. 2019, uses the same in screen space).
    Two triangles sharing an edge get ``s`` and ``1 - s`` there, so the coverage of a mesh sums
    to 1 across its inner edges and only its outline is soft.

    Returns ``(cover, faces_along_w)``: the second says which way the triangle winds as seen
    along the ray (a closed mesh's near and far layers wind oppositely).
    """
    tri = sm.triangles[f]
    helper = jnp.where(jnp.abs(w[1]) < 0.9, jnp.asarray([0.0, 1.0, 0.0], w.dtype), jnp.asarray([1.0, 0.0, 0.0], w.dtype))
    e1 = safe_normalize(jnp.cross(w, helper))
    e2 = jnp.cross(w, e1)
    rel = tri - o
    along = rel @ w
    if sm.kind == "point":
        # Gnomonic projection onto the plane one unit along the ray: texel scale is in radians,
        # which is what these coordinates are near the ray. A vertex behind the light has none.
        ok = jnp.all(along > 0)
        rel = rel / jnp.where(ok, along, 1.0)[:, None]
    else:
        ok = jnp.asarray(True)
    q = jnp.stack([rel @ e1, rel @ e2], -1) / texel  # (3, 2) texels, the ray at the origin
    nxt = jnp.roll(q, -1, axis=0)
    cross = nxt[:, 0] * q[:, 1] - nxt[:, 1] * q[:, 0]  # which side of each edge the origin is on
    area = jnp.sum(q[:, 0] * nxt[:, 1] - q[:, 1] * nxt[:, 0])
    inside = jnp.all(cross * area <= 0)
    dist = jnp.min(jax.vmap(_segment_distance)(q, nxt))
    signed = jnp.where(inside, dist, -dist)
    cover_across = jnp.where(ok & (area != 0), jax.nn.sigmoid(signed / softness), 0.0)
    depth = plane_depth(o, w, tri)
    depth = jnp.where(jnp.isfinite(depth), depth, own)  # a triangle seen edge-on blocks nothing
    facing = jnp.dot(jnp.cross(tri[1] - tri[0], tri[2] - tri[0]), w) >= 0
    return cover_across * jax.nn.sigmoid((own - b - depth) / temp), facing


def visibility_at(
    sm: ShadowMap,
    p: Float[Array, "3"],
    n: Float[Array, "3"],
    *,
    bias: Float[Array, ""],
    pcf: int = 1,
    smooth: bool = False,
    temperature: Float[Array, ""] | None = None,
    receiver: str = "plane",
    facing_check: bool = True,
) -> Float[Array, ""]:
    """Fraction of the light ``sm`` that reaches point ``p`` with unit normal ``n`` (one point;
    ``vmap`` over points). 1 = lit.

    Hard (``smooth=False``): the mean of the ``pcf x pcf`` depth comparisons
    ``stored + b >= receiver`` over the texels nearest ``p``, ``b`` from :func:`slope_bias`;
    0 where ``n`` faces away from the light (the receiver's own surface blocks it, as an exact
    shadow ray leaving the viewer's side of the surface finds).

    Smooth (``smooth=True``, differentiable in the light and the geometry): the winners of the
    ``(pcf + 4)^2`` texels around ``p`` and their mesh neighbours are candidate occluders, and
    each is tested against ``p``'s own ray to the light: in depth by
    ``sigmoid((own - b - depth) / temperature)`` (temperature ``b / 8`` unless given; depth from
    the candidate's plane), and across by a sigmoid of the ray's signed distance to the triangle
    as the light sees it, in texels, with softness ``pcf / 4`` (so the edge ramps over about
    ``pcf`` texels, like the box filter). Coverage is summed over the candidates (a mesh's
    triangles split each inner edge as ``s`` and ``1 - s``), separately for the two winding
    layers, and ``vis = 1 - min(1, max(layers))``. The result is continuous in the light
    position except where a candidate enters or leaves while still covering (rare: a triangle
    thinner than half a texel that is no winner's neighbour), and its gradient moves shadow edges
    the way the occluders and the point move, not the way the texel grid does. The texel
    indices only choose candidates; they carry no gradient.

    ``receiver``: ``"plane"`` (default) compares along each tap's ray with the point's tangent
    plane; ``"point"`` with the point's own depth (the textbook test, which needs a larger bias).
    ``facing_check=False`` leaves out the facing-away rule of the hard test (for pictures that
    show what the depth comparisons alone give).
    """
    if receiver not in ("plane", "point"):
        raise ValueError(f"visibility_at: receiver must be 'plane' or 'point', got {receiver!r}")
    dtype = p.dtype
    b = slope_bias(jnp.asarray(bias, dtype), n, _to_light(sm, p))
    own = _own_depth(sm, p)
    m, u, v = locate(sm, p)

    def compare(o, w, tri_idx, occupied):
        stored = plane_depth(o, w, sm.triangles[tri_idx])
        recv = _receiver_depth(p, n, o, w, own, receiver, sm.kind)
        # Double where: an empty texel's depth is inf; keep the arithmetic finite.
        stored = jnp.where(occupied, stored, recv + 1.0)
        return occupied, stored + b - recv

    if not smooth:
        r = (pcf - 1) / 2
        i0 = jnp.floor(v - r).astype(jnp.int32)
        j0 = jnp.floor(u - r).astype(jnp.int32)
        k = jnp.arange(pcf)
        ii, jj = jnp.meshgrid(i0 + k, j0 + k, indexing="ij")
        o, w, tri, occ = _tap_rays(sm, m, ii, jj)
        occ, diff = jax.vmap(compare)(o, w, tri, occ)
        lit = ~occ | (diff >= 0)
        # A receiver whose normal (facing the viewer) points away from the light has its own
        # surface between it and the light: in shadow, whatever the map says. (Near the light's
        # silhouette of a curved object the map's occluder is the receiver itself, within the
        # bias of it, so the taps alone would call such points lit.)
        faces_light = (jnp.dot(n, _to_light(sm, p)) > 0) | (not facing_check)
        return jax.lax.stop_gradient(jnp.where(faces_light, jnp.mean(lit.astype(dtype)), 0.0))

    temp = b * _TEMPERATURE_PER_BIAS if temperature is None else jnp.asarray(temperature, dtype)
    # Candidates: the winners of the (pcf + 4)^2 texels around the point. An edge's sigmoid
    # reaches 3 softness = 0.75 pcf texels out, inside the window's pcf / 2 + 2, so every front
    # triangle that covers the point's ray noticeably wins a texel there (for triangles of at
    # least about half a texel).
    width = pcf + 4
    j0 = jnp.floor(u).astype(jnp.int32) - width // 2
    i0 = jnp.floor(v).astype(jnp.int32) - width // 2
    k = jnp.arange(width)
    ii, jj = jnp.meshgrid(i0 + k, j0 + k, indexing="ij")
    _, _, tri, occ = _tap_rays(sm, m, ii, jj)
    n_faces = sm.triangles.shape[0]
    # And their neighbours: near the light's silhouette of a mesh its triangles are seen edge-on,
    # thinner than a texel, and may win no texel at all.
    nb = jnp.where(occ[:, None], sm.neighbours[tri], -1).reshape(-1)
    cand = jnp.concatenate([jnp.where(occ, tri, -1), nb])
    cand = jnp.sort(jnp.where(cand >= 0, cand, n_faces))
    first = jnp.concatenate([jnp.ones(1, bool), cand[1:] != cand[:-1]]) & (cand < n_faces)
    o = p - own * _light_ray_dir(sm, p)
    w = _light_ray_dir(sm, p)
    texel = _texel_scale(sm, m, u, v)
    softness = pcf / 4  # the sigmoid rises over about pcf texels, like a pcf-wide box
    cover, facing = jax.vmap(lambda f: _soft_cover(sm, f, o, w, own, b, temp, softness, texel))(
        jnp.minimum(cand, n_faces - 1))
    cover = jnp.where(first, cover, 0.0)
    # Summed, not multiplied: neighbours split an inner edge between them (s + (1 - s) = 1).
    # Triangles facing the light and facing away are summed apart (a closed mesh's near and far
    # sides each cover its whole outline once) and the larger sum counts, so that the two layers'
    # soft outlines are not added up.
    front = jnp.sum(jnp.where(facing, cover, 0.0))
    back = jnp.sum(jnp.where(facing, 0.0, cover))
    return 1.0 - jnp.minimum(jnp.maximum(front, back), 1.0)


# --------------------------------------------------------------------------------------------
# Entry points.


def light_visibility(
    sm: ShadowMap,
    points: Float[Array, "... 3"],
    normals: Float[Array, "... 3"],
    *,
    batch_size: int = 4096,
    **options,
) -> Float[Array, "..."]:
    """:func:`visibility_at` over any batch of points (in chunks of ``batch_size`` to bound
    memory); ``options`` are its keyword arguments (``bias``, ``pcf``, ``smooth``,
    ``temperature``, ``receiver``, ``facing_check``)."""
    shape = points.shape[:-1]
    pts = points.reshape(-1, 3)
    nrm = normals.reshape(-1, 3)

    def f(pn):
        return visibility_at(sm, pn[0], pn[1], **options)

    vis = jax.lax.map(f, jnp.stack([pts, nrm], 1), batch_size=min(batch_size, max(pts.shape[0], 1)))
    return vis.reshape(shape)


def _check_inputs(scene, positions, faces, points, normals) -> None:
    if not isinstance(scene, Scene):
        raise TypeError(f"shadow_visibility: scene must be a Scene (jaxgfx.load_scene), got {type(scene).__name__}")
    if positions.ndim != 2 or positions.shape[-1] != 3:
        raise ValueError(f"shadow_visibility: positions must have shape (V, 3), got {positions.shape}")
    if faces.ndim != 2 or faces.shape[-1] != 3 or not jnp.issubdtype(faces.dtype, jnp.integer):
        raise ValueError(f"shadow_visibility: faces must be integer with shape (F, 3), got {faces.dtype} {faces.shape}")
    if points.shape[-1:] != (3,) or normals.shape != points.shape:
        raise ValueError("shadow_visibility: points and normals must have the same shape (H, W, 3), got "
                         f"{points.shape} and {normals.shape}")
    r = scene.render
    if r.pcf < 1 or r.pcf % 2 == 0:
        raise ValueError(f"shadow_visibility: render.pcf must be an odd width >= 1, got {r.pcf}")
    if r.shadow_map_size < r.pcf + 2:
        raise ValueError(f"shadow_visibility: render.shadow_map_size ({r.shadow_map_size}) must exceed "
                         f"render.pcf + 2 ({r.pcf + 2}); use a larger map")


def shadow_maps(
    scene: Scene,
    positions: Float[Array, "V 3"],
    faces: Int[Array, "F 3"],
    points: Float[Array, "... 3"],
    *,
    mask: Bool[Array, "..."] | None = None,
) -> list[ShadowMap | None]:
    """The depth pass of every light of ``scene``: a :class:`ShadowMap` per shadow-casting light,
    ``None`` for the others (nothing is traced for them).

    ``points`` are the camera's visible points (any leading shape: one image, or all the
    supersamples of one), which a directional light's map is fitted to; ``mask`` says which are
    fragments (default: all finite points inside the geometry's box). The maps depend on the
    scene and on where the camera looks, not on a sample's offset, so a supersampled render
    builds them once and looks every sample up in them (:func:`maps_visibility`).
    """
    r = scene.render
    out: list = []
    receivers = None
    for light in scene.lights:
        if not casts_shadows(light):
            out.append(None)
            continue
        if receivers is None:
            lo, hi = jnp.min(positions, 0), jnp.max(positions, 0)
            pad = 1e-2 * jnp.max(hi - lo)
            flat = points.reshape(-1, 3)
            # Background pixels carry no fragment; points outside the geometry's box are not
            # receivers. (Keeping a few stray ones only loosens the fit.)
            ok = jnp.all(jnp.isfinite(flat) & (flat >= lo - pad) & (flat <= hi + pad), -1)
            if mask is not None:
                ok = ok & mask.reshape(-1)
            receivers = (flat, ok)
        out.append(depth_pass(light, positions, faces, size=r.shadow_map_size, receivers=receivers[0],
                              receiver_mask=receivers[1], pcf=r.pcf))
    return out


def maps_visibility(
    scene: Scene,
    maps: list[ShadowMap | None],
    points: Float[Array, "... 3"],
    normals: Float[Array, "... 3"],
) -> list[Float[Array, "..."] | None]:
    """The lookup of :func:`shadow_visibility` in maps built by :func:`shadow_maps`."""
    r = scene.render
    return [None if sm is None else light_visibility(sm, points, normals, bias=r.shadow_bias, pcf=r.pcf,
                                                     smooth=r.smooth_shadows)
            for sm in maps]


def shadow_visibility(
    scene: Scene,
    positions: Float[Array, "V 3"],
    faces: Int[Array, "F 3"],
    points: Float[Array, "H W 3"],
    normals: Float[Array, "H W 3"],
) -> list[Float[Array, "H W"] | None]:
    """The shadow term of every light of ``scene`` at the camera's visible points.

    Args:
      positions, faces: the scene's world-space triangles (what the camera rasterizes).
      points, normals: world positions and unit normals of the visible fragments.

    Returns one entry per light in ``scene.lights`` order: ``None`` for ambient lights and lights
    without ``cast_shadows`` (no depth pass is traced for them), else an (H, W) array in
    [0, 1], 1 = lit. Uses ``render.shadow_map_size``, ``render.shadow_bias`` (world units),
    ``render.pcf`` and ``render.smooth_shadows``. The same as :func:`shadow_maps` followed by
    :func:`maps_visibility`.
    """
    positions, faces = jnp.asarray(positions), jnp.asarray(faces)
    points, normals = jnp.asarray(points), jnp.asarray(normals)
    _check_inputs(scene, positions, faces, points, normals)
    return maps_visibility(scene, shadow_maps(scene, positions, faces, points), points, normals)


def texel_footprint(sm: ShadowMap, p: Float[Array, "3"], n: Float[Array, "3"]) -> Float[Array, ""]:
    """Side of a square with the area of the texel around ``p`` projected onto ``p``'s tangent
    plane (world units): what one shadow-map sample covers on the receiver."""
    m, u, v = locate(sm, p)
    size = sm.size
    x, y = 2 * u / size - 1, 1 - 2 * v / size
    h = 1.0 / size  # half a texel in NDC

    def on_plane(dx, dy):
        o, w = _ray_from_ndc(sm, m, x + dx, y + dy)
        t = jnp.dot(n, p - o) / jnp.dot(n, w)
        return o + t * w

    e1 = on_plane(h, 0.0) - on_plane(-h, 0.0)
    e2 = on_plane(0.0, h) - on_plane(0.0, -h)
    return jnp.sqrt(safe_norm(jnp.cross(e1, e2)))
