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

Graded tests (11.5 points; run ``jaxgfx grade`` to check your work):

- ``half_extents``: half_extents.values (1)
- ``perspective``: perspective.values (2), perspective.jit (0.5)
- ``look_at``: look_at.values (2)
- ``ndc_depth``: ndc_depth.values (1), ndc_depth.near_far (1)
- ``in_frustum``: in_frustum.values (1)
- ``pinhole``: pinhole.values (1)
- ``pinhole_project``: pinhole_project.values (1.5), pinhole_project.jit (0.5)
"""

import jax.numpy as jnp  # noqa: F401 (for your solution)


def half_extents(fov_y_deg, aspect):
    """Film half-extents ``(rx, ry)`` at unit distance from a vertical field of view.

    ry = tan(fov_y / 2) with fov_y converted from DEGREES to radians, rx = aspect * ry
    (aspect = width / height).

    Returns:
      tuple (rx, ry) of scalars.
    """
    raise NotImplementedError('half_extents: not implemented yet (see the docstring above)')


def perspective(rx, ry, d0, d1):
    """The lecture notes' perspective matrix (4, 4), camera space to clip space (see above)."""
    raise NotImplementedError('perspective: not implemented yet (see the docstring above)')


def look_at(eye, target, up):
    """World-to-camera matrix (4, 4) for a camera at ``eye`` looking at ``target``.

    back = normalise(eye - target) (camera +z), right = normalise(up x back) (camera +x),
    true_up = back x right (camera +y). The rotation has rows right, true_up, back; the last
    column is -R @ eye, so that the eye maps to the origin and the target onto the -z axis.
    """
    raise NotImplementedError('look_at: not implemented yet (see the docstring above)')


def ndc_depth(z, d0, d1):
    """NDC depth of camera-space depth ``z`` (negative in front of the camera).

    z_ndc = (A z + B) / (-z) with A = (d0 + d1)/(d0 - d1), B = 2 d0 d1/(d0 - d1); the near plane
    z = -d0 maps to -1 and the far plane z = -d1 to +1. Works elementwise on arrays of z.
    """
    raise NotImplementedError('ndc_depth: not implemented yet (see the docstring above)')


def in_frustum(p_clip):
    """Whether clip-space points (N, 4) lie inside the view volume: w > 0 and
    -w <= x, y, z <= w. Returns a (N,) boolean array."""
    raise NotImplementedError('in_frustum: not implemented yet (see the docstring above)')


def pinhole(h, a, b):
    """The notes' pinhole matrix (4, 4) with film distance ``h`` and film offset ``(a, b)``
    (see above): (x, y, z, 1) maps to (h x + a z, h y + b z, h z, z)."""
    raise NotImplementedError('pinhole: not implemented yet (see the docstring above)')


def pinhole_project(points, h, a, b):
    """Film points (N, 3) of points (N, 3) through the pinhole camera (z != 0):
    P = (h x / z + a, h y / z + b, h)."""
    raise NotImplementedError('pinhole_project: not implemented yet (see the docstring above)')
