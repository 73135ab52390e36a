"""The BVH walk (jaxgfx.accel) against brute force in float64 numpy, on random triangle soups
and random rays: one ray at a time, batched (the work queue), with a shared origin, and any-hit."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgfx.accel import LEAF_SIZE, build_bvh, bvh_closest, threads

# Compiling is most of this module's time: its programs are compiled unoptimised
# (tests/conftest.py, unoptimised_programs).
pytestmark = pytest.mark.usefixtures("unoptimised_programs")


def _soup(rng, n):
    """``n`` random triangles of assorted sizes in [-1, 1]^3, some of them thin slivers."""
    centre = rng.uniform(-1, 1, (n, 1, 3))
    size = rng.uniform(0.02, 0.4, (n, 1, 1))
    return centre + size * rng.normal(size=(n, 3, 3))


def _brute(tris, o, d, t_min, t_max):
    """Closest hit in (t_min, t_max) per ray by Moller-Trumbore in float64: (index or -1, t)."""
    v0, e1, e2 = tris[:, 0], tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    p = np.cross(d[:, None], e2[None])
    det = np.einsum("tk,rtk->rt", e1, p)
    ok = np.abs(det) > 1e-12
    inv = 1 / np.where(ok, det, 1)
    s = o[:, None] - v0[None]
    u = np.einsum("rtk,rtk->rt", s, p) * inv
    q = np.cross(s, e1[None])
    v = np.einsum("rk,rtk->rt", d, q) * inv
    t = np.einsum("tk,rtk->rt", e2, q) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > t_min[:, None]) & (t < t_max[:, None])
    t = np.where(hit, t, np.inf)
    k = np.argmin(t, 1)
    tk = t[np.arange(len(o)), k]
    return np.where(np.isfinite(tk), k, -1), tk


def test_walk_matches_brute_force():
    rng = np.random.default_rng(0)
    n_tri = 397  # not a multiple of the leaf size or the queue's lanes
    tris = _soup(rng, n_tri)
    bvh = build_bvh(tris)
    n = 700
    o = rng.normal(size=(n, 3)) * 2.5
    o[:50] = rng.uniform(-0.5, 0.5, (50, 3))  # origins inside the tree's boxes
    d = rng.normal(size=(n, 3)) - 0.3 * o
    d[:20, rng.integers(0, 3)] = 0.0  # axis-parallel directions: 1/d = inf in the slab test
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t_min = np.where(rng.uniform(size=n) < 0.2, rng.uniform(0, 1.5, n), 0.0)
    t_max = np.where(rng.uniform(size=n) < 0.3, rng.uniform(0.5, 3.0, n), np.inf)
    # The triangles as the BVH stores them (float32), so that both sides test the same ones.
    tris32 = np.asarray(jnp.asarray(tris, jnp.float32), np.float64)
    k_ref, t_ref = _brute(tris32, o, d, t_min, t_max)
    assert 100 < (k_ref >= 0).sum() < n - 100  # both hits and misses are exercised

    args = tuple(jnp.asarray(x, jnp.float32) for x in (o, d, t_min, t_max))
    k, t = jax.jit(jax.vmap(lambda *a: bvh_closest(bvh, *a)))(*args)
    k, t = np.asarray(k), np.asarray(t)
    # float32 against float64 decides differently only for rays grazing an edge or two
    # triangles at the same distance: allow a few such rays, and then the same distance.
    same = k == k_ref
    assert same.mean() > 0.99
    hit = same & (k >= 0)
    np.testing.assert_allclose(t[hit], t_ref[hit], rtol=1e-4, atol=1e-5)
    differ = ~same
    assert np.all(np.abs(t[differ & (k >= 0) & (k_ref >= 0)] - t_ref[differ & (k >= 0) & (k_ref >= 0)]) < 1e-3)

    # One ray at a time (no vmap: the plain walk) gives the same as the batched queue.
    one_ray = jax.jit(lambda *a: bvh_closest(bvh, *a))
    for i in range(0, n, 97):
        ki, ti = one_ray(*(a[i] for a in args))
        assert int(ki) == k[i] and (float(ti) == t[i] or not np.isfinite(t[i]))

    # Any hit: a hit exactly when the closest hit exists, at a distance inside the interval.
    ka, ta = jax.jit(jax.vmap(lambda *a: bvh_closest(bvh, *a, any_hit=True)))(*args)
    ka, ta = np.asarray(ka), np.asarray(ta)
    np.testing.assert_array_equal(ka >= 0, k >= 0)
    inside = ka >= 0
    assert np.all((ta[inside] > t_min[inside] - 1e-6) & (ta[inside] < t_max[inside] + 1e-6))
    assert np.all(ta[inside] >= t[inside] - 1e-6)

    # Both kinds in one walk, a flag per ray: each ray walks as it would among its own kind
    # (the same nodes in the same order, so the same answers bit for bit).
    flag = rng.uniform(size=n) < 0.5
    km, tm = jax.jit(jax.vmap(lambda *a: bvh_closest(bvh, *a[:4], any_hit=a[4])))(*args, jnp.asarray(flag))
    km, tm = np.asarray(km), np.asarray(tm)
    np.testing.assert_array_equal(np.where(flag, ka, k), km)
    np.testing.assert_array_equal(np.where(flag, ta, t), tm)


def test_walk_with_shared_origin_and_larger_batch_than_lanes():
    """A camera's rays share their origin (unbatched under vmap); more rays than queue lanes."""
    import jaxgfx.accel as A

    rng = np.random.default_rng(3)
    tris = _soup(rng, 200)
    bvh = build_bvh(tris)
    n = 3 * A.WALK_LANES + 5
    d = rng.normal(size=(n, 3)) + [0, 0, -3]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    origin = jnp.asarray([0.1, -0.2, 3.0], jnp.float32)
    k, t = jax.jit(jax.vmap(lambda dd: bvh_closest(bvh, origin, dd, 0.0, jnp.inf)))(jnp.asarray(d, jnp.float32))
    tris32 = np.asarray(jnp.asarray(tris, jnp.float32), np.float64)
    k_ref, _ = _brute(tris32, np.broadcast_to(np.asarray(origin, np.float64), (n, 3)), d, np.zeros(n),
                      np.full(n, np.inf))
    assert (k_ref >= 0).sum() > n // 10
    assert (np.asarray(k) == k_ref).mean() > 0.99


