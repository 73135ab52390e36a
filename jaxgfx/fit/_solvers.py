"""The solvers behind one interface, and the fit loop that drives them step by step."""

from __future__ import annotations

import dataclasses
import sys
import threading
import time
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from .. import _cache, _xla
from ..scene._types import Scene
from ._problem import FitProblem, fit_problem

SOLVERS = ("lm", "gauss_newton", "bfgs", "adam")
# Why a fit stopped (``FitResult.stopped``).
STOPPED = ("converged", "max_steps", "nonfinite", "failed", "interrupted")


# --------------------------------------------------------------------------------------------
# Solvers behind one interface: init(fn, y, args, ...) / step(...) / terminate(...), state with
# the loss of the point that step returned.


class _AdamState(eqx.Module):
    y_eval: Array
    m: Array
    v: Array
    t: Array
    f: Array
    grad: Array


class _Adam(eqx.Module):
    """Adam (Kingma and Ba 2015) with learning rate ``lr * decay**t``, in the optimistix solver
    shape. ``step`` evaluates the loss at the pending point, returns that point (so the recorded
    loss belongs to the returned parameters) and moves the pending point."""

    learning_rate: float
    decay: float = 1.0
    b1: float = 0.9
    b2: float = 0.999
    eps: float = 1e-8

    def init(self, fn, y, args, options, f_struct, aux_struct, tags):
        z = jnp.zeros_like(y)
        return _AdamState(y, z, z, jnp.array(0, jnp.int32), jnp.zeros((), y.dtype), z)

    def step(self, fn, y, args, options, state, tags):
        (f, aux), g = jax.value_and_grad(fn, has_aux=True)(state.y_eval, args)
        t = state.t + 1
        m = self.b1 * state.m + (1 - self.b1) * g
        v = self.b2 * state.v + (1 - self.b2) * g * g
        m_hat = m / (1 - self.b1 ** t.astype(y.dtype))
        v_hat = v / (1 - self.b2 ** t.astype(y.dtype))
        lr = self.learning_rate * self.decay ** (t - 1).astype(y.dtype)
        new = state.y_eval - lr * m_hat / (jnp.sqrt(v_hat) + self.eps)
        return state.y_eval, _AdamState(new, m, v, t, f, g), aux

    def terminate(self, fn, y, args, options, state, tags):
        return jnp.array(False), optx.RESULTS.successful


def _least_squares_fn(u, problem: FitProblem):
    return problem.residual(u), None


def _scalar_fn(u, problem: FitProblem):
    r = problem.residual(u)
    return 0.5 * jnp.sum(r * r), None


def _make_solver(solver: str, rtol: float, atol: float, learning_rate: float, decay: float):
    if solver == "lm":
        return optx.LevenbergMarquardt(rtol=rtol, atol=atol, linear_solver=lx.QR())
    if solver == "gauss_newton":
        return optx.GaussNewton(rtol=rtol, atol=atol, linear_solver=lx.AutoLinearSolver(well_posed=None))
    if solver == "bfgs":
        return optx.BFGS(rtol=rtol, atol=atol)
    if solver == "adam":
        return _Adam(learning_rate=learning_rate, decay=decay)
    raise ValueError(f"solver: expected one of {', '.join(SOLVERS)}, got {solver!r}")


class _Linearised(eqx.Module):
    """The residual ``r`` and its Jacobian ``J`` (dense, scaled coordinates) at the point ``u0``
    where the solver's step evaluates: what the step reads of the problem, as the step's args.

    The least-squares solvers with forward-mode Jacobians evaluate the residual and its Jacobian
    at one point per step (``state.y_eval``) and nowhere else. :func:`_linearise` computes both
    there in one program, which is also the probe's (the probe is that program at scale 1), and
    the solver's step sees the affine model ``r + J (u - u0)``: at ``u0`` its value is ``r`` and
    its Jacobian ``J``, exactly (a product with a basis vector adds exact zeros), so the
    iterates are those of the residual itself. The step program then holds no render: per fit
    one program renders and differentiates, instead of the probe's and the step's each.
    """

    r: Array
    J: Array
    u0: Array
    method: str = eqx.field(static=True)  # the renderer's, for its compile options


