"""Shared test settings. Tests run on the CPU; float64 tests opt in with `jax.enable_x64`.

Compilation dominates the suite's time, and many tests compile the same XLA program from
different Python functions or in different pytest-xdist workers (the same small scene rendered,
or differentiated, by several tests). JAX's persistent compilation cache finds those by the
program's fingerprint, so the suite gets one: a fresh temporary folder per test session,
created by the first process (the xdist controller, before it starts its workers, which inherit
the environment) and removed at the end. Every session starts with an empty cache; nothing
depends on an earlier run. A ``JAX_COMPILATION_CACHE_DIR`` set by the user is left as it is.

With ``pytest -n 2 --dist loadfile --no-loadscope-reorder`` (README), each module runs on one
worker: its module-scoped fixtures (a graded submission, a rendered image, a built wheel), its
cached renders and the programs its tests share are made once per run, not once per worker
that draws one of its tests. Modules are handed out in collection order, which puts the longest
first (``_LONGEST_FIRST``), so that the two workers finish together.

A module whose time is mostly XLA's optimisation of programs it runs only a few times, on small
images, asks for them unoptimised with ``pytest.mark.usefixtures("unoptimised_programs")``; a
test of such a module that mostly runs its program asks for ``optimised_programs``. Every
process of the suite compiles with XLA's elemental CPU emitters (``FAST_COMPILE_FLAG``).
"""

import os
import shutil
import tempfile

os.environ.setdefault("JAX_PLATFORMS", "cpu")

if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="jaxgfx-test-xla-cache-")
    os.environ["JAXGFX_TEST_CACHE_OWNER"] = str(os.getpid())
    # Programs that compile in under half a second are not worth a file.
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")

# XLA's CPU fusion emitters (MLIR, the default) take about twice the CPU time to compile a
# program that its older elemental emitters take. The library already compiles its rasterizers
# and Whitted tracer with the elemental ones (jaxgfx/_xla.py); the path tracer's programs run
# faster with the fusion emitters, but only images far larger than the tests' feel it
# (docs/benchmarks.md, "Test suite"). The suite's processes
# (pytest-xdist workers, the grader's workers, other subprocesses that inherit the environment)
# compile with the elemental emitters; a user's own choice in ``XLA_FLAGS`` is left as it is.
# tests/test_wheel.py runs the installed package with XLA's defaults.
FAST_COMPILE_FLAG = "--xla_cpu_use_fusion_emitters=false"
if "xla_cpu_use_fusion_emitters" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = " ".join(x for x in (os.environ.get("XLA_FLAGS", ""), FAST_COMPILE_FLAG) if x)
    os.environ["JAXGFX_TEST_ADDED_XLA_FLAGS"] = FAST_COMPILE_FLAG  # what test_wheel takes out again

import jax  # noqa: E402  (after JAX_PLATFORMS; a plugin may have imported it before the variables)
import pytest  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" in os.environ:
    jax.config.update("jax_persistent_cache_min_compile_time_secs",
                      float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))


# The modules that take the most time (docs/benchmarks.md, "Test suite"), longest first, down to
# about 5 s: a long module handed out last would leave one worker running it alone.
_LONGEST_FIRST = ("test_cross_method.py", "test_antialias.py", "test_grading_attacks.py", "test_grading.py",
                  "test_stability.py", "test_texture_render.py", "test_pathtrace.py", "test_report.py",
                  "test_soft.py", "test_shadows.py", "test_fit.py", "test_against_scipy.py", "test_against_opengl_textures.py",
                  "test_raytrace.py", "test_xla.py",
                  "test_raster.py", "test_camera.py", "test_cache.py", "test_grading_mutations.py",
                  "test_leaveout.py", "test_accel.py", "test_wheel.py", "test_montecarlo.py", "test_safe.py",
                  "test_bench_pathtrace.py")


@pytest.fixture(scope="module")
def unoptimised_programs():
    """Compile the module's programs without XLA's backend optimisation (LLVM at -O0, no
    expensive passes: ``jax_disable_most_optimizations``). They compute the same operations,
    more slowly, and compile faster, which is what such a module mostly waits for
    (docs/benchmarks.md, "Test suite"). Compiled programs are keyed on these options, so the
    programs of other modules (in the same worker, or in the persistent cache) are not affected."""
    before = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", True)
    yield
    jax.config.update("jax_disable_most_optimizations", before)


@pytest.fixture
def optimised_programs():
    """XLA's full optimisation for one test of an ``unoptimised_programs`` module: a test whose
    time is mostly running a program (hundreds of path-tracer bounces) rather than compiling it."""
    before = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", False)
    yield
    jax.config.update("jax_disable_most_optimizations", before)


def pytest_collection_modifyitems(config, items):
    """The modules of ``_LONGEST_FIRST`` first, in its order; the others keep theirs."""
    rank = {name: i for i, name in enumerate(_LONGEST_FIRST)}

    def key(item):
        name = item.nodeid.split("::", 1)[0].rsplit("/", 1)[-1]
        return rank.get(name, len(rank))

    items.sort(key=key)  # stable: a module's tests stay together and in their order


def pytest_sessionfinish(session, exitstatus):
    if os.environ.get("JAXGFX_TEST_CACHE_OWNER") == str(os.getpid()):
        shutil.rmtree(os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)
