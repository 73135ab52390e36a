"""Exercise 02: the camera and the viewing frustum (lecture notes 3, 3.1.1 and 3.1.2).

The pinhole camera of the notes (3.1.1): a point (x, y, z) seen through a pinhole at the origin
lands on the film at distance h as P = (h x / z + a, h y / z + b, h), (a, b) the film's offset.
As a matrix on homogeneous points, followed by the divide by the fourth coordinate (= z)::

    [ h  0  a  0 ]
    [ 0  h  b  0 ]
    [ 0  0  h  0 ]
    [ 0  0  1  0 ]

a and b sit in the THIRD column (they multiply z, so the divide leaves them as they are); the
notes print them in the fourth, which would divide the offset by z as well (docs/errata.md).

Camera space: the camera sits at the origin looking down -z, +y is up, +x to the right
(OpenGL). ``look_at`` takes world space to camera space. The perspective matrix of the notes
takes camera space to clip space::

    [ 1/rx   0          0                    0          ]
    [  0    1/ry        0                    0          ]
    [  0     0    (d0 + d1)/(d0 - d1)   2 d0 d1/(d0 - d1) ]
    [  0     0         -1                    0          ]

with rx = tan(fov_x / 2), ry = tan(fov_y / 2) the film's half-extents at distance 1 and
0 < d0 (near) < d1 (far). After the divide by w = -z: x_ndc = x / (rx (-z)), and
z_ndc = -(d0 + d1)/(d0 - d1) - 2 d0 d1 / ((d0 - d1) z), so z = -d0 gives -1 and z = -d1 gives +1.
Clip space keeps a point when -w <= x, y, z <= w (and w > 0).
"""

import jax.numpy as jnp


def half_extents(fov_y_deg, aspect):
    """Film half-extents ``(rx, ry)`` at unit distance from a vertical field of view.

    ry = tan(fov_y / 2) with fov_y converted from DEGREES to radians, rx = aspect * ry
    (aspect = width / height).

    Returns:
      tuple (rx, ry) of scalars.
    """
    ry = jnp.tan(jnp.deg2rad(jnp.asarray(fov_y_deg, jnp.result_type(float))) / 2)
    return aspect * ry, ry


def perspective(rx, ry, d0, d1):
    """The lecture notes' perspective matrix (4, 4), camera space to clip space (see above)."""
    rx, ry, d0, d1 = (jnp.asarray(v, jnp.result_type(float)) for v in (rx, ry, d0, d1))
    z = jnp.zeros_like(d0)
    return jnp.stack([
        jnp.stack([1 / rx, z, z, z]),
        jnp.stack([z, 1 / ry, z, z]),
        jnp.stack([z, z, (d0 + d1) / (d0 - d1), 2 * d0 * d1 / (d0 - d1)]),
        jnp.stack([z, z, -jnp.ones_like(d0), z]),
    ])


def look_at(eye, target, up):
    """World-to-camera matrix (4, 4) for a camera at ``eye`` looking at ``target``.

    back = normalise(eye - target) (camera +z), right = normalise(up x back) (camera +x),
    true_up = back x right (camera +y). The rotation has rows right, true_up, back; the last
    column is -R @ eye, so that the eye maps to the origin and the target onto the -z axis.
    """
    eye, target, up = (jnp.asarray(v, jnp.result_type(float)) for v in (eye, target, up))
    back = eye - target
    back = back / jnp.linalg.norm(back)
    right = jnp.cross(up, back)
    right = right / jnp.linalg.norm(right)
    true_up = jnp.cross(back, right)
    rot = jnp.stack([right, true_up, back])
    m = jnp.eye(4, dtype=eye.dtype).at[:3, :3].set(rot)
    return m.at[:3, 3].set(-rot @ eye)


def ndc_depth(z, d0, d1):
    """NDC depth of camera-space depth ``z`` (negative in front of the camera).

    z_ndc = (A z + B) / (-z) with A = (d0 + d1)/(d0 - d1), B = 2 d0 d1/(d0 - d1); the near plane
    z = -d0 maps to -1 and the far plane z = -d1 to +1. Works elementwise on arrays of z.
    """
    z = jnp.asarray(z, jnp.result_type(float))
    a = (d0 + d1) / (d0 - d1)
    b = 2 * d0 * d1 / (d0 - d1)
    return (a * z + b) / (-z)


def in_frustum(p_clip):
    """Whether clip-space points (N, 4) lie inside the view volume: w > 0 and
    -w <= x, y, z <= w. Returns a (N,) boolean array."""
    p = jnp.asarray(p_clip)
    w = p[:, 3:4]
    inside = jnp.all((p[:, :3] >= -w) & (p[:, :3] <= w), axis=1)
    return inside & (p[:, 3] > 0)


def pinhole(h, a, b):
    """The notes' pinhole matrix (4, 4) with film distance ``h`` and film offset ``(a, b)``
    (see above): (x, y, z, 1) maps to (h x + a z, h y + b z, h z, z)."""
    h, a, b = (jnp.asarray(v, jnp.result_type(float)) for v in (h, a, b))
    z, one = jnp.zeros_like(h), jnp.ones_like(h)
    return jnp.stack([
        jnp.stack([h, z, a, z]),
        jnp.stack([z, h, b, z]),
        jnp.stack([z, z, h, z]),
        jnp.stack([z, z, one, z]),
    ])


def pinhole_project(points, h, a, b):
    """Film points (N, 3) of points (N, 3) through the pinhole camera (z != 0):
    P = (h x / z + a, h y / z + b, h)."""
    p = jnp.asarray(points, jnp.result_type(float))
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    return jnp.stack([h * x / z + a, h * y / z + b, jnp.full_like(z, h)], axis=1)
