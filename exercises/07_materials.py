"""Exercise 07: materials in the Phong model, black rubber versus glossy plastic (exam answers 1).

A Phong material is five numbers: emission Ce, ambient Ca, diffuse Cd, specular Cs (colours)
and the specular exponent f. The exam's two examples:

- black rubber: no emission, no ambient, black diffuse Cd = (0, 0, 0), no specular
  Cs = (0, 0, 0), and a low exponent f = 1 (at least below 10);
- glossy plastic: no emission or ambient, Cd = the plastic's colour (r, g, b), a white highlight
  Cs = ks (1, 1, 1) with 0 < ks <= 1, and a high exponent f between 10 and 100.

The exponent sets the highlight's size: the specular lobe max(0, v . wr)^f falls to half its peak
where cos(angle)^f = 1/2, at the half angle acos(2^(-1/f)).

Graded tests (8 points; run ``jaxgfx grade`` to check your work):

- ``black_rubber``: black_rubber.constraints (2)
- ``glossy_plastic``: glossy_plastic.constraints (2)
- ``highlight_half_angle``: highlight_half_angle.values (2)
- ``material_statements``: material_statements.quiz (2)
"""

import jax.numpy as jnp  # noqa: F401 (for your solution)

STATEMENTS = {
    "A": "black rubber has no specular highlight: Cs = (0, 0, 0)",
    "B": "the highlight of glossy plastic takes the colour of the plastic",
    "C": "a larger specular exponent f gives a smaller, sharper highlight",
    "D": "black rubber needs a specular exponent above 100",
    "E": "neither material emits light: Ce = (0, 0, 0)",
    "F": "the diffuse colour of glossy plastic is white whatever the colour of the plastic",
}


def black_rubber():
    """The black rubber material as a dict with keys ``emission``, ``ambient``, ``diffuse``,
    ``specular`` ((3,) each) and ``shininess`` (scalar)."""
    raise NotImplementedError('black_rubber: not implemented yet (see the docstring above)')


def glossy_plastic(color):
    """Glossy plastic of diffuse colour ``color`` (3,), as a dict like :func:`black_rubber`."""
    raise NotImplementedError('glossy_plastic: not implemented yet (see the docstring above)')


def highlight_half_angle(shininess):
    """Angle (radians) between v and wr at which the specular lobe cos^f drops to half its peak:
    acos(2^(-1/f)). Works elementwise."""
    raise NotImplementedError('highlight_half_angle: not implemented yet (see the docstring above)')


def material_statements(statements=None):
    """The set of letters of the TRUE statements among ``statements`` (dict {letter: statement};
    default ``STATEMENTS``, the course's question)."""
    raise NotImplementedError('material_statements: not implemented yet (see the docstring above)')
