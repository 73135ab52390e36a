"""Binning: visit every (triangle, candidate pixel) pair once, with work proportional to the
pixels each triangle can touch, never to pixels x triangles.

Each triangle's candidates are the pixels of its bounding box, ``K_t = rows x cols`` of them,
numbered ``k = 0..K_t-1`` row by row. Laid end to end they form one virtual list of
``P = sum_t K_t`` pairs; pair ``q`` belongs to the triangle ``t`` with
``start_t <= q < start_t + K_t`` (``start`` the exclusive prefix sum of ``K``; found per block by
a scatter of the block's triangle starts and a prefix sum, a load-balanced search).
The list is swept in blocks of ``budget`` pairs inside a ``lax.while_loop`` that runs
``ceil(P / budget)`` times. So:

- a sub-pixel triangle whose box holds no pixel centre costs nothing, one holding a single
  centre costs one pair (most of a 100k-triangle mesh at 256x256);
- a full-screen triangle is ``H x W`` pairs spread over as many blocks as it needs;
- nothing can overflow or be dropped: the trip count follows the data, and the peak memory is
  one block of pairs whatever the scene (no pixels x triangles buffer).

This is the "sort-free" form of tile binning: instead of assigning triangles to screen tiles
with a capacity per tile, pairs are generated per triangle and merged into the image by
scatter (the z-buffer minimum, or the soft rasterizer's sums), which needs no capacity at all.

The block body is supplied by the caller and called as ``body(carry, tri, i, j, valid)`` with
``tri, i, j, valid`` of shape ``(budget,)``. The sweep is a while loop, so it is not
reverse-differentiable; callers differentiate by recomputation (hard rasterizer) or a custom
VJP that sweeps again (soft rasterizer).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jaxtyping import Array, Int

__all__ = ["sweep", "pair_count", "DEFAULT_BUDGET"]

DEFAULT_BUDGET = 1 << 15  # pairs per block


def pair_count(boxes: Int[Array, "N 4"]) -> Int[Array, ""]:
    """Total number of (triangle, pixel) pairs the boxes ``(i0, j0, rows, cols)`` generate."""
    return jnp.sum(boxes[:, 2] * boxes[:, 3])


def _floor_divmod(k: Array, cols: Array, exact_float: bool) -> tuple[Array, Array]:
    """``(k // cols, k % cols)`` for ``0 <= k`` and ``cols >= 1``. With ``exact_float`` (the
    caller knows ``k < 2^22``) through a float32 division: ``(k + 1/2) / cols`` lies at least
    ``1 / (2 cols)`` from an integer, more than its rounding error, so the floor is exact; XLA
    on the CPU divides integers one lane at a time."""
    if not exact_float:
        return k // cols, k % cols
    q = jnp.floor((k.astype(jnp.float32) + 0.5) / cols.astype(jnp.float32)).astype(k.dtype)
    return q, k - q * cols


def sweep(
    boxes: Int[Array, "N 4"],
    body: Callable,
    carry,
    *,
    budget: int = DEFAULT_BUDGET,
    compacted: bool = False,
    max_pixels: int | None = None,
):
    """Call ``body`` on every (triangle, pixel) pair of the boxes ``(i0, j0, rows, cols)``.

    Returns the final ``carry``. Rows or cols of 0 mean the triangle has no pixels (skipped).
    With ``compacted`` the caller has already put every box with pixels first (any order) and
    only empty boxes after them, and ``body`` gets row indices of ``boxes`` as ``tri``; this
    skips the compaction pass over all ``N`` boxes.

    ``max_pixels``: a bound on any box's pixel count (``H * W``), which lets the pair's row and
    column be found with a float division when it is under ``2^22``.
    """
    n = boxes.shape[0]
    if n == 0:
        return carry
    area = boxes[:, 2] * boxes[:, 3]
    if compacted:
        order = jnp.arange(n, dtype=jnp.int32)
    else:
        # Keep only triangles with pairs, in order: then a block of ``budget`` pairs overlaps at
        # most ``budget`` consecutive triangles, which is what makes the per-block search cheap.
        live = area > 0
        n_live = jnp.sum(live)
        order = jnp.nonzero(live, size=n, fill_value=0)[0].astype(jnp.int32)
        area = jnp.where(jnp.arange(n) < n_live, area[order], 0)
    end = jnp.cumsum(area)  # inclusive prefix sum over the kept triangles
    start = end - area
    total = end[-1]
    kept = boxes if compacted else boxes[order]
    # One row per kept triangle: its first pair, box corner, columns and index; padded so that
    # a window of ``budget`` triangles can start anywhere.
    meta = jnp.stack([start, kept[:, 0], kept[:, 1], jnp.maximum(kept[:, 3], 1), order], axis=-1)
    pad = jnp.zeros((budget, 5), meta.dtype).at[:, 0].set(total)
    meta = jnp.concatenate([meta, pad])
    start = meta[:, 0]
    exact_float = max_pixels is not None and max_pixels < 2**22
    lane = jnp.arange(budget, dtype=jnp.int32)

    def cond(state):
        return state[0] * budget < total

    def step(state):
        block, inner = state
        q0 = block * budget
        # First kept triangle of the block (binary search of one scalar), then the triangle of
        # every pair by counting the starts that precede it (a scatter and a prefix sum; the
        # associative scan is several times faster than XLA's cumsum on the CPU).
        first = jnp.searchsorted(end, q0, side="right").astype(jnp.int32)
        rel = jax.lax.dynamic_slice(start, (first,), (budget,)) - q0
        marks = jnp.zeros(budget + 1, jnp.int32).at[jnp.clip(rel, 0, budget)].add(1)
        local = first + jax.lax.associative_scan(jnp.add, marks[:budget]) - 1
        q = q0 + lane
        m = meta[local]
        di, dj = _floor_divmod(q - m[:, 0], m[:, 3], exact_float)
        i, j, tri = m[:, 1] + di, m[:, 2] + dj, m[:, 4]
        return block + 1, body(inner, tri, i, j, q < total)

    return jax.lax.while_loop(cond, step, (jnp.int32(0), carry))[1]