def _affine_fn(u, lin: _Linearised):
    return lin.r + lin.J @ (u - lin.u0), None


def _objective(solver, args=None) -> Any:
    if isinstance(args, _Linearised):
        return _affine_fn
    return _least_squares_fn if isinstance(solver, optx.AbstractLeastSquaresSolver) else _scalar_fn


def _method_of(args) -> str:
    return args.method if isinstance(args, _Linearised) else args.scene.render.method


def _linearised_steps(solver: str, jac: str) -> bool:
    """Whether the fit steps on :class:`_Linearised` (the least-squares solvers in forward mode)."""
    return solver in ("lm", "gauss_newton") and jac == "fwd"


def _options(jac: str) -> dict:
    # least squares read "jac" (how the Jacobian is built), minimisers "autodiff_mode" (how the
    # gradient is).
    return {"jac": jac, "autodiff_mode": jac}


# The static part of a solver state (its structure and the jaxpr of the linearised residual) per
# solver, problem structure, parameter shape and mode: made by the trace of ``_init``, read by the
# trace of ``_step``, which would otherwise trace the solver's ``init`` (a linearised render)
# again. Bounded: a process fits few problem structures, and each entry holds one jaxpr.
_STATICS: dict = {}
_STATICS_MAX = 16


def _static_key(solver, problem: FitProblem, y, jac: str):
    """What decides the static part of the state, hashable, or ``None`` (then it is traced)."""
    leaves, treedef = jax.tree.flatten(problem)
    kinds = tuple((tuple(x.shape), str(x.dtype), bool(getattr(x, "weak_type", False)))
                  if eqx.is_array(x) else ("static", x) for x in leaves)
    key = (solver, treedef, kinds, tuple(y.shape), str(y.dtype), jac)
    try:
        hash(key)
    except TypeError:
        return None
    return key


def _full_state(solver, problem, y, jac, dynamic_state):
    """Rebuild the solver state from its arrays: the static part (jaxprs, structure) comes from
    ``init``, traced once per problem structure (:data:`_STATICS`), so a jitted step takes only
    arrays and is reused across fits."""
    key = _static_key(solver, problem, y, jac)
    if dynamic_state is not None and key is not None and key in _STATICS:
        return eqx.combine(dynamic_state, _STATICS[key])
    fn = _objective(solver, problem)
    f_struct, aux_struct = _output_struct(fn, problem, y)
    state = solver.init(fn, y, problem, _options(jac), f_struct, aux_struct, frozenset())
    _, static = eqx.partition(state, eqx.is_array)
    if key is not None:
        while len(_STATICS) >= _STATICS_MAX:
            _STATICS.pop(next(iter(_STATICS)))
        _STATICS[key] = static
    if dynamic_state is None:
        return state
    return eqx.combine(dynamic_state, static)


def _output_struct(fn, problem, y):
    """The shape of ``fn(y, problem)``, written down instead of traced (tracing it renders once
    more inside every trace of a step): the flat residual of ``target.size`` values, or the
    scalar loss, in ``y``'s dtype, with no aux."""
    if fn is _affine_fn:
        shape = tuple(problem.r.shape)
    else:
        shape = (problem.target.size,) if fn is _least_squares_fn else ()
    return jax.ShapeDtypeStruct(shape, jnp.dtype(y.dtype)), None


def _state_loss(state) -> Array:
    """``0.5 |r|^2`` at the point the last step returned."""
    if isinstance(state, _AdamState):
        return state.f
    info = state.f_info
    if hasattr(info, "residual"):
        return 0.5 * jnp.sum(info.residual**2)
    return info.f


