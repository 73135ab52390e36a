"""The course's quiz questions and their hidden variants.

A quiz takes its question as an argument (default: the course's question, as printed in the
exercise module). The public test asks the course's question; a hidden test asks the same
statements under other letters (or in another order), so its answer differs and a submission
that returns the public answer unread fails it. The answer keys cite the exam (see each builder).
"""

from __future__ import annotations

import numpy as np

__all__ = ["relettered"]

# The course's questions, as the exercise modules print them (tests/test_grading.py checks they agree).

MATRIX_CHOICES = {
    "A": "does nothing (identity)",
    "B": "translates by 1 along the z-axis",
    "C": "translates by 1 along the x-axis",
    "D": "rotates by -90 degrees about z (90 degrees clockwise seen from +z)",
    "E": "rotates by +90 degrees about z (counter-clockwise seen from +z)",
    "F": "shears perpendicular to z: x += z and y += z",
    "G": "scales z by 2",
}

COMPONENT_CHOICES = {
    "A": "light the surface gives off by itself, with no light source at all",
    "B": "a constant base colour standing in for light bounced around the environment",
    "C": "matte reflection, brighter when the light hits the surface head-on, the same from every view",
    "D": "the highlight, bright where the light's mirror direction points at the eye",
    "E": "how tight the highlight is: larger values give a smaller, sharper highlight",
    "F": "the fraction of light transmitted through the surface",
}

STATEMENTS = {
    "A": "black rubber has no specular highlight: Cs = (0, 0, 0)",
    "B": "the highlight of glossy plastic takes the colour of the plastic",
    "C": "a larger specular exponent f gives a smaller, sharper highlight",
    "D": "black rubber needs a specular exponent above 100",
    "E": "neither material emits light: Ce = (0, 0, 0)",
    "F": "the diffuse colour of glossy plastic is white whatever the colour of the plastic",
}

STEP_CHOICES = {
    "A": "render the scene from the camera",
    "B": "for each pixel, compare its light-space depth with the stored depth: greater means shadow",
    "C": "render the scene from the light source's position",
    "D": "transform each visible pixel's position into the light's coordinates",
    "E": "save the depth buffer of that render (the shadow map)",
}

ADVANTAGE_STATEMENTS = {
    "A": "works for any geometry that can be rasterized",
    "B": "needs no silhouette edges",
    "C": "generates no additional geometry",
    "D": "needs no special case when the camera itself is inside a shadow",
    "E": "has no depth-bias problems (no acne)",
    "F": "has no aliasing: shadow edges are exact at every pixel",
    "G": "handles omnidirectional point lights easily",
    "H": "costs one extra render per light and does not add fill-rate cost",
}

FIX_CHOICES = {
    "A": "add a depth bias to the comparison",
    "B": "percentage-closer filtering (average the test over neighbouring texels)",
    "C": "lower the shadow map's resolution",
    "D": "move the light closer to the scene",
}

TERM_CHOICES = {
    "a": "light emitted by P itself towards wo",
    "b": "light arriving at P from the direction wi",
    "c": "how much of the light arriving from wi is scattered towards wo (the BRDF)",
    "d": "the cosine between the incoming direction and the normal at P (foreshortening)",
    "e": "the light leaving P towards wo (the unknown)",
    "f": "the solid angle of the light source",
}

DIFFICULTY_STATEMENTS = {
    "A": "the unknown L appears on both sides of the equation, inside the integral",
    "B": "the integral has no closed form in general, so it must be estimated numerically",
    "C": "shadowing by other objects makes the integrand discontinuous",
    "D": "the BRDF of a diffuse surface is zero",
    "E": "choosing samples for low noise and short render times is not trivial",
    "F": "the cosine term makes the integral negative",
}


def _rename(answer, perm: dict):
    if isinstance(answer, str) and len(answer) > 1:  # an ordering: one letter per step
        return "".join(perm[c] for c in answer)
    if isinstance(answer, str):
        return perm[answer]
    if isinstance(answer, frozenset):
        return frozenset(perm[c] for c in answer)
    raise TypeError(f"cannot rename answer {answer!r}")


def relettered(rng: np.random.Generator, question: dict, answer, *, keyed_by_letter: bool = False):
    """The question with its statements under permuted letters, and the answer that goes with it.

    ``answer`` is a letter set or a string of letters (an ordering), or a dict whose values are
    letters, or (``keyed_by_letter``) a dict from each letter to its verdict. The permutation is
    drawn until every part of the answer differs from the public one, so that the public answer
    earns nothing, partial credit included; a dict keyed by letter keeps only the statements
    whose verdict then differs.
    """
    letters = sorted(question)
    for _ in range(1000):
        perm = dict(zip(letters, (letters[i] for i in rng.permutation(len(letters))), strict=True))
        new_q = dict(sorted((perm[k], question[k]) for k in letters))
        if keyed_by_letter:
            moved = {perm[k]: v for k, v in answer.items()}
            keep = sorted(k for k in moved if moved[k] != answer.get(k))
            if len(keep) >= 2:
                return {k: new_q[k] for k in keep}, {k: moved[k] for k in keep}
        elif isinstance(answer, dict):
            new_a = {k: _rename(v, perm) for k, v in answer.items()}
            if all(new_a[k] != answer[k] for k in answer):
                return new_q, new_a
        else:
            new_a = _rename(answer, perm)
            if new_a != answer:
                return new_q, new_a
    raise RuntimeError("no permutation of the letters changes the answer")