def test_links_visit_every_node_once_per_octant():
    """Following hit links from the root (every box hit) visits every node exactly once, in
    every octant: the threads are a traversal of the whole tree."""
    rng = np.random.default_rng(5)
    bvh = build_bvh(_soup(rng, 150))
    links = threads(bvh)
    n_nodes = links.shape[0]
    for octant in range(8):
        seen, node = [], 0
        while node >= 0 and len(seen) <= n_nodes:
            seen.append(node)
            node = links[node, octant, 0]
        assert sorted(seen) == list(range(n_nodes))
    nodes = np.asarray(bvh.nodes)
    leaf_counts = nodes[nodes[:, -2] >= 0, -1]
    assert leaf_counts.sum() == 150 and leaf_counts.max() <= LEAF_SIZE


def test_build_rejects_bad_shapes():
    with pytest.raises(ValueError, match="triangles must have shape"):
        build_bvh(np.zeros((4, 3)))


def test_with_value_renews_the_bvh_of_a_moved_mesh():
    # The BVH is built at load from the meshes' triangles: replacing a mesh's vertices with
    # Scene.with_value builds it again (concrete values) or drops it (under a trace, where the
    # tracer then tests every triangle), so the image is that of the moved mesh either way,
    # never one traced through a tree of the old triangles.
    import jaxgfx
    from jaxgfx.geometry.mesh import icosphere
    from jaxgfx.scene import load_scene

    v, f = icosphere(2)
    shift = np.asarray([0.7, 0.0, 0.0])

    def scene(vertices):
        return load_scene({
            "render": {"width": 16, "height": 12, "method": "raytrace"},
            "camera": {"position": [0, 0, 4], "target": [0, 0, 0]},
            "lights": [{"type": "point", "position": [2, 2, 2], "color": [1, 1, 1]}],
            "materials": {"m": {"diffuse": [0.5, 0.5, 0.5]}},
            "objects": [{"type": "mesh", "vertices": vertices.tolist(), "faces": f.tolist(),
                         "material": "m"}]})

    start, truth = scene(np.asarray(v)), np.asarray(jaxgfx.render(scene(np.asarray(v) + shift)))
    assert start.accel is not None
    moved = start.with_value("objects[0].vertices", np.asarray(v) + shift)
    assert moved.accel is not None
    np.testing.assert_allclose(np.asarray(jaxgfx.render(moved)), truth, atol=1e-5)
    assert not np.allclose(np.asarray(jaxgfx.render(start)), truth, atol=1e-2)

    @jax.jit
    def traced(offset):
        s = start.with_value("objects[0].vertices", start.objects[0].vertices + offset)
        assert s.accel is None
        return jaxgfx.render(s)

    np.testing.assert_allclose(np.asarray(traced(jnp.asarray(shift, jnp.float32))), truth, atol=1e-5)
