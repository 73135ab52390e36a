"""``jaxgfx report``: error against run time for every approximate method, the stability suite's
measured errors, and what leaving out unused features saves. Writes ``docs/report.md`` and
``docs/img/report_*.png``.

Sections (``--only NAME``, repeatable):

- ``montecarlo``: path-traced error against samples per pixel and time, per estimator, against a
  high-spp reference;
- ``antialias``: ray-traced antialiasing (jittered spp) against a high-spp reference;
- ``soft``: the soft rasterizer's sigma and gamma against the hard rasterizer's image;
- ``shadows``: shadow-map size and PCF against exact shadow rays at the same visible points;
- ``tessellation``: icosphere level of the rasterizer against the ray-traced analytic sphere;
- ``precision``: float32 against float64 (error and time);
- ``stability``: runs the suite of :mod:`jaxgfx.stability` and lists every check with its
  measured error;
- ``leaveout``: program size and time with a feature on and off, and hidden-triangle culling.

Sizes (:func:`config`): the full run (default, under 15 minutes on a 2-core machine);
``--quick`` (small images and sweeps, and only a fast subset of the stability suite, chosen by
``--stability-k``, default :data:`QUICK_STABILITY`); ``--tiny`` (the smallest run that still
writes every table, plot and slope, compiled with XLA optimisation off: for tests of the report).
The header of the written file says which, and which stability cases ran.

Every timed program is compiled first (``jax.jit(f).lower(...).compile()``, timed apart) and then
called; the times are steady-state calls. Monte Carlo sweeps compile one program per estimator
and reach higher sample counts by averaging independent batches (keys ``fold_in(key, i)``), so
a curve's time is the time its samples took. Leave-out pairs are timed against each other in
interleaved rounds (:func:`jaxgfx.leaveout.time_pair`), their ratio given with its spread.

The parts, by job: ``_config`` (sizes of a run), ``_measure`` (errors, slopes, compiled
programs), ``_markdown`` (progress, plots, tables), ``_error`` (the error-against-time sections),
``_stability``, ``_leaveout``, and ``_run`` (the sections in order, the header, the command line).
"""

from ._config import MODES as MODES
from ._config import QUICK_STABILITY as QUICK_STABILITY
from ._config import SECTIONS as SECTIONS
from ._config import Config as Config
from ._config import config as config
from ._error import exact_visibility as exact_visibility
from ._markdown import Section as Section
from ._measure import Curve as Curve
from ._measure import loglog_slope as loglog_slope
from ._measure import relative_rmse as relative_rmse
from ._run import main as main
from ._run import run_sections as run_sections

__all__ = ["main", "SECTIONS", "MODES", "QUICK_STABILITY", "Config", "config", "Curve", "Section",
           "relative_rmse", "loglog_slope", "run_sections", "exact_visibility"]
