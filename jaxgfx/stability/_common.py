"""What several groups of cases share: the float32 epsilon, the image side, gradients of a
render, and a finiteness test over a gradient tree."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..render import render

EPS32 = float(np.finfo(np.float32).eps)  # 1.19e-7
N = 16  # image side shared by the cases: one compiled program serves several of them


def finite_tree(tree) -> bool:
    """Whether every inexact array leaf of ``tree`` is finite everywhere."""
    return all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(eqx.filter(tree, eqx.is_inexact_array)))


def scene_grad(scene):
    """d(sum of the image)/d(every float leaf), reverse mode through ``jaxgfx.render`` (which
    is jitted: the linearised program is compiled once per scene structure and reused)."""
    return eqx.filter_grad(lambda sc: render(sc).sum())(scene)


def light_grad(scene) -> np.ndarray:
    """d(sum of the image)/d(position of the first light), float64."""
    return np.asarray(scene_grad(scene).lights[0].position, np.float64)
