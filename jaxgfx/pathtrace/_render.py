"""Entry points: the differentiable render, progressive batches, samples sharded over devices."""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from ..scene._types import Scene
from ._plan import MAX_QUEUE_ITEMS, Plan, largest_divisor_at_most, plan
from ._queue import chunk_sums, fold, queue_batch, queue_render, queue_samples
from ._scan import accumulate_scan

__all__ = ["render_pathtrace", "render_pathtrace_scan", "render_progressive", "render_pathtrace_sharded",
           "rel_stderr_text", "BAKE_MAX_SIZE"]


def _default_key(scene: Scene, key):
    if key is None:
        return jax.random.key(scene.render.seed)
    if isinstance(key, int):
        return jax.random.key(key)
    return key


def _finish(scene, img):
    return img.astype(jnp.float32) if scene.dtype == jnp.float32 else img


def _split(scene):
    """``(float leaves, other arrays, static)``: what is differentiated, what is not."""
    floats, rest = eqx.partition(scene, eqx.is_inexact_array)
    others, static = eqx.partition(rest, eqx.is_array)
    return floats, others, static


def _scan_render(floats, others, key, meta):
    """The bounded-depth estimate as a fixed-length scan over bounces (plain JAX AD)."""
    sp, static = meta.value
    scene = eqx.combine(floats, others, static)
    acc = jnp.zeros((sp.height, sp.width, 3), scene.dtype)
    return accumulate_scan(scene, sp, key, acc, 0, sp.n_chunks)


@functools.partial(jax.custom_jvp, nondiff_argnums=(3,))
def _differentiable_render(floats, others, key, meta):
    sp, static = meta.value
    return queue_render(eqx.combine(floats, others, static), sp, key)


@_differentiable_render.defjvp
def _render_jvp(meta, primals, tangents):
    # Differentiated, the render is the same estimator (same per-sample random numbers, same
    # sums) written as a fixed-length scan over bounces: its jvp gives both the value and the
    # tangent. The value equals the work queue's up to float rounding; it is not taken from the
    # queue, whose while loop would be a second render to run and to compile in every
    # differentiated program (a fit's Jacobian program compiled in 8.3 s with it). The tangent
    # is linear in ``t_floats`` and the scan is transposable, so reverse mode (grad, vjp)
    # transposes it: forward (jvp, jacfwd) and reverse mode both work. (A while loop's jvp is
    # not transposable, which is why the queue itself is not differentiated.)
    floats, others, key = primals
    return jax.jvp(lambda fl: _scan_render(fl, others, key, meta), (floats,), (tangents[0],))


class _Static(eqx.Module):
    """Carries non-array data through ``custom_jvp`` as a pytree with no leaves."""

    value: tuple = eqx.field(static=True)


def render_pathtrace(
    scene: Scene, key: PRNGKeyArray | None = None, *, chunk: int | None = None
) -> Float[Array, "H W 3"]:
    """Path-traced image: the mean of ``render.spp`` samples per pixel (box filter).

    Pure and jittable (:func:`jaxgfx.render` jits it). Rendered without derivatives, it is the
    work-queue renderer (the same image as :func:`render_progressive` with the same key). With
    bounded ``max_depth`` it is differentiable in the scene's float leaves with a fixed key, in
    both modes (``jax.jvp``/``jacfwd`` and ``jax.grad``/``vjp``): a ``custom_jvp`` that, when
    differentiated, traces the same samples in a fixed-length ``lax.scan`` over bounces and
    takes value and tangent from it (the value equals the queue's up to float rounding;
    reverse mode transposes the linear tangent). With ``max_depth = -1`` (Russian roulette needs a
    ``while_loop``) forward mode works through the loop and reverse mode raises JAX's
    ``while_loop`` error.

    Args:
      chunk: samples per group of the canonical sum (a divisor of spp); the default fills
        about :data:`RAYS_PER_WAVEFRONT` rays per wavefront of the backward pass.
    """
    sp = plan(scene, chunk=chunk)
    key = _default_key(scene, key)
    if sp.max_depth < 0:
        # Forward mode goes through the queue's while loop itself (jvp of a while loop is
        # defined; its transpose is not, so reverse mode raises JAX's while_loop error).
        img = queue_render(scene, sp, key)
    else:
        floats, others, static = _split(scene)
        img = _differentiable_render(floats, others, key, _Static((sp, static)))
    return _finish(scene, img / sp.spp)


