"""Shared test settings. Tests run on the CPU; float64 tests opt in with `jax.enable_x64`.

Compilation dominates the suite's time, and many tests compile the same XLA program from
different Python functions or in different pytest-xdist workers (the same small scene rendered,
or differentiated, by several tests). JAX's persistent compilation cache finds those by the
program's fingerprint, so the suite gets one: a fresh temporary folder per test session,
created by the first process (the xdist controller, before it starts its workers, which inherit
the environment) and removed at the end. Every session starts with an empty cache; nothing
depends on an earlier run. A ``JAX_COMPILATION_CACHE_DIR`` set by the user is left as it is.

With ``pytest -n 2 --dist loadgroup`` (README), the tests that use a fixture of their own module
with module scope (a graded submission, a rendered image, a built wheel) go to one worker
together, so that the fixture is made once per run instead of once per worker that draws one of
its tests; every other test is handed out one at a time, which keeps the two workers busy to the
end. A module that shares state some other way (``functools.cache``) marks itself with
``pytest.mark.xdist_group``.

A module whose time is mostly XLA's optimisation of programs it runs only a few times, on small
images, asks for them unoptimised with ``pytest.mark.usefixtures("unoptimised_programs")``.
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

import jax  # noqa: E402  (after JAX_PLATFORMS; a plugin may have imported it before the variables)
import pytest  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" in os.environ:
    jax.config.update("jax_persistent_cache_min_compile_time_secs",
                      float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))


_SHARED_SCOPES = ("module", "package", "session")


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


def pytest_collection_modifyitems(config, items):
    """Give each test that uses a module-scoped fixture of its own module that module's
    ``xdist_group`` (a no-op unless pytest-xdist runs with ``--dist loadgroup``)."""
    import pytest

    for item in items:
        info = getattr(item, "_fixtureinfo", None)
        if info is None or item.get_closest_marker("xdist_group") is not None:
            continue
        module = item.nodeid.split("::", 1)[0]
        for defs in info.name2fixturedefs.values():
            if any(d.scope in _SHARED_SCOPES and d.baseid == module for d in defs):
                item.add_marker(pytest.mark.xdist_group(module))
                break


def pytest_sessionfinish(session, exitstatus):
    if os.environ.get("JAXGFX_TEST_CACHE_OWNER") == str(os.getpid()):
        shutil.rmtree(os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)
