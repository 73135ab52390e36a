"""Exercise 01: transformations and homogeneous coordinates (lecture notes 1.1-1.2, exam 3).

A point p = (x, y, z) becomes the homogeneous column (x, y, z, 1); a 4x4 matrix M acts on it from
the left, p' = M p, and the result is divided by its last entry w (1 for affine maps). All
matrices are row-major arrays: ``m[row, column]``. Angles are radians; rotations are
right-handed and active (they move points counter-clockwise when the axis points at you).

    R_z(theta) = [[cos -sin 0], [sin cos 0], [0 0 1]]   (R_x, R_y alike, lecture notes 1.1)
    S = diag(s1, s2, s3)        (the notes print diag(s1, s1, s3): a typo, the middle entry is s2)
    T(t) = [[I t], [0 1]]       (translation needs the fourth coordinate: it is not linear in 3D)

Graded tests (10.5 points; run ``jaxgfx grade`` to check your work):

- ``rotate_x``: rotate_x.values (1)
- ``rotate_y``: rotate_y.values (1)
- ``rotate_z``: rotate_z.values (1), rotate_z.jit (0.5), rotate_z.vmap (0.5)
- ``translate``: translate.values (1)
- ``scale``: scale.values (1)
- ``transform_point``: transform_point.values (1)
- ``local_to_world``: local_to_world.values (1.5)
- ``describe_exam_matrices``: describe_exam_matrices.quiz (2)
"""

import jax.numpy as jnp  # noqa: F401 (for your solution)

MATRIX_CHOICES = {
    "A": "does nothing (identity)",
    "B": "translates by 1 along the z-axis",
    "C": "translates by 1 along the x-axis",
    "D": "rotates by -90 degrees about z (90 degrees clockwise seen from +z)",
    "E": "rotates by +90 degrees about z (counter-clockwise seen from +z)",
    "F": "shears perpendicular to z: x += z and y += z",
    "G": "scales z by 2",
}

EXAM_MATRICES = {
    "T1": [[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
    "T2": [[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1], [0, 0, 0, 1]],
    "T3": [[0.0, 1, 0, 0], [-1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
    "T4": [[1.0, 0, 1, 0], [0, 1, 1, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
}


def rotate_x(theta):
    """4x4 rotation by ``theta`` radians about +x: rows (1 0 0), (0 c -s), (0 s c).

    Args:
      theta: angle in radians (a scalar; works under jit and vmap).
    Returns:
      (4, 4) float array.
    """
    raise NotImplementedError('rotate_x: not implemented yet (see the docstring above)')


def rotate_y(theta):
    """4x4 rotation by ``theta`` radians about +y: rows (c 0 s), (0 1 0), (-s 0 c)."""
    raise NotImplementedError('rotate_y: not implemented yet (see the docstring above)')


def rotate_z(theta):
    """4x4 rotation by ``theta`` radians about +z: rows (c -s 0), (s c 0), (0 0 1).

    ``rotate_z(pi / 2)`` maps the point (1, 0, 0) to (0, 1, 0).
    """
    raise NotImplementedError('rotate_z: not implemented yet (see the docstring above)')


def translate(t):
    """4x4 translation by ``t = (tx, ty, tz)``: the identity with ``t`` in the last column."""
    raise NotImplementedError('translate: not implemented yet (see the docstring above)')


def scale(s):
    """4x4 scaling by ``s = (s1, s2, s3)``: diag(s1, s2, s3, 1)."""
    raise NotImplementedError('scale: not implemented yet (see the docstring above)')


def transform_point(m, p):
    """Apply the 4x4 matrix ``m`` to the 3D point ``p``: append w = 1, multiply ``m @ p_h``,
    divide by the resulting w (which matters for projective matrices).

    Args:
      m: (4, 4) matrix acting on column vectors from the left.
      p: (3,) point.
    Returns:
      (3,) transformed point.
    """
    raise NotImplementedError('transform_point: not implemented yet (see the docstring above)')


def local_to_world(rotation, translation, p_local):
    """Object (local) frame to world frame WITHOUT homogeneous coordinates (exam answers 3):
    first rotate, then translate, ``p_world = R p_local + t``.

    Args:
      rotation: (3, 3) rotation matrix R (the object's axes as columns, in world coordinates).
      translation: (3,) position t of the object's origin in the world.
      p_local: (N, 3) points in the object's frame.
    Returns:
      (N, 3) points in the world frame.
    """
    raise NotImplementedError('local_to_world: not implemented yet (see the docstring above)')


def describe_exam_matrices(matrices=None):
    """What each matrix does when it left-multiplies a point p = (x, y, z, w).

    Args:
      matrices: dict {name: (4, 4) matrix}; default ``EXAM_MATRICES`` (exam 3's T1..T4, the
        course's question; the grader also asks about other matrices)::

        T1 = I                     T2 = [[1 0 0 0], [0 1 0 0], [0 0 1 1], [0 0 0 1]]
        T3 = [[0 1 0 0], [-1 0 0 0], [0 0 1 0], [0 0 0 1]]
        T4 = [[1 0 1 0], [0 1 1 0], [0 0 1 0], [0 0 0 1]]

    Returns:
      dict {name: letter} with letters from ``MATRIX_CHOICES``.
    """
    raise NotImplementedError('describe_exam_matrices: not implemented yet (see the docstring above)')