def _state_grad(state) -> Array | None:
    """The minimisers' gradient at the point the last step returned (``None`` for least squares)."""
    if isinstance(state, _AdamState):
        return state.grad
    info = state.f_info
    return getattr(info, "grad", None) if not hasattr(info, "residual") else None


@_xla.method_jit(lambda solver, problem, y, jac: _method_of(problem))
def _init(solver, problem, y, jac):
    state = _full_state(solver, problem, y, jac, None)
    return eqx.filter(state, eqx.is_array)


@_xla.method_jit(lambda solver, problem, y, dynamic_state, jac: _method_of(problem))
def _step(solver, problem, y, dynamic_state, jac):
    """One solver step; ``problem`` is the :class:`FitProblem` or, for the least-squares solvers
    in forward mode, the :class:`_Linearised` residual at the point the step evaluates."""
    fn = _objective(solver, problem)
    state = _full_state(solver, problem, y, jac, dynamic_state)
    y_new, state, _ = solver.step(fn, y, problem, _options(jac), state, frozenset())
    done, result = solver.terminate(fn, y_new, problem, _options(jac), state, frozenset())
    pending = state.y_eval
    finite = jnp.all(jnp.isfinite(y_new)) & jnp.all(jnp.isfinite(pending)) & jnp.isfinite(_state_loss(state))
    return (y_new, eqx.filter(state, eqx.is_array), done, result._value, _state_loss(state), pending, finite,
            _state_grad(state))


_PROBES = 4  # random cotangents of the reverse-mode probe


@_xla.method_jit(lambda problem, z, jac: problem.scene.render.method)
def _probe(problem: FitProblem, z, jac: str):
    """Residual, Jacobian column norms, column finiteness and mean loss at ``z`` (unscaled).

    ``"fwd"``: the exact columns, one forward pass per number. ``"bwd"`` (renderers that only
    differentiate in reverse mode, such as ``soft``): ``J^T w`` for a few Gaussian ``w``, one
    reverse pass each; ``E[(J^T w)_j^2] = |J_j|^2``, so the mean square estimates the squared
    column norm, and a column that is exactly zero gives exactly zero for every ``w`` (a non-zero
    one gives zero with probability 0).
    """
    if jac == "fwd":
        # The residual comes out of the same forward passes as the Jacobian (aux), not from a
        # separate render: a path-traced render is another program to compile.
        J, r = jax.jacfwd(lambda z: (problem.residual_z(z),) * 2, has_aux=True)(z)
        return (r, jnp.sqrt(jnp.sum(J * J, axis=0)), jnp.all(jnp.isfinite(J), axis=0),
                problem.mean_loss(r))
    r, pullback = jax.vjp(problem.residual_z, z)
    w = jax.random.normal(jax.random.key(0), (_PROBES,) + r.shape, r.dtype)
    (JTw,) = jax.vmap(pullback)(w)
    return (r, jnp.sqrt(jnp.mean(JTw * JTw, axis=0)), jnp.all(jnp.isfinite(JTw), axis=0),
            problem.mean_loss(r))


@_xla.method_jit(lambda problem, u: problem.scene.render.method)
def _linearise(problem: FitProblem, u):
    """Residual and dense forward-mode Jacobian at ``u`` (scaled coordinates): see
    :class:`_Linearised`."""
    J, r = jax.jacfwd(lambda u: (problem.residual(u),) * 2, has_aux=True)(u)
    return r, J


def _probe_linearised(problem: FitProblem, z):
    """The probe of ``jac="fwd"`` (as :func:`_probe`) through :func:`_linearise` at scale 1, the
    program every step then calls: residual, column norms, finiteness and mean loss."""
    r, J = jax.device_get(_linearise(problem, z))  # the problem as fit_problem made it: scale 1
    r, J = np.asarray(r), np.asarray(J)
    n = problem.target.size if problem.weights is None else float(np.sum(problem.weights))
    # float64 sums of float32 values: the scale is then rounded to a power of two.
    return (r, np.sqrt(np.sum(np.square(J, dtype=np.float64), axis=0)), np.all(np.isfinite(J), axis=0),
            float(np.sum(np.square(r, dtype=np.float64)) / n))


