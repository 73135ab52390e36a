"""jaxgfx's persistent compilation cache (jaxgfx._cache) and ``jaxgfx cache``.

The folder logic (where, LRU bound, clearing) is tested on plain files; what JAX does with the
folder is tested in two fresh processes that share one folder and compile the same tiny programs
at the same time, which is also the only way to see the cache from outside a process.
"""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgfx import _cache, cli

ROOT = Path(__file__).resolve().parents[1]


def test_user_configured_cache_wins():
    # conftest.py configures JAX's cache folder for the suite, as a user may: jaxgfx keeps out.
    user_dir = jax.config.jax_compilation_cache_dir
    assert user_dir
    state = _cache.enable()
    assert state.owner == "user" and not state.enabled
    assert jax.config.jax_compilation_cache_dir == user_dir
    assert Path(user_dir) == state.directory


def test_base_dir_order(monkeypatch, tmp_path):
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert _cache.base_dir({}) == tmp_path / "home" / ".cache" / "jaxgfx" / "xla"
    assert _cache.base_dir({"XDG_CACHE_HOME": str(tmp_path / "xdg")}) == tmp_path / "xdg" / "jaxgfx" / "xla"
    env = {"XDG_CACHE_HOME": str(tmp_path / "xdg"), "JAXGFX_CACHE_DIR": str(tmp_path / "mine")}
    assert _cache.base_dir(env) == tmp_path / "mine"


def test_switch_and_bound_from_environment():
    for off in ("0", "off", "False", "no"):
        state = _cache.plan({"JAXGFX_CACHE": off})
        assert state.owner == "off" and not state.enabled and "JAXGFX_CACHE" in state.reason
    with pytest.raises(ValueError, match="JAXGFX_CACHE_MAX_MB"):
        _cache._max_bytes({"JAXGFX_CACHE_MAX_MB": "lots"})
    with pytest.raises(ValueError, match="JAXGFX_CACHE=0"):
        _cache._max_bytes({"JAXGFX_CACHE_MAX_MB": "0"})
    assert _cache._max_bytes({"JAXGFX_CACHE_MAX_MB": "2"}) == 2 * 1024 * 1024
    assert _cache._max_bytes({}) == _cache.DEFAULT_MAX_MB * 1024 * 1024


def test_folder_name_names_the_versions():
    import jaxlib

    import jaxgfx

    name = _cache.version_folder_name()
    assert f"jaxgfx-{jaxgfx.__version__}_" in name
    assert f"_jax-{jax.__version__}_" in name and f"_jaxlib-{jaxlib.__version__}_" in name
    assert _cache._FOLDER_PATTERN.match(name) and "/" not in name


def _entry(folder: Path, key: str, size: int, atime_ns: int | None):
    (folder / f"{key}-cache").write_bytes(b"x" * size)
    if atime_ns is not None:
        (folder / f"{key}-atime").write_bytes(atime_ns.to_bytes(8, "little"))


def test_tidy_evicts_least_recently_used_and_adds_missing_access_times(tmp_path):
    # Entries a..e of 100 bytes, last used in the order given by their stamps; "c" has no
    # access-time file (written without eviction), so its file's modification time stands in.
    _entry(tmp_path, "a", 100, 5_000)
    _entry(tmp_path, "b", 100, 1_000)
    _entry(tmp_path, "c", 100, None)
    os.utime(tmp_path / "c-cache", ns=(3_000, 3_000))
    _entry(tmp_path, "d", 100, 4_000)
    _entry(tmp_path, "e", 100, 2_000)
    _cache._tidy(tmp_path, max_bytes=300)  # keeps the three most recent: a (5000), d (4000), c (3000)
    left = sorted(p.name[:-6] for p in tmp_path.glob("*-cache"))
    assert left == ["a", "c", "d"]
    assert sorted(p.name[:-6] for p in tmp_path.glob("*-atime")) == ["a", "c", "d"]
    assert int.from_bytes((tmp_path / "c-atime").read_bytes(), "little") == 3_000
    _cache._tidy(tmp_path, max_bytes=300)  # within the bound: nothing more goes
    assert len(list(tmp_path.glob("*-cache"))) == 3