def render_pathtrace_scan(
    scene: Scene, key: PRNGKeyArray | None = None, *, chunk: int | None = None
) -> Float[Array, "H W 3"]:
    """The same estimate as :func:`render_pathtrace`, traced as wavefronts of ``chunk`` samples
    in a fixed-length scan over bounces (plain JAX AD end to end; bounded depth only)."""
    sp = plan(scene, chunk=chunk)
    if sp.max_depth < 0:
        raise ValueError("render_pathtrace_scan: needs a bounded render.max_depth (>= 1)")
    key = _default_key(scene, key)
    acc = jnp.zeros((sp.height, sp.width, 3), scene.dtype)
    return _finish(scene, accumulate_scan(scene, sp, key, acc, 0, sp.n_chunks) / sp.spp)


def _batch_chunks(sp: Plan, batch_spp: int | None) -> int:
    """Chunks per batch: a divisor of the chunk count (so all batches share one program)."""
    n = sp.n_chunks
    pixels = sp.height * sp.width
    if batch_spp is None:
        # At least 8 batches when there are enough chunks (a running error estimate); each of
        # at most MAX_QUEUE_ITEMS items.
        limit = max(1, MAX_QUEUE_ITEMS // (pixels * sp.chunk))
        target = max(1, min(n // 8 if n >= 8 else 1, limit))
    else:
        if not isinstance(batch_spp, int) or batch_spp < 1:
            raise ValueError(f"batch_spp: expected a positive sample count, got {batch_spp!r}")
        target = max(1, batch_spp // sp.chunk)
    return largest_divisor_at_most(n, target)


_COMPILED: dict = {}  # compiled batch programs by static signature (reuse, not results)

BAKE_MAX_SIZE = 16  # scene arrays of at most this many entries are compiled in as constants


def _compiled_batch(sp: Plan, per_batch: int, small, large, static, key, acc):
    """The batch program and its compile seconds (wall, process CPU); ``(program, 0, 0)`` when
    one compiled for the same signature is reused. ``small`` and ``large`` are the scene's
    arrays split by :func:`_bake_split`; the program is called as
    ``program(large, key, acc, first_chunk)``.

    The scene's small arrays (camera, materials, spheres, planes: at most
    :data:`BAKE_MAX_SIZE` entries each) are compiled in as constants rather than passed in:
    XLA then folds the setup computed from them (camera basis, material constants, ...) at
    compile time. Passed in, that setup compiled to about 40 scalar kernels of their own, which
    cost about 10 % of the compile time, since each kernel has a fixed cost of some 10 ms.
    Large arrays (meshes) stay arguments, so that XLA never folds work done on them.
    """
    leaves, treedef = jax.tree.flatten(large)
    # The batch program depends on spp only through the stratified and Sobol samplers; the
    # independent sampler's program is shared by renders of any sample count.
    sp_sig = dataclasses.replace(sp, spp=0) if sp.sampler == "independent" else sp
    baked = tuple((x.shape, x.dtype.str, x.tobytes()) for x in jax.tree.leaves(small))
    sig = (sp_sig, per_batch, treedef, jax.tree.structure(small), baked, jax.tree.structure(static),
           tuple(jax.tree.leaves(static)), tuple((x.shape, x.dtype) for x in leaves),
           str(jax.eval_shape(lambda: key)))
    try:
        hash(sig)
    except TypeError:  # pragma: no cover - unhashable static parts: do not cache
        sig = None
    if sig is not None and sig in _COMPILED:
        return _COMPILED[sig], 0.0, 0.0

    def batch(large, key, acc, first_chunk):
        sc = eqx.combine(small, large, static)
        new = queue_batch(sc, sp, key, acc, first_chunk, per_batch)
        return new, new - acc

    t0, c0 = time.perf_counter(), time.process_time()
    compiled = jax.jit(batch).lower(large, key, acc, jnp.int32(0)).compile()
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    if sig is not None:
        if len(_COMPILED) > 16:
            _COMPILED.clear()
        _COMPILED[sig] = compiled
    return compiled, dt, dc


def _bake_split(dynamic):
    """``(small, large)``: the scene's arrays of at most :data:`BAKE_MAX_SIZE` entries as numpy
    constants, and the others as they are (each tree has ``None`` where the other has a leaf)."""
    small, large = eqx.partition(dynamic, lambda x: x.size <= BAKE_MAX_SIZE)
    return jax.tree.map(np.asarray, small), large


def render_progressive(
    scene: Scene, *, key: PRNGKeyArray | None = None, progress: bool = True,
    batch_spp: int | None = None, callback: Callable[[np.ndarray, dict], None] | None = None,
    chunk: int | None = None,
) -> tuple[Float[Array, "H W 3"], dict]:
    """Render ``render.spp`` samples in batches, showing the error as it falls; stop any time.

    Each batch is one call of a compiled function (the work queue) that adds the batch's
    samples to the running sum; the running mean is always an unbiased image. ``Ctrl-C``
    (KeyboardInterrupt) stops after the last finished batch and returns that image. With the
    same key the full render equals :func:`render_pathtrace`.

    Args:
      key: PRNG key (``None``: ``render.seed``).
      progress: show a tqdm bar with the running relative standard error.
      batch_spp: samples per batch, rounded down to a multiple of the chunk that divides the
        chunk count (default: at least 8 batches).
      callback: called as ``callback(image, stats)`` after every batch (numpy image).
      chunk: the canonical sum's group size, as in :func:`render_pathtrace`.

    Returns:
      ``(image, stats)``; ``stats`` has ``compile_s`` (0 when a compiled program was reused),
      ``render_s`` (wall seconds), ``compile_cpu_s`` and ``render_cpu_s`` (process CPU seconds), ``spp_done``, ``rel_stderr`` (RMS over pixels of the standard error of the
      pixel mean, estimated from the spread of the batch means, over the mean pixel value; NaN
      with fewer than two batches), ``rel_stderr_text`` (the same for display:
      ``"n/a (one batch)"`` instead of NaN), ``batches``, ``interrupted``, ``batch_spp`` and
      ``samples_per_s`` (pixel samples per second).
    """
    sp = plan(scene, chunk=chunk)
    key = _default_key(scene, key)
    per_batch = _batch_chunks(sp, batch_spp)
    n_batches = sp.n_chunks // per_batch
    b_spp = per_batch * sp.chunk
    # The batch program reads the settings from the plan; the seed (the key is an argument)
    # and, for the independent sampler, the sample count are left out of the scene's static
    # part so that renders differing only in those share one compiled program.
    generic = scene.replace_render(seed=0, **({"spp": 1} if sp.sampler == "independent" else {}))
    dynamic, static = eqx.partition(generic, eqx.is_array)
    acc = jnp.zeros((sp.height * sp.width, 3), scene.dtype)
    small, large = _bake_split(dynamic)
    compiled, compile_s, compile_cpu_s = _compiled_batch(sp, per_batch, small, large, static, key,
                                                         acc)

    shape = (sp.height, sp.width, 3)
    sum_m = np.zeros(shape)
    sum_m2 = np.zeros(shape)
    done = 0
    interrupted = False
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=sp.spp, unit="spp", desc="pathtrace")
    rel = float("nan")
    t1, c1 = time.perf_counter(), time.process_time()
    try:
        for b in range(n_batches):
            new_acc, batch_sum = compiled(large, key, acc, jnp.int32(b * per_batch))
            m = np.asarray(batch_sum, np.float64).reshape(shape) / b_spp  # waits for the batch
            acc = new_acc
            done += 1
            sum_m += m
            sum_m2 += m * m
            rel = _relative_stderr(sum_m, sum_m2, done)
            if bar is not None:
                bar.update(b_spp)
                bar.set_postfix(rel_err=rel_stderr_text(rel, done))
            if callback is not None:
                callback(np.asarray(acc, np.float64).reshape(shape) / (done * b_spp),
                         {"spp_done": done * b_spp, "rel_stderr": rel})
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if bar is not None:
            bar.close()
    render_s, render_cpu_s = time.perf_counter() - t1, time.process_time() - c1
    spp_done = done * b_spp
    img = acc.reshape(shape) / max(spp_done, 1)
    stats = {
        "compile_s": compile_s, "compile_cpu_s": compile_cpu_s, "render_s": render_s,
        "render_cpu_s": render_cpu_s, "spp_done": spp_done, "rel_stderr": rel,
        "rel_stderr_text": rel_stderr_text(rel, done), "batches": done,
        "interrupted": interrupted, "batch_spp": b_spp,
        "samples_per_s": spp_done * sp.height * sp.width / render_s if render_s > 0 else float("nan"),
    }
    return _finish(scene, img), stats


def rel_stderr_text(rel: float, batches: int) -> str:
    """The running relative standard error for display: ``"n/a (one batch)"`` (or ``"n/a (no
    batch yet)"``) where the spread of batch means cannot estimate it, else 3 digits."""
    if batches < 2:
        return "n/a (one batch)" if batches == 1 else "n/a (no batch yet)"
    return f"{rel:.3g}"


def _relative_stderr(sum_m, sum_m2, n):
    """RMS standard error of the pixel means (from ``n`` batch means) over the mean pixel."""
    if n < 2:
        return float("nan")
    mean = sum_m / n
    var = np.maximum(sum_m2 / n - mean * mean, 0.0) * n / (n - 1)  # of one batch mean
    level = float(np.mean(mean))
    return float(np.sqrt(np.mean(var / n)) / level) if level > 0 else float("nan")


# ----------------------------------------------------------------------------------------------
# Scale-out: samples sharded across devices


def render_pathtrace_sharded(
    scene: Scene, key: PRNGKeyArray | None = None, *, devices=None, chunk: int | None = None,
) -> Float[Array, "H W 3"]:
    """:func:`render_pathtrace` with the samples spread over ``devices`` (default
    ``jax.devices()``) by ``jax.sharding``: a one-axis ``Mesh`` named ``"samples"`` shards the
    axis of sample chunks; every device traces its chunks (work queue) and returns their
    canonical sums, which are then added in chunk order exactly as the single-device render
    adds them, so the image is the same (forward only).
    """
    from jax.sharding import Mesh, NamedSharding
    from jax.sharding import PartitionSpec as P

    sp = plan(scene, chunk=chunk)
    key = _default_key(scene, key)
    devices = list(jax.devices() if devices is None else devices)
    n_dev = len(devices)
    n = sp.n_chunks
    per_dev = -(-n // n_dev)  # chunks beyond n (padding) are traced and dropped
    mesh = Mesh(np.array(devices), ("samples",))
    dynamic, static = eqx.partition(scene, eqx.is_array)

    def local(dynamic, key, first):
        sc = eqx.combine(dynamic, static)
        x = queue_samples(sc, sp, key, first[0] * sp.chunk, per_dev * sp.chunk)
        return chunk_sums(x, sp.chunk)

    # check_vma=False: each device's loops start from replicated zeros and become per-device
    # values, which is what is intended (every device owns its chunks).
    sharded = jax.shard_map(local, mesh=mesh, in_specs=(P(), P(), P("samples")), out_specs=P("samples"),
                            check_vma=False)

    @jax.jit
    def run(dynamic, key, firsts):
        sums = sharded(dynamic, key, firsts)[:n]
        return fold(jnp.zeros(sums.shape[1:], sums.dtype), sums)

    firsts = jax.device_put(jnp.arange(n_dev, dtype=jnp.int32) * per_dev, NamedSharding(mesh, P("samples")))
    acc = run(dynamic, key, firsts).reshape(sp.height, sp.width, 3)
    return _finish(scene, acc / sp.spp)