def _probe_checked(problem: FitProblem, z, jac: str, solver: str):
    try:
        if _linearised_steps(solver, jac):
            return _probe_linearised(problem, z)
        return jax.device_get(_probe(problem, z, jac))
    except TypeError as e:
        if "custom_vjp" not in str(e) or jac != "fwd":
            raise
        method = problem.scene.render.method
        raise ValueError(
            f"solver: the {method!r} renderer differentiates only in reverse mode (a custom_vjp), so "
            f"{solver!r} cannot build its forward-mode Jacobian; use solver='bfgs' or 'adam' (one "
            "reverse pass per step), or jac='bwd' (one reverse pass per pixel value: slow)") from None


@_xla.method_jit(lambda problem, z: problem.scene.render.method)
def _render_at(problem: FitProblem, z):
    return problem.image(z)


@_xla.method_jit(lambda problem, z: problem.scene.render.method)
def _values_at(problem: FitProblem, z):
    # One small program instead of one per operation of every parameter's map (each of those
    # is compiled apart on first use, a few hundredths of a second apiece).
    return problem.values(z)


# The programs that _warm compiles ahead, bound here so that a caller who wraps the module's
# ``_step`` (``jaxgfx bench compile`` times the fit loop's first step that way) sees only the
# loop's calls.
_AHEAD = {"init": _init, "step": _step}


def _step_args(problem: FitProblem, y_eval, linearised: bool):
    """What the step reads of the problem at the point it evaluates (see :class:`_Linearised`)."""
    if not linearised:
        return problem
    r, J = _linearise(problem, y_eval)
    return _Linearised(r, J, y_eval, problem.scene.render.method)


def _init_args(problem: FitProblem, y, linearised: bool):
    """The step's args for ``init``, which reads only their shapes: a linearised residual of
    zeros (no render), or the problem."""
    if not linearised:
        return problem
    # numpy zeros, sent as they are: jnp.zeros would compile a program of its own
    zeros = np.zeros((problem.target.size, y.shape[0]), y.dtype)
    return _Linearised(jnp.asarray(zeros[:, 0]), jnp.asarray(zeros), y, problem.scene.render.method)


def _warm(opt, problem: FitProblem, y, jac: str, linearised: bool, errors: list) -> None:
    """Compile (by running once) the init and step programs at the start, scale 1.

    Run in a thread while the probe compiles: XLA's compiles release the GIL, so the step's
    compile overlaps the probe's instead of following it. The scale is an array argument, so
    the programs are the ones the fit then calls with the probe's scale (JAX's in-memory cache
    of the jitted functions finds them). An exception is kept, not raised: the fit's own call
    raises it again, where it would without this. A linearised step is compiled on zeros of
    the residual's and Jacobian's shapes (its values are not used), so that it does not wait
    for the probe's program.
    """
    try:
        args = _init_args(problem, y, linearised)
        dyn = _AHEAD["init"](opt, args, y, jac)
        jax.block_until_ready(_AHEAD["step"](opt, args, y, dyn, jac))
    except Exception as e:  # noqa: BLE001 - reported by the fit's own call
        errors.append(e)


# --------------------------------------------------------------------------------------------
# The result.


