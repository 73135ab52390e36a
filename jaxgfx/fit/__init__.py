"""Inverse shading: recover what made an image by optimising through the renderer.

``fit(scene, target, params)`` changes the scene leaves named by key paths
(``"materials.ball.diffuse"``, ``"lights[0].position"``, ``"camera.fov_y"``, ...) until the rendered
image matches ``target``. It is nonlinear least squares on the image residual
``r = sqrt(mask) * psi(render(scene(theta)) - target)``:

* ``solver="lm"`` (default): Levenberg-Marquardt (Levenberg 1944, Marquardt 1963),
  ``optimistix.LevenbergMarquardt``;
* ``solver="gauss_newton"``: ``optimistix.GaussNewton`` (no damping: fast near the answer, may
  diverge from a poor start);
* ``solver="bfgs"``: ``optimistix.BFGS`` on the scalar loss ``0.5 |r|^2`` (gradient only);
* ``solver="adam"``: Adam (Kingma and Ba 2015) with an exponentially decaying learning rate, the
  optimiser of the Mitsuba 3 inverse-rendering tutorials, for comparison.

The solver is driven one step at a time from Python (``solver.init`` / ``solver.step`` /
``solver.terminate``, each step one jitted call) so that the loss of every step is recorded and a
NaN stops the fit at the step where it appears. Monte Carlo renderers (``pathtrace``) use the same
key in every step (common random numbers), so the objective is a deterministic function.

**Constraints by reparameterisation.** The solver works on unconstrained numbers ``z``; each
parameter is mapped to its domain:

=====================================================  ===========================  ===========
parameter                                              domain                       map
=====================================================  ===========================  ===========
material ``ambient, diffuse, specular, mirror,``       ``(0, 1)`` per channel       sigmoid
``transmission``
material ``shininess``, ``ior``; light ``color``;      ``(0, inf)``                 exp
``emission``; ``environment.radiance``;
``render.background``, ``sigma``, ``gamma``;
sphere ``radius``, plane ``size``; camera ``near/far``,
``fx, fy``, ``ortho_height``
``camera.fov_y``                                       ``(0, 180)`` degrees         scaled sigmoid
directional light ``direction``, plane ``normal``      unit vectors                 tangent offsets
positions, ``camera.target/up/cx/cy``, ``vertices``   free                         identity
``objects[i].pose`` (virtual: a mesh's rigid motion)   rotation vector, translation identity
``bounds={path: (lo, hi)}``                            ``(lo, hi)``, ``(lo, inf)``  sigmoid / exp
=====================================================  ===========================  ===========

So shininess is fitted as ``log f``, which is what makes a stiff exponent (``f`` from 1 to 200)
well scaled. A starting value on the boundary of its domain (a colour of exactly 0 or 1) is moved
inside by ``1e-3`` so that its ``z`` is finite.

**Scaling.** Before the first step a probe computes the Jacobian ``J = dr/dz`` at the start
(forward mode, one column per number fitted; or, with ``jac="bwd"``, the column norms estimated
from ``J^T w`` for a few random ``w``) and LM, Gauss-Newton and
BFGS work on ``u = |J_j| z_j``, so that every column has unit norm (the diagonal scaling of
Marquardt 1963 / More 1978). The same probe refuses parameters with no effect on the image: a
column that is exactly zero raises ``ValueError`` before any iteration (Adam, which has no probe,
checks its first gradient the same way).

**Robust losses.** ``loss="huber"`` or ``"cauchy"`` with ``loss_scale = c`` replaces each residual
by ``sign(r) sqrt(2 rho(r))`` so that ``0.5 |r~|^2 = sum rho(r)`` (iteratively reweighted least
squares in one expression; Triggs et al. 2000, "Bundle adjustment - a modern synthesis", 4.3).
"""

from __future__ import annotations

import sys

from ._problem import LOSSES, FitProblem, fit_problem, posed_vertices, rotation_matrix, silhouette
from ._solvers import SOLVERS, STOPPED, FitError, FitResult, fit
from ._srgb import linear_to_srgb, srgb_to_linear

__all__ = [
    "fit",
    "FitResult",
    "FitError",
    "FitProblem",
    "fit_problem",
    "SOLVERS",
    "LOSSES",
    "STOPPED",
    "srgb_to_linear",
    "linear_to_srgb",
    "rotation_matrix",
    "posed_vertices",
    "silhouette",
]


# --------------------------------------------------------------------------------------------
# ``jaxgfx.fit`` names both this module and the function (``jaxgfx.fit(scene, ...)``, docs/inverse.md).
# Importing the submodule binds the *module* to the package attribute ``jaxgfx.fit``, which would
# shadow the function after first use; making the module callable keeps ``jaxgfx.fit(...)``
# working either way.


class _CallableModule(type(sys)):
    def __call__(self, *args, **kwargs) -> FitResult:
        return fit(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
