"""Exercise 06: the Phong reflection model (Phong 1975; lecture notes 2.2, exam answers 1).

With one white-or-coloured point light of intensity I (no distance falloff), the course model is

    C = Ce + Ca + I * (Cd max(0, n . wi) + Cs max(0, v . wr)^f)

where n is the unit surface normal, wi the unit vector from the point to the light, v the unit
vector from the point to the eye, and wr = 2 (n . wi) n - wi the mirror direction of wi about n.
The specular term is 0 where the light is behind the surface (n . wi <= 0). Surfaces are
two-sided: if n points away from the eye (n . v < 0) it is flipped first. Inputs are NOT assumed
to be unit length: normalise them.

Graded tests (10.5 points; run ``jaxgfx grade`` to check your work):

- ``reflect``: reflect.values (1)
- ``phong``: phong.values (3), phong.backlit (1), phong.unnormalised (1.5), phong.grazing (0.5), phong.jit (0.5)
- ``seed_sphere_k``: seed_sphere_k.value (1.5)
- ``phong_components``: phong_components.quiz (1.5)
"""

import jax.numpy as jnp  # noqa: F401 (for your solution)

COMPONENT_CHOICES = {
    "A": "light the surface gives off by itself, with no light source at all",
    "B": "a constant base colour standing in for light bounced around the environment",
    "C": "matte reflection, brighter when the light hits the surface head-on, the same from every view",
    "D": "the highlight, bright where the light's mirror direction points at the eye",
    "E": "how tight the highlight is: larger values give a smaller, sharper highlight",
    "F": "the fraction of light transmitted through the surface",
}


def reflect(w, n):
    """Mirror the unit vector ``w`` (pointing away from the surface) about the unit normal ``n``:
    wr = 2 (n . w) n - w."""
    raise NotImplementedError('reflect: not implemented yet (see the docstring above)')


def phong(p, n, eye, light_pos, light_color, *, emission, ambient, diffuse, specular, shininess):
    """Colour (3,) of the surface point ``p`` with normal ``n`` seen from ``eye`` (all (3,)),
    lit by a point light at ``light_pos`` with intensity ``light_color`` (3,).

    Material: ``emission`` Ce, ``ambient`` Ca, ``diffuse`` Cd, ``specular`` Cs (each (3,)) and
    ``shininess`` f (scalar).
    """
    raise NotImplementedError('phong: not implemented yet (see the docstring above)')


def seed_sphere_k(light=None):
    """The centre pixel of exam answers 1's sphere is (k, k, k): compute k with :func:`phong`.

    Sphere: radius 1 at the origin; camera at (3, 0, 0) looking along -x (the centre pixel's ray
    hits the sphere at h = (1, 0, 0), normal n = h); a white point light at ``light`` ((3,);
    default (2, 0, 1), the exam's; the grader also moves it); Ce = Ca = 0,
    Cd = Cs = (0.5, 0.5, 0.5), f = 1. Returns k as a scalar.
    """
    raise NotImplementedError('seed_sphere_k: not implemented yet (see the docstring above)')


def phong_components(choices=None):
    """Match each symbol of the model to its meaning among ``choices``.

    Args:
      choices: dict {letter: meaning}; default ``COMPONENT_CHOICES`` (the course's question; the
        grader also asks the same meanings under other letters).

    Returns:
      dict {"Ce": letter, "Ca": letter, "Cd": letter, "Cs": letter, "f": letter}.
    """
    raise NotImplementedError('phong_components: not implemented yet (see the docstring above)')