@dataclasses.dataclass(frozen=True)
class FitResult:
    """What a fit found and how it went.

    Attributes:
      values: key path -> fitted value (numpy, the scene's dtype).
      scene: the scene with the fitted values set.
      loss: final loss, the (weighted) mean of the squared residual (``"l2"``: mean squared error).
      steps: solver steps taken (each renders once and differentiates once).
      history: the loss before the first step and after every step (``steps + 1`` entries).
      value_history: the values after each entry of ``history`` (for pictures of the progress).
      stopped: why it stopped, one of :data:`STOPPED`.
      message: the same in words (for ``"nonfinite"``: where the NaN appeared).
      seconds: wall-clock time of the whole fit, compilation included.
      compile_seconds: time of the probe and the first step (where compilation happens).
      solver: the solver's name.
    """

    values: dict[str, np.ndarray]
    scene: Scene
    loss: float
    steps: int
    history: np.ndarray
    value_history: list[dict[str, np.ndarray]]
    stopped: str
    message: str
    seconds: float
    compile_seconds: float
    solver: str

    @property
    def converged(self) -> bool:
        return self.stopped == "converged"

    def __repr__(self) -> str:
        vals = ", ".join(f"{k}={np.round(v, 5).tolist()}" for k, v in self.values.items())
        return (f"FitResult({self.stopped}, steps={self.steps}, loss={self.loss:.3g}, "
                f"seconds={self.seconds:.2f}, {vals})")


class FitError(RuntimeError):
    """Raised by ``fit(..., throw=True)`` when the fit did not converge; ``.result`` has the rest."""

    def __init__(self, message: str, result: FitResult):
        super().__init__(message)
        self.result = result


def _values_np(problem: FitProblem, z) -> dict[str, np.ndarray]:
    vals = jax.device_get(_values_at(problem, jnp.asarray(z, problem.scale.dtype)))
    return {p.path: np.asarray(vals[p.path]) for p in problem.params}


def _labels(problem: FitProblem) -> list[str]:
    return [lab for p in problem.params for lab in p.labels()]


def _diagnose(problem: FitProblem, z_ok, candidates, step: int, jac: str) -> str:
    """Say where a NaN came from: the parameters, the image, or the derivatives.

    ``z_ok`` is the last point with a finite loss; ``candidates`` the points the failing step
    returned or will try next."""
    labels = _labels(problem)
    for z_bad in candidates:
        z_bad = np.asarray(z_bad)
        bad_params = [labels[i] for i in np.flatnonzero(~np.isfinite(z_bad))]
        if not bad_params:
            img = np.asarray(jax.device_get(_render_at(problem, jnp.asarray(z_bad))))
            bad = ~np.isfinite(img).all(-1)
            if bad.any():
                rows, cols = np.nonzero(bad)
                vals = {k: np.round(v, 6).tolist() for k, v in _values_np(problem, z_bad).items()}
                return (f"nonfinite: at step {step} the render has {int(bad.sum())} NaN/inf pixels (first "
                        f"at row {rows[0]}, column {cols[0]}) at the values {vals}")
            continue
        # The move went non-finite: look at the derivatives at the last good point.
        _, _, finite, _ = jax.device_get(_probe(problem, jnp.asarray(z_ok), jac))
        bad_cols = [labels[i] for i in np.flatnonzero(~finite)]
        where = (f"the derivative with respect to {', '.join(bad_cols)} is not finite at the last good "
                 "values" if bad_cols else "the derivatives at the last good values are finite, the "
                 "solver's update was not")
        return f"nonfinite: at step {step} the update of {', '.join(bad_params)} became NaN/inf ({where})"
    return f"nonfinite: at step {step} the loss or its derivative became NaN/inf"


