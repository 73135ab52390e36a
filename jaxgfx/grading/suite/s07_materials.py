"""Tests of exercise 07 (materials): exam answers 1's constraints, and the highlight half angle."""

from __future__ import annotations

import numpy as np

from ... import shading as S
from .. import _refs
from . import _quiz
from ._case import Case, call, f32

MODULE = "07_materials"
REFERENCE = "exam answers 1 constraints (checked against jaxgfx.shading presets); half angle: jaxgfx.grading._refs"

ZERO = [0.0, 0.0, 0.0]


def _rubber_rules() -> dict:
    # Exam answers 1: black rubber has no emission, ambient, diffuse or specular colour, and
    # "f = 1 or at least < 10".
    return {"emission": ["eq", ZERO], "ambient": ["eq", ZERO], "diffuse": ["eq", ZERO],
            "specular": ["eq", ZERO], "shininess": ["range", 1.0, 9.999]}


def _plastic_rules(color) -> dict:
    # Exam answers 1: no emission or ambient, Cd = the plastic's colour, Cs = (1, 1, 1) with
    # ks <= 1, f between 10 and 100.
    return {"emission": ["eq", ZERO], "ambient": ["eq", ZERO],
            "diffuse": ["eq", [float(c) for c in color], 1e-6, "the colour passed in"],
            "specular": ["white", 0.0, 1.0], "shininess": ["range", 10.0, 100.0]}


def _satisfies(preset: dict, rules: dict) -> bool:
    """Sanity check at build time: the library's presets must meet the rules they are graded by."""
    for key, rule in rules.items():
        v = np.asarray(preset[key], np.float64)
        if rule[0] == "eq" and not np.allclose(v, rule[1]):
            return False
        if rule[0] == "range" and not rule[1] <= float(v) <= rule[2]:
            return False
        if rule[0] == "white" and not (np.allclose(v, v[0]) and rule[1] < v[0] <= rule[2]):
            return False
    return True


def build(rng: np.random.Generator, *, hidden: bool, seed: int) -> list[Case]:
    cases = []
    if not _satisfies(S.BLACK_RUBBER, _rubber_rules()) or not _satisfies(S.GLOSSY_PLASTIC, _plastic_rules(
            S.GLOSSY_PLASTIC["diffuse"])):
        raise RuntimeError("jaxgfx.shading's material presets no longer meet exam answers 1's constraints")
    cases.append(Case(
        "black_rubber.constraints", "black_rubber", 2.0, [call()], [_rubber_rules()],
        {"kind": "constraints"}, forbid=("jaxgfx.shading.material_preset",),
        description="exam answers 1's black rubber",
    ))
    colors = f32(rng.uniform(0.05, 1.0, (3, 3)))
    cases.append(Case(
        "glossy_plastic.constraints", "glossy_plastic", 2.0, [call(c) for c in colors],
        [_plastic_rules(c) for c in colors], {"kind": "constraints", "partial": True},
        forbid=("jaxgfx.shading.material_preset",), description="exam answers 1's glossy plastic, any colour",
    ))
    fs = f32(np.concatenate([[1.0, 10.0, 100.0] if not hidden else [], rng.uniform(1, 100, 5)]))
    # acos near 1 amplifies: d acos/dx = -1/sqrt(1 - x^2) <= 8.5 at f = 100 (x = 0.9931); the
    # float32 2^(-1/f) is within 1 ulp (6e-8): 8.5 * 6e-8 * a few ~ 2e-6.
    cases.append(Case(
        "highlight_half_angle.values", "highlight_half_angle", 2.0, [call(fs)], [_refs.half_angle(fs)],
        {"kind": "allclose", "atol": 1e-5}, description="where cos^f falls to half: acos(2^(-1/f))",
    ))
    # Answer key from exam answers 1 (A: rubber Cs = 0; C: exponent sets the highlight size;
    # E: neither emits). B, D, F contradict it (plastic Cs is white, rubber f < 10, plastic Cd
    # is its colour).
    key, quiz_calls = frozenset({"A", "C", "E"}), [call()]
    if hidden:  # the same statements under other letters
        statements, key = _quiz.relettered(rng, _quiz.STATEMENTS, key)
        quiz_calls = [call(statements=statements)]
    cases.append(Case(
        "material_statements.quiz", "material_statements", 2.0, quiz_calls, [key],
        {"kind": "choice"}, tags=("concept",), description="true statements about the two materials",
    ))
    return cases
