"""The G-buffer shared by the hard and the soft rasterizer, and attribute interpolation.

A ``Fragments`` says, for each sample (a pixel of ``rasterize``, or a pixel-triangle pair of the
soft rasterizer), which triangle it sees and where on it: the triangle id, the perspective-correct
barycentric coordinates with respect to that triangle's three vertices, and the NDC depth. Shading
reads nothing else, so it does not care which rasterizer ran (nvdiffrast's design).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

__all__ = ["Fragments", "interpolate"]


class Fragments(eqx.Module):
    """Per-sample G-buffer; leading dimensions ``*S`` are ``(H, W)`` for :func:`rasterize`.

    Attributes:
      tri_id: ``(*S,)`` int32 index into the ``faces`` given to the rasterizer; -1 where empty.
        For a triangle cut by the near plane it is still the original face's index.
      bary: ``(*S, 3)`` perspective-correct barycentric coordinates with respect to the original
        face's vertices (they sum to 1; zeros where empty).
      depth: ``(*S,)`` NDC depth z/w in [-1, 1] (-1 at the near plane); +inf where empty.
      dist: soft rasterizer only (``None`` otherwise): signed squared distance from the sample
        to the triangle's boundary, negative inside, with square pixels of size
        ``2 / min(H, W)`` (PyTorch3D's ``dists``, in its units).
    """

    tri_id: Int[Array, "*S"]
    bary: Float[Array, "*S 3"]
    depth: Float[Array, "*S"]
    dist: Float[Array, "*S"] | None = None

    @property
    def mask(self) -> Array:
        """True where a triangle was drawn."""
        return self.tri_id >= 0


def check_faces(name: str, faces) -> Array:
    """``faces`` as an array of ``(F, 3)`` integer vertex indices, or a ValueError naming them."""
    faces = jnp.asarray(faces)
    if faces.ndim != 2 or faces.shape[-1] != 3:
        raise ValueError(f"{name}: faces must be (F, 3) vertex indices, got shape {faces.shape}")
    if not jnp.issubdtype(faces.dtype, jnp.integer):
        raise ValueError(f"{name}: faces must be integers, got {faces.dtype}; use faces.astype(jnp.int32)")
    return faces


def interpolate(
    attributes: Float[Array, "V C"], faces: Int[Array, "F 3"], fragments: Fragments
) -> Float[Array, "*S C"]:
    """Vertex attributes interpolated with the fragments' barycentrics; 0 where empty.

    Perspective-correct because the barycentrics are. Differentiable in ``attributes`` and, through
    ``fragments.bary``, in the clip-space positions the fragments were computed from.
    """
    attributes = jnp.asarray(attributes)
    if attributes.ndim != 2:
        raise ValueError(f"interpolate: attributes must have shape (V, C), got {attributes.shape}; "
                         "add a trailing axis for a scalar attribute: a[:, None]")
    if not jnp.issubdtype(attributes.dtype, jnp.floating):
        # The barycentrics are cast to the attributes' dtype below: integers would truncate them.
        attributes = attributes.astype(jnp.asarray(fragments.bary).dtype)
    faces = check_faces("interpolate", faces)
    if not isinstance(faces, jax.core.Tracer) and faces.size:
        # A gather clamps out-of-range indices: an attribute table shorter than the mesh would
        # silently repeat its last row.
        f = np.asarray(faces)
        if f.min() < 0 or f.max() >= attributes.shape[0]:
            raise ValueError(f"interpolate: faces index vertices {f.min()}..{f.max()} but attributes "
                             f"has {attributes.shape[0]} rows; pass one row per vertex, (V, C)")
    tri = jnp.maximum(fragments.tri_id, 0)
    corner = attributes[faces[tri]]  # (*S, 3, C)
    out = jnp.einsum("...k,...kc->...c", fragments.bary.astype(attributes.dtype), corner)
    return jnp.where(fragments.mask[..., None], out, 0.0)