def _check_start_derivatives(problem, z0, labels, r0, norms, finite, what: str) -> None:
    """ValueError for a start whose render is NaN, whose derivatives are NaN, or a parameter whose
    derivative is exactly zero (it does not affect the image)."""
    if not np.all(np.isfinite(r0)):
        img = np.asarray(jax.device_get(_render_at(problem, z0)))
        bad = ~np.isfinite(img).all(-1)
        if bad.any():
            rows, cols = np.nonzero(bad)
            raise ValueError(f"scene: the render at the starting values has {int(bad.sum())} NaN/inf pixels "
                             f"(first at row {rows[0]}, column {cols[0]}); fix the scene or the start")
        raise ValueError("scene: the loss at the starting values is not finite; fix the scene or the start")
    if not np.all(finite):
        bad = [labels[i] for i in np.flatnonzero(~finite)]
        raise ValueError(f"params: the derivative of the image with respect to {', '.join(bad)} is NaN/inf "
                         "at the start; move the start away from the singular value")
    zero_mask = np.asarray(norms) == 0
    for p in problem.params:
        # A mesh's vertex positions: a vertex hidden from the camera has a zero column, which is
        # normal (exactly so through the hard rasterizer); only a mesh none of whose vertices
        # affects the image is refused. Those columns keep scale 1 and the vertices stay put.
        if p.path.endswith(".vertices") and not zero_mask[p.offset:p.offset + p.size].all():
            zero_mask[p.offset:p.offset + p.size] = False
    zero = [labels[i] for i in np.flatnonzero(zero_mask)]
    if zero:
        raise ValueError(f"params: {', '.join(zero)} does not affect the image at the start (its {what} "
                         "is exactly zero), so it cannot be recovered from it; drop it from params, or "
                         "change the scene or start so that it is visible (in view, lit, term enabled)")


def _default_tolerances(dtype) -> tuple[float, float]:
    # Termination is elementwise (optimistix.cauchy_termination): |du| < atol + rtol |u| and
    # |dr| < atol + rtol |r| per pixel value. A float32 render has rounding noise of about
    # 1e-7 per value (eps 1.2e-7 times values ~ 1), so atol must be above that or a converged
    # fit never stops; float64 can go 8 orders further.
    if jnp.dtype(dtype) == jnp.float64:
        return 1e-9, 1e-12
    return 1e-5, 1e-6


