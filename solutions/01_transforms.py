"""Exercise 01: transformations and homogeneous coordinates (lecture notes 1.1-1.2, exam 3).

A point p = (x, y, z) becomes the homogeneous column (x, y, z, 1); a 4x4 matrix M acts on it from
the left, p' = M p, and the result is divided by its last entry w (1 for affine maps). All
matrices are row-major arrays: ``m[row, column]``. Angles are radians; rotations are
right-handed and active (they move points counter-clockwise when the axis points at you).

    R_z(theta) = [[cos -sin 0], [sin cos 0], [0 0 1]]   (R_x, R_y alike, lecture notes 1.1)
    S = diag(s1, s2, s3)        (the notes print diag(s1, s1, s3): a typo, the middle entry is s2)
    T(t) = [[I t], [0 1]]       (translation needs the fourth coordinate: it is not linear in 3D)
"""

import jax.numpy as jnp

# Choices for describe_exam_matrices (exam answers 3: T1..T4 left-multiply a point p).
MATRIX_CHOICES = {
    "A": "does nothing (identity)",
    "B": "translates by 1 along the z-axis",
    "C": "translates by 1 along the x-axis",
    "D": "rotates by -90 degrees about z (90 degrees clockwise seen from +z)",
    "E": "rotates by +90 degrees about z (counter-clockwise seen from +z)",
    "F": "shears perpendicular to z: x += z and y += z",
    "G": "scales z by 2",
}


# Exam 3's matrices (the course's question for describe_exam_matrices).
EXAM_MATRICES = {
    "T1": [[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
    "T2": [[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1], [0, 0, 0, 1]],
    "T3": [[0.0, 1, 0, 0], [-1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
    "T4": [[1.0, 0, 1, 0], [0, 1, 1, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
}


def _embed(r):
    """A 3x3 linear map as a 4x4 homogeneous matrix."""
    return jnp.eye(4, dtype=r.dtype).at[:3, :3].set(r)


def rotate_x(theta):
    """4x4 rotation by ``theta`` radians about +x: rows (1 0 0), (0 c -s), (0 s c).

    Args:
      theta: angle in radians (a scalar; works under jit and vmap).
    Returns:
      (4, 4) float array.
    """
    t = jnp.asarray(theta, dtype=jnp.result_type(float))
    c, s = jnp.cos(t), jnp.sin(t)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return _embed(jnp.stack([jnp.stack([o, z, z]), jnp.stack([z, c, -s]), jnp.stack([z, s, c])]))


def rotate_y(theta):
    """4x4 rotation by ``theta`` radians about +y: rows (c 0 s), (0 1 0), (-s 0 c)."""
    t = jnp.asarray(theta, dtype=jnp.result_type(float))
    c, s = jnp.cos(t), jnp.sin(t)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return _embed(jnp.stack([jnp.stack([c, z, s]), jnp.stack([z, o, z]), jnp.stack([-s, z, c])]))


def rotate_z(theta):
    """4x4 rotation by ``theta`` radians about +z: rows (c -s 0), (s c 0), (0 0 1).

    ``rotate_z(pi / 2)`` maps the point (1, 0, 0) to (0, 1, 0).
    """
    t = jnp.asarray(theta, dtype=jnp.result_type(float))
    c, s = jnp.cos(t), jnp.sin(t)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return _embed(jnp.stack([jnp.stack([c, -s, z]), jnp.stack([s, c, z]), jnp.stack([z, z, o])]))


def translate(t):
    """4x4 translation by ``t = (tx, ty, tz)``: the identity with ``t`` in the last column."""
    t = jnp.asarray(t, dtype=jnp.result_type(float))
    return jnp.eye(4, dtype=t.dtype).at[:3, 3].set(t)


def scale(s):
    """4x4 scaling by ``s = (s1, s2, s3)``: diag(s1, s2, s3, 1)."""
    s = jnp.asarray(s, dtype=jnp.result_type(float))
    return _embed(jnp.diag(s))


def transform_point(m, p):
    """Apply the 4x4 matrix ``m`` to the 3D point ``p``: append w = 1, multiply ``m @ p_h``,
    divide by the resulting w (which matters for projective matrices).

    Args:
      m: (4, 4) matrix acting on column vectors from the left.
      p: (3,) point.
    Returns:
      (3,) transformed point.
    """
    ph = jnp.concatenate([jnp.asarray(p), jnp.ones((1,), jnp.asarray(p).dtype)])
    q = jnp.asarray(m) @ ph
    return q[:3] / q[3]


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
    r = jnp.asarray(rotation)
    return jnp.asarray(p_local) @ r.T + jnp.asarray(translation)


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
    matrices = EXAM_MATRICES if matrices is None else matrices
    # The matrix of each choice: a rotation by -90 degrees sends (1, 0, 0) to (0, -1, 0)
    # (clockwise seen from +z); x' = x + z, y' = y + z slides layers of constant z sideways, a shear.
    of_choice = {
        "A": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
        "B": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1], [0, 0, 0, 1]],
        "C": [[1, 0, 0, 1], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
        "D": [[0, 1, 0, 0], [-1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
        "E": [[0, -1, 0, 0], [1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
        "F": [[1, 0, 1, 0], [0, 1, 1, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
        "G": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 2, 0], [0, 0, 0, 1]],
    }

    def letter(m):
        m = jnp.asarray(m, jnp.float32)
        return next(k for k, c in of_choice.items() if bool(jnp.allclose(m, jnp.asarray(c, jnp.float32), atol=1e-6)))

    return {name: letter(m) for name, m in matrices.items()}