def test_clear_removes_only_jaxgfx_folders(tmp_path, capsys):
    env = {"JAXGFX_CACHE_DIR": str(tmp_path)}
    ours = [tmp_path / "jaxgfx-0.1.0_jax-0.4.30_jaxlib-0.4.30_x86_64-0123abcd",
            tmp_path / _cache.version_folder_name()]
    for f in ours:
        f.mkdir()
        _entry(f, "k", 10, 1)
    other = tmp_path / "notes"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    (tmp_path / "keep.txt").write_text("mine")
    assert _cache.version_folders(env) == sorted(ours)
    assert sorted(_cache.clear(env)) == sorted(ours)
    assert not any(f.exists() for f in ours)
    assert (other / "keep.txt").exists() and (tmp_path / "keep.txt").exists()


def test_cli_cache_info_and_clear(monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("JAXGFX_CACHE_DIR", str(tmp_path))
    folder = tmp_path / _cache.version_folder_name()
    folder.mkdir()
    assert cli.main(["cache", "info", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    # In the suite the user's (conftest's) folder is JAX's cache, so info reports that one.
    assert info["directory"] == jax.config.jax_compilation_cache_dir and not info["enabled"]
    assert info["other_version_folders"] == 1
    assert info["exported_programs"] == 0  # jaxgfx keeps none in a folder the user configured
    assert cli.main(["cache", "clear"]) == 0
    assert f"removed {folder}" in capsys.readouterr().out
    assert not folder.exists()
    monkeypatch.setenv("JAXGFX_CACHE_MAX_MB", "many")
    assert cli.main(["cache", "info"]) == 2
    assert "JAXGFX_CACHE_MAX_MB" in capsys.readouterr().err


_CHILD = textwrap.dedent("""
    import json, os, sys
    import jax, jax.numpy as jnp
    import jax.monitoring
    from jaxgfx import _cache

    hits = []
    jax.monitoring.register_event_listener(
        lambda e, **kw: hits.append(e) if e == "/jax/compilation_cache/cache_hits" else None)
    state = _cache.enable()
    config = {"dir": jax.config.jax_compilation_cache_dir,
              "min_compile_s": jax.config.jax_persistent_cache_min_compile_time_secs,
              "max_size": jax.config.jax_compilation_cache_max_size}
    # Every program of this test must be written, however fast it compiles.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    # A torn or unreadable entry must fail the test, not just warn.
    jax.config.update("jax_raise_persistent_cache_errors", True)
    x = jnp.arange(8.0)
    programs = [jax.jit(lambda x, i=i: jnp.sin(x) * i + jnp.cumsum(x) ** 2) for i in range(12)]
    first = [float(f(x).sum()) for f in programs]
    jax.clear_caches()  # forget the compiled programs in memory: the next calls read the folder
    programs = [jax.jit(lambda x, i=i: jnp.sin(x) * i + jnp.cumsum(x) ** 2) for i in range(12)]
    again = [float(f(x).sum()) for f in programs]
    _cache.main(["info", "--json"])
    print(json.dumps({"owner": state.owner, "config": config, "hits": len(hits),
                      "same": first == again}))
""")


def test_two_processes_share_one_folder(tmp_path):
    base = tmp_path / "cache"
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_") or k == "JAX_PLATFORMS"}
    env.update(JAXGFX_CACHE_DIR=str(base), JAXGFX_CACHE_MAX_MB="64",
               PYTHONPATH=os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]))
    # One process states its own compile-time threshold (kept), the other leaves it to jaxgfx.
    env_user = dict(env, JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0.25")
    procs = [subprocess.Popen([sys.executable, "-c", _CHILD], env=e, cwd=tmp_path, text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE) for e in (env, env_user)]
    outs = [p.communicate(timeout=240) for p in procs]
    for p, (_out, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err[-3000:]
    results = [json.loads(out.strip().splitlines()[-1]) for out, _ in outs]
    infos = [json.loads("\n".join(out.strip().splitlines()[:-1])) for out, _ in outs]
    folder = base / _cache.version_folder_name()
    for r, info in zip(results, infos, strict=True):
        assert r["owner"] == "jaxgfx" and r["config"]["dir"] == str(folder)
        assert r["config"]["max_size"] == 64 * 1024 * 1024
        # All 12 programs came back from the folder after the in-memory caches were dropped,
        # whichever process wrote them, and computed the same numbers.
        assert r["hits"] >= 12 and r["same"]
        assert info["enabled"] and info["directory"] == str(folder) and info["entries"] >= 12
    assert results[0]["config"]["min_compile_s"] == _cache.MIN_COMPILE_TIME_SECS
    assert results[1]["config"]["min_compile_s"] == 0.25
    entries = sorted(p.name[: -len("-cache")] for p in folder.glob("*-cache"))
    # JAX's eviction needs an access-time file beside every entry (it fails on a missing one).
    assert entries == sorted(p.name[: -len("-atime")] for p in folder.glob("*-atime"))


# --- exported render programs (jaxgfx._exported) ------------------------------------------------

from jaxgfx import _exported  # noqa: E402
from jaxgfx.render import _render_jit, render_fn  # noqa: E402
from jaxgfx.scene import load_scene  # noqa: E402


@pytest.fixture
def fresh_exports(monkeypatch):
    """An empty in-process memo."""
    monkeypatch.setattr(_exported, "_memo", {})
    monkeypatch.setattr(_exported, "_failed", set())


def _tiny(**render):
    return load_scene("seed-sphere", overrides={"render": {"method": "raytrace", "width": 16,
                                                          "height": 16, **render}})


def _forget_process(monkeypatch):
    """As a new process: nothing kept in memory (the folder stays)."""
    monkeypatch.setattr(_exported, "_memo", {})
    monkeypatch.setattr(_exported, "_failed", set())


def test_exported_program_renders_the_traced_image_and_is_read_back(tmp_path, monkeypatch, fresh_exports):
    scene, key = _tiny(), jax.random.key(3)
    expected = _render_jit(scene, key)
    render_one = render_fn("raytrace")
    prog = _exported.prepare(scene, key, tmp_path, render_one)
    assert prog.how == "exported"
    files = list((tmp_path / _exported.FOLDER).glob(f"*{_exported.SUFFIX}"))
    assert [f.name for f in files] == [f"{prog.digest}{_exported.SUFFIX}"]
    # The same program, so the same operations in the same order: bit for bit.
    assert (prog.call(*prog.args) == expected).all()
    assert _exported.prepare(scene, key, tmp_path, render_one).how == "memo"
    _forget_process(monkeypatch)
    again = _exported.prepare(scene, key, tmp_path, render_one)
    assert again.how == "read" and again.digest == prog.digest
    assert (again.call(*again.args) == expected).all()
    # New leaf values, same shapes: the same program; a static field changed: another one.
    brighter = jax.tree.map(lambda x: x * 1.5 if jax.numpy.issubdtype(x.dtype, jax.numpy.floating) else x,
                            scene)
    bright = _exported.prepare(brighter, key, tmp_path, render_one)
    assert bright.digest == prog.digest
    assert (bright.call(*bright.args) == _render_jit(brighter, key)).all()
    other = _exported.prepare(_tiny(width=17), key, tmp_path, render_one)
    assert other.digest != prog.digest and other.how == "exported"
    # The legacy raw uint32 key is a key of its own kind.
    raw = _exported.prepare(scene, jax.random.PRNGKey(3), tmp_path, render_one)
    assert raw.digest != prog.digest
    assert (raw.call(*raw.args) == _render_jit(scene, jax.random.PRNGKey(3))).all()


def test_unreadable_or_foreign_files_fall_back_to_tracing(tmp_path, monkeypatch, fresh_exports):
    scene, key = _tiny(), jax.random.key(0)
    expected = _render_jit(scene, key)
    render_one = render_fn("raytrace")
    prog = _exported.prepare(scene, key, tmp_path, render_one)
    path = tmp_path / _exported.FOLDER / f"{prog.digest}{_exported.SUFFIX}"
    good = path.read_bytes()
    head = _exported.MAGIC + prog.digest.encode() + b"\n"
    other_digest = "0" * len(prog.digest)
    for bad in (b"", good[: len(head) + 40], head + b"\x00garbage" * 50,
                _exported.MAGIC + other_digest.encode() + b"\n" + good[len(head):]):
        path.write_bytes(bad)
        _forget_process(monkeypatch)
        p = _exported.prepare(scene, key, tmp_path, render_one)
        assert p.how == "exported"  # traced and written afresh
        assert (p.call(*p.args) == expected).all()
        assert path.read_bytes().startswith(head)


def test_transformations_and_switched_off_cache_trace_as_before(tmp_path, fresh_exports):
    import equinox as eqx

    scene, key = _tiny(), jax.random.key(0)
    render_one = render_fn("raytrace")
    seen = []

    def f(s):
        # Under grad, vmap or a jit of the user's the leaves are tracers: render traces as usual.
        seen.append(_exported.prepare(s, key, tmp_path, render_one))
        return s.camera.position.sum()

    jax.grad(lambda c: f(eqx.tree_at(lambda s: s.camera.position, scene, c)))(scene.camera.position)
    jax.vmap(lambda c: f(eqx.tree_at(lambda s: s.camera.position, scene, c)))(
        jax.numpy.stack([scene.camera.position] * 2))
    jax.jit(f)(scene)
    assert seen == [None, None, None]
    assert _exported.prepare(scene, key, None, render_one) is None  # the cache is off
    assert not (tmp_path / _exported.FOLDER).exists()


def test_canonical_text_of_static_data():
    # A set's order follows string hashing (random per process): the text sorts it.
    canon = _exported._canon
    assert canon(frozenset({"diffuse", "ambient"})) == canon(frozenset({"ambient", "diffuse"}))
    assert canon((1, 1.0, True, None, "a")) != canon((1.0, 1, True, None, "a"))
    with pytest.raises(_exported._NoCanon):
        _exported._canon(object())


_RENDER_CHILD = textwrap.dedent("""
    import json, sys
    import jax, jax.monitoring, numpy as np
    import jaxgfx, jaxgfx.raytrace
    from jaxgfx import _exported

    traced = []
    original = jaxgfx.raytrace.render_raytrace
    jaxgfx.raytrace.render_raytrace = lambda *a: traced.append(1) or original(*a)
    hits = []
    jax.monitoring.register_event_listener(
        lambda e, **kw: hits.append(e) if e == "/jax/compilation_cache/cache_hits" else None)
    scene = jaxgfx.load_scene("seed-sphere", overrides={"render": {"method": "raytrace",
                                                                   "width": 16, "height": 16}})
    img = jaxgfx.render(scene)
    np.save(sys.argv[1], np.asarray(img))
    print(json.dumps({"traced": len(traced), "hits": len(hits), "scipy": "scipy.linalg" in sys.modules,
                      "exported": _exported.FOLDER in {p.name for p in
                                                       jaxgfx._cache.enable().directory.iterdir()}}))
""")


def test_second_process_neither_traces_nor_compiles(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_") or k == "JAX_PLATFORMS"}
    env.update(JAXGFX_CACHE_DIR=str(tmp_path / "cache"),
               PYTHONPATH=os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]))
    results = []
    for i, seed in enumerate(("1", "2")):  # other string hashes: set orders differ between them
        p = subprocess.run([sys.executable, "-c", _RENDER_CHILD, str(tmp_path / f"{i}.npy")],
                           env=dict(env, PYTHONHASHSEED=seed), cwd=tmp_path, text=True,
                           capture_output=True, timeout=240)
        assert p.returncode == 0, p.stderr[-3000:]
        results.append(json.loads(p.stdout.strip().splitlines()[-1]))
    first, second = results
    assert first["traced"] == 1 and first["exported"]
    # The second process called the renderer's Python code not at all, and XLA's program came
    # from the persistent cache.
    assert second["traced"] == 0 and second["hits"] >= 1
    # A render program calls no LAPACK kernel, so neither process set LAPACK up (SciPy's import).
    assert not first["scipy"] and not second["scipy"]
    import numpy as np

    assert (np.load(tmp_path / "0.npy") == np.load(tmp_path / "1.npy")).all()


def test_exported_call_skips_the_linear_algebra_set_up_unless_the_program_uses_it():
    # (The name avoids the kernels' prefix: a module's debug locations name the test function.)
    from jax import export

    a = np.array([[4.0, 1.0, 0.0], [1.0, 3.0, 1.0], [0.0, 1.0, 2.0]], np.float32)
    b = np.array([1.0, 2.0, 3.0], np.float32)
    solve = export.export(jax.jit(jnp.linalg.solve))(a, b)
    sine = export.export(jax.jit(jnp.sin))(b)
    assert _exported.needs_lapack(solve) and not _exported.needs_lapack(sine)
    # Both run through the wrapper; the solve against a float64 numpy reference (float32
    # elimination on a well-conditioned 3x3: a few ulps).
    got = _exported._Call(jax.jit(solve.call), _exported.needs_lapack(solve))(a, b)
    np.testing.assert_allclose(np.asarray(got), np.linalg.solve(a.astype(np.float64), b), rtol=1e-5)
    np.testing.assert_array_equal(np.asarray(_exported._Call(jax.jit(sine.call), False)(b)),
                                  np.asarray(jnp.sin(b)))