def fit(
    scene: Scene,
    target: Float[ArrayLike, "H W 3"],
    params: Sequence[str] | Mapping[str, ArrayLike],
    *,
    solver: str = "lm",
    loss: str = "l2",
    loss_scale: float = 0.1,
    mask: ArrayLike | None = None,
    max_steps: int = 50,
    rtol: float | None = None,
    atol: float | None = None,
    key: PRNGKeyArray | int | None = None,
    bounds: Mapping[str, tuple] | None = None,
    throw: bool = False,
    progress: bool = False,
    jac: str | None = None,
    learning_rate: float = 0.05,
    decay: float = 1.0,
    output: str = "rgb",
) -> FitResult:
    """Fit the scene leaves named in ``params`` so that ``render(scene)`` matches ``target``.

    Args:
      scene: the scene with starting values (and everything that is not fitted).
      target: linear radiance ``(H, W, 3)`` at the scene's ``render.height`` x ``render.width``.
      params: key paths to fit (``["materials.ball.diffuse", "lights[0].position"]``), or a dict
        from key path to a starting value (default: the value in ``scene``).
      solver: ``"lm"`` (Levenberg-Marquardt), ``"gauss_newton"``, ``"bfgs"`` or ``"adam"``.
      loss: ``"l2"``, ``"huber"`` or ``"cauchy"``; ``loss_scale`` is the residual at which the
        robust ones stop growing quadratically.
      mask: weights ``(H, W)`` or ``(H, W, 3)``, 0 where a pixel is ignored.
      max_steps: the most solver steps (each step renders once and differentiates once).
      rtol, atol: termination tolerances on the change of the (scaled) parameters and of each
        residual value (optimistix's Cauchy criterion); defaults depend on the scene's dtype.
      key: PRNG key (or int seed) for every render of the fit; ``None`` uses ``render.seed``.
      bounds: ``{path: (lo, hi)}`` to replace the default domain (either end may be ``None``).
      throw: raise :class:`FitError` when the fit stops for any reason but convergence.
      progress: show a tqdm progress bar on stderr.
      jac: how derivatives are taken: ``"fwd"`` (forward mode, one pass per number fitted; the
        default for the least-squares solvers) or ``"bwd"`` (reverse mode; the default for
        ``"bfgs"`` and ``"adam"``, which need one gradient per step). Every renderer works in
        both: ``soft`` is rendered with its forward-mode sums under ``"fwd"``, and the path
        tracer's bounded-depth render has a JVP (its unbounded ``max_depth = -1`` has no
        reverse mode).
      learning_rate, decay: Adam's step size and its per-step decay factor.
      output: ``"rgb"`` compares ``render(scene)`` with ``target``; ``"silhouette"`` (method
        ``soft``) compares the SoftRas coverage of the scene's triangles with an ``(H, W)``
        coverage target: pose from a silhouette.

    Returns:
      A :class:`FitResult`. A NaN never passes silently: the fit stops with ``stopped="nonfinite"``
      and ``message`` says where, and the values are the last finite ones.

    Raises:
      ValueError: bad input (unknown key path, wrong target shape, ...) or a parameter whose
        Jacobian is exactly zero at the start (it does not affect the image, so it cannot be fitted).
    """
    t_start = time.perf_counter()
    _cache.enable()  # the persistent compilation cache, as render() turns it on
    if solver not in SOLVERS:
        raise ValueError(f"solver: expected one of {', '.join(SOLVERS)}, got {solver!r}")
    if not isinstance(max_steps, int) or max_steps < 1:
        raise ValueError(f"max_steps: expected a positive int, got {max_steps!r}")
    if jac is None:
        jac = "fwd" if solver in ("lm", "gauss_newton") else "bwd"
    if jac not in ("fwd", "bwd"):
        raise ValueError(f"jac: expected 'fwd', 'bwd' or None, got {jac!r}")
    problem, z0 = fit_problem(scene, target, params, loss=loss, loss_scale=loss_scale, mask=mask,
                              key=key, bounds=bounds, output=output, jac=jac)
    d_rtol, d_atol = _default_tolerances(scene.dtype)
    rtol = d_rtol if rtol is None else float(rtol)
    atol = d_atol if atol is None else float(atol)
    opt = _make_solver(solver, rtol, atol, learning_rate, decay)

    labels = _labels(problem)
    linearised = _linearised_steps(solver, jac)
    if solver != "adam":
        # Probe: loss, Jacobian column norms and finiteness at the start; then scale
        # u = |J_j| z_j (unit Jacobian columns), the scale rounded to a power of two so that
        # u / scale gives back z exactly in floating point. BFGS gains as much as LM: its first
        # steps use an identity Hessian, which is only sensible in scaled coordinates (in the
        # benchmark's solver table unscaled BFGS needed 30-80 steps more on the same cases).
        warm = None
        if not jax.config.jax_disable_jit:
            errors: list = []
            warm = threading.Thread(target=_warm, args=(opt, problem, z0, jac, linearised,
                                                        errors),
                                    name="jaxgfx-fit-compile", daemon=True)
            warm.start()
        # A refused start raises at once; the thread's compile then finishes unused.
        r0, norms, finite, loss0 = _probe_checked(problem, z0, jac, solver)
        _check_start_derivatives(problem, z0, labels, r0, norms, finite, "Jacobian")
        if warm is not None:
            warm.join()  # before the loop's first call, which would otherwise trace it again
        scale = np.exp2(np.round(np.log2(np.where(norms > 0, norms, 1.0))))  # hidden vertices: 1
        problem = eqx.tree_at(lambda p: p.scale, problem, jnp.asarray(scale, scene.dtype))
        history = [float(loss0)]
    else:
        # Adam is invariant to a diagonal scaling and its learning rate is stated in z units, so
        # it runs unscaled and needs no probe: its first step evaluates the loss and gradient at
        # the start, checked like the probe's Jacobian (no effect = an exactly zero gradient).
        history = []
    # On the host: scaling by powers of two is exact either way, and each eager operation on
    # the device would be one more program to compile before the first step.
    scale_np = np.asarray(problem.scale)
    y = jnp.asarray(np.asarray(z0) * scale_np)
    value_history = [_values_np(problem, z0)]
    y_eval = y  # where the next step evaluates (the solver's state.y_eval; init sets it to y)
    dyn = _init(opt, _init_args(problem, y, linearised), y, jac)
    stopped, message, steps = "max_steps", "", 0
    compile_seconds = None
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=max_steps, desc=f"fit ({solver})", file=sys.stderr, leave=False)
    n_values = problem.target.size if problem.weights is None else float(jnp.sum(problem.weights))
    try:
        for k in range(1, max_steps + 1):
            args = _step_args(problem, y_eval, linearised)
            y_new, dyn_new, done, result, half_ss, pending, ok, grad = _step(opt, args, y, dyn, jac)
            ok, done, result, half_ss = jax.device_get((ok, done, result, half_ss))
            if compile_seconds is None:
                compile_seconds = time.perf_counter() - t_start
            if not history:  # Adam's first step: the loss and gradient at the start
                loss0 = 2 * float(half_ss) / n_values
                g = np.asarray(grad)
                # (at an exact optimum every gradient is 0: nothing to check, nothing to do)
                _check_start_derivatives(problem, z0, labels, np.array([loss0]),
                                         np.abs(g) if loss0 > 0 else np.ones_like(g), np.isfinite(g),
                                         "gradient")
                history.append(loss0)
            if not ok:
                stopped = "nonfinite"
                message = _diagnose(problem, np.asarray(y) / scale_np,
                                    [np.asarray(y_new) / scale_np, np.asarray(pending) / scale_np], k, jac)
                break
            y, dyn, steps, y_eval = y_new, dyn_new, k, pending
            history.append(2 * float(half_ss) / n_values)
            value_history.append(_values_np(problem, np.asarray(y) / scale_np))
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{history[-1]:.3g}")
            if int(result) != 0:
                stopped = "failed"
                message = f"failed at step {k}: {_result_message(int(result))}"
                break
            if bool(done):
                stopped = "converged"
                message = (f"converged after {k} steps: parameters and residuals changed by less than "
                           f"atol + rtol * |value| (rtol={rtol:g}, atol={atol:g})")
                break
        else:
            message = (f"stopped at max_steps={max_steps} before the convergence test (rtol={rtol:g}, "
                       f"atol={atol:g}) passed" if solver != "adam" else
                       f"ran its budget of max_steps={max_steps} steps (Adam has no convergence test)")
    except KeyboardInterrupt:
        stopped, message = "interrupted", f"interrupted after {steps} steps; values are the last accepted ones"
    finally:
        if bar is not None:
            bar.close()
    if compile_seconds is None:
        compile_seconds = time.perf_counter() - t_start
    z_final = np.asarray(y) / scale_np
    values = _values_np(problem, z_final)
    fitted_scene = dataclasses.replace(problem.scene_at(jnp.asarray(z_final)), source=scene.source)
    res = FitResult(values=values, scene=fitted_scene, loss=history[-1], steps=steps,
                    history=np.asarray(history), value_history=value_history, stopped=stopped,
                    message=message, seconds=time.perf_counter() - t_start,
                    compile_seconds=compile_seconds, solver=solver)
    if stopped == "nonfinite":
        warnings.warn(f"jaxgfx.fit: {message}", RuntimeWarning, stacklevel=2)
    if throw and stopped != "converged":
        raise FitError(f"jaxgfx.fit did not converge: {message}", res)
    return res


def _result_message(index: int) -> str:
    """optimistix's message for a RESULTS index (first paragraph)."""
    messages = optx.RESULTS._index_to_message
    text = messages[index] if 0 <= index < len(messages) else f"optimistix result {index}"
    return text.split("\n\n")[0].replace("\n", " ")
