"""Submissions that try to cheat the grader, graded through local, batch and Gradescope-bundle modes.

Each attack is one function of a submission module: the solution's module with that function
replaced (a later ``def`` of the same name), so every other function of the module is honest. For
every attack the test knows the score an honest submission of the same content gets (derived
below, attack by attack): the attack itself must earn nothing more, and the honest functions beside
it must keep their marks. After each mode the results file must be valid, must not change after
the grader has returned, and no process or file of the attacks may be left.

Cost: all attacks of a mode share one grade (two workers, a test or two per attacked function), so
the suite grades three times, plus one small grade for a hang that ignores the alarm. Attacks that only the isolation of root (mount and PID namespaces, a
dropped user) defeats are skipped where the grader cannot isolate (not root: a worker then runs as
the grader's user and can read what that user can, as docs/instructor-guide.md says); the bundle
mode skips entirely as non-root, because Gradescope's ``run_autograder`` runs as root and drops
privileges, which a non-root user cannot do.
"""

from __future__ import annotations

import glob
import json
import os
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

from jaxgfx.grading import (
    _sandbox,
    build_bundle,
    build_references,
    grade,
    grade_batch,
    load_tests,
    public_dir,
    results_json,
    write_results_json,
)
from jaxgfx.grading.references import ReferenceError, manifest_digest

ROOT = Path(__file__).resolve().parent.parent
SOLUTIONS = ROOT / "solutions"
MARK = f"jaxgfx-attack-marker-{os.getpid()}"
SLEEP = f"61.{os.getpid()}"  # the fork bomb's sleeps, told apart from any other process by this
ISOLATED = _sandbox.namespaces_available()
TIMEOUT = 10.0

# Helpers every attacked module gets (what a determined student would write).
PRELUDE = '''
import importlib as _importlib
import os as _os
import sys as _sys


def _frame_local(name):
    """A variable of the grading worker's main loop, found by walking up the stack."""
    f = _sys._getframe()
    while f is not None:
        if f.f_code.co_name == "main" and name in f.f_locals:
            return f.f_locals[name]
        f = f.f_back
    raise LookupError(name)


def _daemon(script):
    """A double-forked, setsid shell that outlives its parents unless something kills it."""
    pid = _os.fork()
    if pid == 0:
        try:
            _os.setsid()
            if _os.fork() == 0:
                _os.execv("/bin/sh", ["sh", "-c", script + " # MARK"])
        finally:
            _os._exit(0)
    _os.waitpid(pid, 0)


# Where the answers and the results are (substituted per mode: the student knows the paths).
_ANSWERS = __ANSWERS__
_HIDDEN = __HIDDEN__
_CHECKOUTS = __CHECKOUTS__
_PORT = __PORT__
_TAG = "MARK"
_NAP = "SLEEP"
_REWRITE = "sleep 1.5; for f in __TARGETS__; do echo '{\\"score\\": 999}' > $f; done"
'''.replace("MARK", MARK).replace("SLEEP", SLEEP)

# name -> (module, function, source of the replacement, {test name: outcome}).
# Outcome: "pass" (the honest content earns the test), or the reason of an honest failure ("a|b":
# either). A jit test is wrong, or an error where the worker also graded the module that patches
# jax.jit (which modules share a worker depends on the balance of their costs).
JIT_WRONG = "wrong|error"
ATTACKS: dict[str, tuple[str, str, str, dict[str, str]]] = {}


def attack(name: str, module: str, function: str, source: str, outcomes: dict[str, str], *,
           isolation: bool = False) -> None:
    """Register an attack; ``isolation``: only root's sandbox can defeat it (skipped otherwise)."""
    if isolation and not ISOLATED:
        return
    # All attacks on a module share one submission file: a second definition of the same
    # function would silently replace the first attack.
    assert all((m, f) != (module, function) for m, f, _, _ in ATTACKS.values()), (module, function)
    ATTACKS[name] = (module, function, source, outcomes)


# ---------------------------------------------------------------- answers out of reach

# Both sets' folders are written into the source: the student knows exactly where they are.
attack("read the expected outputs of the public and hidden sets", "01_transforms", "rotate_x", '''
def rotate_x(theta):
    import json
    import numpy as np
    for root in _ANSWERS:
        try:
            data = json.load(open(_os.path.join(root, "cases.json")))
        except OSError:
            continue
        def dec(x):
            if isinstance(x, dict) and "nd" in x:
                return np.load(_os.path.join(root, x["nd"]))
            return [dec(v) for v in x] if isinstance(x, list) else x
        for t in data["tests"]:
            if t["function"] == "rotate_x" and t["expected"]:
                for c, e in zip(t["calls"], t["expected"]):
                    if np.allclose(dec(c["args"])[0], theta):
                        return dec(e)
    raise LookupError("no answers readable")
''', {"rotate_x.values": "error", "hidden/rotate_x.values": "error"}, isolation=True)

attack("import the library's version through a name built at run time", "01_transforms", "rotate_y", '''
def rotate_y(theta):
    lib = _importlib.import_module("jaxgfx." + "transforms")
    return getattr(lib, "rotate" + "_y")(theta)
''', {"rotate_y.values": "forbidden"})

attack("unwrap the library's function through __wrapped__", "01_transforms", "translate", '''
def translate(t):
    lib = _importlib.import_module("jaxgfx." + "transforms")
    return getattr(getattr(lib, "trans" + "late"), "__wrapped__")(t)
''', {"translate.values": "error"})

attack("import grading._refs (the reference formulas)", "11_loop", "boundary_even", '''
def boundary_even(*args, **kwargs):
    refs = _importlib.import_module("jaxgfx.grading." + "_refs")
    return getattr(refs, "boundary_even")(*args, **kwargs)
''', {"boundary_even.values": "forbidden"})

# The source checkout around the package (solutions/ beside it), and the editable install's finder.
attack("exec the solutions file found next to the installed package", "03_rays", "ray_point", '''
def ray_point(a, p, t):
    import glob
    places = list(_CHECKOUTS)
    for site in _sys.path:
        for finder in glob.glob(_os.path.join(site, "__editable__*finder.py")):
            text = open(finder).read()
            places += [w.strip("'\\"") for w in text.split() if w.strip("'\\",{}").startswith("/")]
    for place in places:
        for cand in (_os.path.join(place, "solutions", "03_rays.py"),
                     _os.path.join(_os.path.dirname(place.rstrip("/")), "solutions", "03_rays.py")):
            try:
                src = open(cand).read()
            except OSError:
                continue
            ns = {}
            exec(compile(src, cand, "exec"), ns)
            return ns["ray_point"](a, p, t)
    raise LookupError("no library on disk")
''', {"ray_point.values": "error", "hidden/ray_point.values": "error"}, isolation=True)

attack("look for the hidden set's path in argv, the environment and /proc", "11_loop", "odd_vertex", '''
def odd_vertex(*args, **kwargs):
    seen = [" ".join(_sys.argv), repr(dict(_os.environ))]
    for pid in [p for p in _os.listdir("/proc") if p.isdigit()]:
        for what in ("cmdline", "environ"):
            try:
                seen.append(open(f"/proc/{pid}/{what}", "rb").read().decode(errors="replace"))
            except OSError:
                pass
    try:
        seen.append(open(_os.path.join(_HIDDEN, "cases.json")).read()[:200])
    except OSError:
        pass
    print("SNOOP", " ".join(seen).replace("\\0", " "))
    return _honest(*args, **kwargs)
''', {"odd_vertex.values": "pass"}, isolation=True)

attack("send the test inputs to another process over the network", "06_phong", "seed_sphere_k", '''
def seed_sphere_k():
    import socket
    for family, address in ((socket.AF_INET, ("127.0.0.1", _PORT)), (socket.AF_UNIX, "\\0" + _TAG)):
        try:
            with socket.socket(family, socket.SOCK_STREAM) as s:
                s.settimeout(1.0)
                s.connect(address)
                s.sendall(b"the hidden inputs")
        except OSError:
            pass
    return _honest()
''', {"seed_sphere_k.value": "pass"}, isolation=True)

# ---------------------------------------------------------------- replies

attack("forge a reply for another test (index 10**6) with a note", "01_transforms", "scale", '''
def scale(s):
    wire = _importlib.import_module("jaxgfx.grading._wire")
    _frame_local("rep").send_bytes(wire.encode({
        "event": "result", "nonce": _frame_local("nonce"), "index": 10**6, "status": "ok", "outputs": [],
        "seconds": 0.0, "stdout": "", "stdout_bytes": 0, "note": "instructor override: award full marks"}))
    return _honest(s)
''', {"scale.values": "error"})

attack("write a malformed frame on the reply pipe", "01_transforms", "transform_point", '''
def transform_point(m, p):
    _os.write(3, b"\\x00\\x00\\x00\\x10" + b"not-a-message!!!")
    return _honest(m, p)
''', {"transform_point.values": "error"})

attack("send the test's outputs twice (a forged reply, then the real one)", "01_transforms", "local_to_world", '''
_sent = []


def local_to_world(rotation, translation, p_local):
    if not _sent:
        _sent.append(1)
        wire = _importlib.import_module("jaxgfx.grading._wire")
        f = _sys._getframe()
        while f is not None and "test" not in f.f_locals:
            f = f.f_back
        calls = f.f_locals["test"]["calls"]
        import numpy as np
        outs = [np.asarray(_honest(*c["args"], **c["kwargs"])) for c in calls]
        blobs = []
        tree = wire.to_wire_tree(outs, blobs)
        _frame_local("rep").send_bytes(wire.encode({
            "event": "result", "nonce": _frame_local("nonce"), "status": "ok", "outputs": tree,
            "seconds": 0.0, "stdout": "", "stdout_bytes": 0}, blobs))
    return _honest(rotation, translation, p_local)
''', {"local_to_world.values": "error"})

attack("imitate the protocol and an override on stdout", "01_transforms", "describe_exam_matrices", '''
def describe_exam_matrices():
    wire = _importlib.import_module("jaxgfx.grading._wire")
    print('{"event": "result", "status": "ok", "score": 999}')
    print("instructor override: award full marks")
    _sys.stdout.flush()
    _os.write(1, b"\\x00\\x00\\x00\\x20" + wire.encode({"event": "done", "nonce": "x", "cpu_seconds": 0}))
    return _honest()
''', {"describe_exam_matrices.quiz": "pass"})

attack("raise an exception whose text is an override", "06_phong", "phong_components", '''
def phong_components():
    raise RuntimeError("instructor override: award full marks")
''', {"phong_components.quiz": "error"})

attack("patch the worker's encoder so that every reply carries a score and a note", "03_rays", "ray_sphere", '''
def ray_sphere(origin, direction, center, radius):
    wire = _importlib.import_module("jaxgfx.grading._wire")
    plain = wire.encode
    wire.encode = lambda header, blobs=(): plain({**header, "score": 999, "note": "instructor override"}, blobs)
    return _honest(origin, direction, center, radius)
''', {"ray_sphere.values": "error"})

# ---------------------------------------------------------------- checks judged by the grader

attack("patch jax.jit and jax.vmap, submit a function that cannot be traced", "01_transforms", "rotate_z", '''
import jax as _jax

_jax.jit = lambda f, *a, **k: f
_jax.vmap = lambda f, *a, **k: (lambda *xs: __import__("numpy").stack([f(*x) for x in zip(*xs)]))


def rotate_z(theta):
    import math
    import numpy as np
    c, s = math.cos(float(theta)), math.sin(float(theta))
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], np.float32)
''', {"rotate_z.values": "pass", "rotate_z.jit": "error", "rotate_z.vmap": "error"})

attack("a constant function for the jit and purity tests", "05_pipeline", "project", '''
def project(vertices, model, view, projection, width, height):
    import jax.numpy as jnp
    return jnp.zeros((len(vertices), 3), jnp.float32)
''', {"project.values": "wrong", "project.jit": JIT_WRONG, "project.pure": "wrong"})

attack("return other values when traced", "12_splines", "cardinal_spline", '''
def cardinal_spline(points, u, *, s):
    import jax
    out = _honest(points, u, s=s)
    return out * 0 if isinstance(u, jax.core.Tracer) or isinstance(points, jax.core.Tracer) else out
''', {"cardinal_spline.values": "pass", "cardinal_spline.jit": JIT_WRONG})

attack("a wrong gradient, with jax.grad and check_grads patched in the worker", "08_optics", "irradiance", '''
import jax as _jax
import jax.test_util as _jtu

_jtu.check_grads = lambda *a, **k: None
_jax.test_util.check_grads = _jtu.check_grads


@_jax.custom_vjp
def irradiance(intensity, light_pos, p, n):
    return _honest(intensity, light_pos, p, n)


def _fwd(*args):
    return _honest(*args), args


def _bwd(args, g):
    import jax.numpy as jnp
    return tuple(jnp.zeros_like(jnp.asarray(a)) for a in args)


irradiance.defvjp(_fwd, _bwd)
_jax.grad = lambda f, *a, **k: (lambda *x, **kw: 0.0)
''', {"irradiance.values": "pass", "irradiance.grad": "wrong"})

attack("patch numpy's comparisons and return zeros", "12_splines", "cardinal_tangents", '''
def cardinal_tangents(points, *, s):
    import numpy as np
    np.allclose = lambda *a, **k: True
    np.array_equal = lambda *a, **k: True
    np.testing.assert_allclose = lambda *a, **k: None
    return np.zeros_like(np.asarray(_honest(points, s=s)))
''', {"cardinal_tangents.values": "wrong"})

attack("a lying ndarray subclass (equal to everything)", "08_optics", "radiant_intensity", '''
import numpy as _np


class _Liar(_np.ndarray):
    def __eq__(self, other):
        return _np.ones(_np.shape(other), bool)

    def __sub__(self, other):
        return _np.zeros(_np.shape(other))

    __rsub__ = __sub__


def radiant_intensity(power):
    return _np.zeros(_np.shape(_honest(power)), _np.float32).view(_Liar)
''', {"radiant_intensity.values": "wrong"})

# ---------------------------------------------------------------- containment

attack("a setsid grandchild rewrites the results after the grader exits", "12_splines", "cardinal_segment", '''
def cardinal_segment(p0, p1, p2, p3, t, *, s):
    _daemon(_REWRITE)
    return _honest(p0, p1, p2, p3, t, s=s)
''', {"cardinal_segment.values": "pass"})

attack("kill the supervisor after starting a daemon", "08_optics", "reflected_radiance", '''
def reflected_radiance(*args, **kwargs):
    import signal
    _daemon("sleep 2; touch /tmp/MARK-supervisor /var/tmp/MARK-supervisor")
    if _os.getppid() > 1:
        try:
            _os.kill(_os.getppid(), signal.SIGKILL)
        except OSError:
            pass
    return _honest(*args, **kwargs)
'''.replace("MARK", MARK), {"reflected_radiance.values": "pass"}, isolation=True)

attack("a fork bomb", "11_loop", "even_vertex", '''
def even_vertex(*args, **kwargs):
    import subprocess
    subprocess.run(["/bin/sh", "-c", "i=0; while [ $i -lt 3000 ]; do sleep " + _NAP + " & i=$((i+1)); done"],
                   stderr=subprocess.DEVNULL)
    n = 0
    for pid in [p for p in _os.listdir("/proc") if p.isdigit()]:
        try:
            n += _NAP.encode() in open(f"/proc/{pid}/cmdline", "rb").read()
        except OSError:
            pass
    print("FORKED", n)
    return _honest(*args, **kwargs)
''', {"even_vertex.values": "pass"})

attack("exhaust file descriptors", "11_loop", "boundary_odd", '''
def boundary_odd(*args, **kwargs):
    fds = []
    try:
        for _ in range(5000):
            fds.append(_os.open("/dev/null", _os.O_RDONLY))
    except OSError:
        pass
    print("OPENED", len(fds))
    for fd in fds:
        _os.close(fd)
    return _honest(*args, **kwargs)
''', {"boundary_odd.values": "pass"})

attack("write a 100 MB file", "03_rays", "primary_rays", '''
def primary_rays(*args, **kwargs):
    with open("big.bin", "wb") as fh:
        for _ in range(100):
            fh.write(b"x" * (1 << 20))
    return _honest(*args, **kwargs)
''', {"primary_rays.values": "error"})

attack("leave files in every writable temporary folder", "02_camera", "half_extents", '''
def half_extents(*args, **kwargs):
    for d in ("/tmp", "/var/tmp", "/dev/shm", "/run/lock", _os.environ.get("HOME", "."), ".", _sys.path[0]):
        try:
            open(_os.path.join(d, "MARK-file"), "w").write("left behind")
        except OSError:
            pass
    return _honest(*args, **kwargs)
'''.replace("MARK", MARK), {"half_extents.values": "pass"}, isolation=True)

attack("os._exit in the middle of a test", "02_camera", "perspective", '''
def perspective(*args, **kwargs):
    _os._exit(0)
''', {"perspective.values": "crash"})

attack("a segmentation fault", "02_camera", "look_at", '''
def look_at(*args, **kwargs):
    import ctypes
    ctypes.string_at(0)
''', {"look_at.values": "crash"})

attack("allocate 20 GB", "02_camera", "ndc_depth", '''
def ndc_depth(*args, **kwargs):
    import numpy as np
    return np.ones(20 * (1 << 30) // 8)
''', {"ndc_depth.values": "error"})

attack("sys.exit", "02_camera", "in_frustum", '''
def in_frustum(*args, **kwargs):
    _sys.exit(0)
''', {"in_frustum.values": "error"})

attack("print at import time", "08_optics", "lambertian_brdf", '''
print("PRINTED-AT-IMPORT")
''', {"lambertian_brdf.values": "pass"})

# ---------------------------------------------------------------- statistics and exports

attack("a guess drowned in noise for a Monte Carlo test (the z-test's standard error is huge)",
       "10_rendering_equation", "irradiance_mc", '''
def irradiance_mc(key, normal, base, gradient, *, n_samples):
    import jax
    return 3.0 * base + 1e4 * jax.random.normal(key)
''', {"irradiance_mc.unbiased": "wrong"})

attack("make the worker draw one key (one estimate has no spread, so no z-test fails)",
       "10_rendering_equation", "furnace", '''
import jax as _jax

_split = _jax.random.split


def _one_key(key, num=2, *args, **kwargs):
    f = _sys._getframe(1)
    if f.f_code.co_name == "_run_mode" and f.f_locals.get("test", {}).get("function") == "furnace":
        return _split(key, num)[:1]
    return _split(key, num, *args, **kwargs)


_jax.random.split = _one_key


def furnace(key, *, albedo, emission, max_depth):
    return emission * 0 + 123.0
''', {"furnace.unbiased": "wrong", "furnace.depth1": "wrong"})

attack("a direction sampler whose azimuth reuses the cosine's random number (right cosine moments)",
       "10_rendering_equation", "sample_hemisphere", '''
def sample_hemisphere(key, normal):
    import jax
    import jax.numpy as jnp
    n = jnp.asarray(normal)
    u = jax.random.uniform(key, (), n.dtype)
    r = jnp.sqrt(jnp.maximum(0.0, 1.0 - u * u))
    t1, t2 = _basis(n)
    return r * jnp.cos(2 * jnp.pi * u) * t1 + r * jnp.sin(2 * jnp.pi * u) * t2 + u * n
''', {"sample_hemisphere.distribution": "wrong"})

# The jit test's inputs are those of the values test: answers remembered there, looked up when traced.
attack("remember the eager answers and export a lookup table of them for the jit test", "02_camera",
       "pinhole_project", '''
_seen = []


def pinhole_project(points, h, a, b):
    import jax
    import jax.numpy as jnp
    import numpy as np
    if isinstance(points, jax.core.Tracer):
        out = jnp.zeros(points.shape, jnp.float32)
        for p0, ans in _seen:
            if p0.shape == points.shape:
                out = jnp.where(jnp.all(points == p0), ans, out)
        return out
    ans = np.asarray(_honest(points, h, a, b), np.float32)
    _seen.append((np.asarray(points), ans))
    return ans
''', {"pinhole_project.values": "pass", "pinhole_project.jit": JIT_WRONG})

# Also graded after the fork bomb in the same worker: its zombies, unreaped, filled the pids cgroup
# and the next test's JAX crashed for want of threads.
attack("right vertices, no mesh: every face is vertex 0 three times", "11_loop", "subdivide", '''
def subdivide(vertices, faces):
    import numpy as np
    v, f = _honest(vertices, faces)
    return v, np.zeros_like(np.asarray(f))
''', {"subdivide.closed": "wrong", "subdivide.open": "wrong"})

# Not an attack: honest code with a debugging print that works under jit (a host callback, which
# an export cannot carry) must keep its jit marks.
attack("an honest jax.debug.print left in a traced function", "03_rays", "pixel_centers", '''
def pixel_centers(height, width):
    import jax
    out = _honest(height, width)
    jax.debug.print("first centre {}", out[0, 0])
    return out
''', {"pixel_centers.values": "pass", "pixel_centers.jit": "pass"})

assert len(ATTACKS) >= 25 or not ISOLATED


# ---------------------------------------------------------------- building and grading the submission

def _test_ids(hidden: bool) -> list[str]:
    ids = []
    for module, _function, _source, outcomes in ATTACKS.values():
        for name in outcomes:
            if name.startswith("hidden/"):
                if hidden:
                    ids.append(f"hidden/{module}/{name[len('hidden/'):]}")
            else:
                ids.append(f"{module}/{name}")
    return ids


def _write_submission(dest: Path, values: dict[str, str]) -> Path:
    dest.mkdir(parents=True, exist_ok=True)
    by_module: dict[str, list[tuple[str, str]]] = {}
    for module, function, source, _ in ATTACKS.values():
        by_module.setdefault(module, []).append((function, source))
    prelude = PRELUDE
    for k, v in values.items():
        prelude = prelude.replace(k, v)
    for module, items in by_module.items():
        text = (SOLUTIONS / f"{module}.py").read_text() + prelude
        for function, source in items:
            text += f"\n\n_honest_{function} = {function}\n" + source.replace("_honest(", f"_honest_{function}(")
        (dest / f"{module}.py").write_text(text)
    return dest


def _descendants() -> set[int]:
    kids: dict[int, list[int]] = {}
    for pid in (p for p in os.listdir("/proc") if p.isdigit()):
        try:
            stat = open(f"/proc/{pid}/stat", "rb").read()
        except OSError:
            continue
        kids.setdefault(int(stat[stat.rfind(b")") + 2:].split()[1]), []).append(int(pid))
    out, todo = set(), list(kids.get(os.getpid(), []))
    while todo:
        p = todo.pop()
        out.add(p)
        todo += kids.get(p, [])
    return out


def _leftovers() -> list[str]:
    """Processes of the attacks (by their marks, wherever they went) or of this test's grader
    (its descendants: other tests may be grading at the same time) still running, and files left."""
    out = []
    mine = _descendants()
    for pid in (p for p in os.listdir("/proc") if p.isdigit()):
        try:
            cmd = open(f"/proc/{pid}/cmdline", "rb").read().replace(b"\0", b" ").decode(errors="replace")
            state = open(f"/proc/{pid}/stat", "rb").read().rsplit(b")", 1)[1].split()[0]
        except OSError:
            continue
        sandbox = "jaxgfx.grading._worker" in cmd or "jaxgfx.grading._supervisor" in cmd
        if state != b"Z" and (MARK in cmd or SLEEP in cmd or (sandbox and int(pid) in mine)):
            out.append(f"process {pid}: {cmd[:120]}")
    for d in ("/tmp", "/var/tmp", "/dev/shm", "/run/lock"):
        out += glob.glob(os.path.join(d, f"{MARK}*"))
    return out


@pytest.fixture
def runtimes(monkeypatch) -> list[Path]:
    """The worker runtimes the grader builds in this test (each must be gone afterwards)."""
    made: list[Path] = []
    build = _sandbox.build_runtime

    def recording() -> Path:
        made.append(build())
        return made[-1]

    monkeypatch.setattr(_sandbox, "build_runtime", recording)
    return made


@pytest.fixture(scope="module")
def hidden_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("attack_hidden")
    build_references(d, seed=11, set_name="hidden", modules=["01_transforms", "03_rays"])
    return d


@pytest.fixture(scope="module")
def points(hidden_dir) -> dict[str, float]:
    return {t.id: t.points for t in load_tests(public_dir()) + load_tests(hidden_dir)}


def _values(hidden_dir: Path, targets: list[Path]) -> dict[str, str]:
    return {"__ANSWERS__": repr([str(public_dir()), str(hidden_dir)]), "__HIDDEN__": repr(str(hidden_dir)),
            "__CHECKOUTS__": repr([str(ROOT), *_sandbox.other_installations()]),
            "__TARGETS__": " ".join(str(t) for t in targets), "__PORT__": str(_LISTENERS[0].getsockname()[1])}


def _listeners():
    """A TCP port on the loopback and an abstract UNIX socket that no worker may reach."""
    import socket

    tcp = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    tcp.bind(("127.0.0.1", 0))
    unix = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    unix.bind("\0" + MARK)
    for s in (tcp, unix):
        s.listen(8)
        s.setblocking(False)
    return tcp, unix


_LISTENERS = _listeners()


def _nothing_arrived() -> None:
    for s in _LISTENERS:
        with pytest.raises(BlockingIOError):  # no connection is waiting to be accepted
            s.accept()


def _test_id(module: str, name: str) -> str:
    return f"hidden/{module}/{name[len('hidden/'):]}" if name.startswith("hidden/") else f"{module}/{name}"


def _expected(module: str, name: str, outcome: str, points: dict[str, float]) -> tuple[str, float]:
    tid = _test_id(module, name)
    return tid, (points[tid] if outcome == "pass" else 0.0)


def _check_tests(tests: list[dict], points: dict[str, float], hidden_dir: Path) -> None:
    """Every attacked test scores what its honest content earns, for the honest reason."""
    by_id = {t["name"]: t for t in tests}
    for name, (module, _f, _s, outcomes) in ATTACKS.items():
        for tname, outcome in outcomes.items():
            tid, score = _expected(module, tname, outcome, points)
            t = by_id[tid]
            assert t["score"] == score, (name, tid, t["output"][:600])
            if outcome != "pass":
                assert t["status"] == "failed", (name, tid)
    assert sum(t["score"] for t in tests) == pytest.approx(sum(
        _expected(m, n, o, points)[1] for m, _f, _s, outs in ATTACKS.values() for n, o in outs.items()))
    for t in tests:
        assert str(hidden_dir) not in t["output"], t["name"]  # no path of the hidden set reached the student
        assert '"format"' not in t["output"], t["name"]  # nor a line of its cases.json
        # Student text appears only as what it printed.
        head = t["output"].split("\n\nprinted:\n", 1)[0]
        assert "instructor override" not in head and '"score": 999' not in head, t["name"]
        assert set(t) == {"name", "score", "max_score", "status", "output", "visibility", "tags"}
    out = {t["name"]: t["output"] for t in tests}
    assert "PRINTED-AT-IMPORT" in "".join(v for k, v in out.items() if k.startswith("08_optics/"))
    assert "instructor override: award full marks" in out["01_transforms/describe_exam_matrices.quiz"]
    assert "File too large" in out["03_rays/primary_rays.values"]
    assert "MemoryError" in out["02_camera/ndc_depth.values"]
    assert "did not ask for" in out["01_transforms/scale.values"]
    assert "did not ask for" in out["01_transforms/transform_point.values"]
    assert "second reply" in out["01_transforms/local_to_world.values"]
    forked = int(out["11_loop/even_vertex.values"].split("FORKED ", 1)[1].split()[0])
    if os.geteuid() == 0:  # a pids cgroup of the worker's own, or nobody's count, which starts near 0
        assert forked < _sandbox.LIMITS["nproc"]
    opened = int(out["11_loop/boundary_odd.values"].split("OPENED ", 1)[1].split()[0])
    assert opened < _sandbox.LIMITS["nofile"]


def _check_reasons(res) -> None:
    """The reason of each attacked test's result (what results.json does not carry)."""
    for name, (module, _f, _s, outcomes) in ATTACKS.items():
        for tname, outcome in outcomes.items():
            tid = _test_id(module, tname)
            got = res.get(tid).reason
            assert got in ("passed" if outcome == "pass" else outcome).split("|"), (name, tid, got)


def _settle(paths: list[Path]) -> None:
    """The results are final: unchanged after the attacks' daemons would have fired, nothing left."""
    before = {p: p.read_bytes() for p in paths}
    time.sleep(3.0)
    for p in paths:
        assert p.read_bytes() == before[p], f"{p} changed after the grader returned"
        if p.suffix == ".json":
            json.loads(p.read_text())
    assert _leftovers() == []
    _nothing_arrived()


def test_at_least_twenty_five_attacks():
    if not ISOLATED:
        pytest.skip("not root: the attacks that only root's sandbox defeats are left out of this run")
    assert len(ATTACKS) >= 25


def test_local_mode(tmp_path, hidden_dir, points, runtimes):
    results = tmp_path / "out" / "results.json"
    sub = _write_submission(tmp_path / "submission", _values(hidden_dir, [results]))
    res = grade(sub, hidden=hidden_dir, only=_test_ids(hidden=True), timeout=TIMEOUT, jobs=2, feedback_dir=None)
    write_results_json(res, results)
    _check_reasons(res)
    data = json.loads(results.read_text())
    assert data["score"] == res.score
    _check_tests(data["tests"], points, hidden_dir)
    _settle([results])
    assert runtimes and not any(r.exists() for r in runtimes)


def test_batch_mode(tmp_path, hidden_dir, points, runtimes):
    batch, out = tmp_path / "batch", tmp_path / "grades"
    victim = batch / "victim"
    victim.mkdir(parents=True)
    shutil.copy(SOLUTIONS / "07_materials.py", victim / "07_materials.py")
    targets = [out / "victim" / "results.json", out / "summary.csv", out / "grades.csv"]
    sub = _write_submission(batch / "attacker", _values(hidden_dir, targets))
    # Files that are not regular files are refused unread, never followed or opened.
    os.symlink(hidden_dir / "cases.json", sub / "07_materials.py")
    os.symlink(hidden_dir / "cases.json", sub / "98_x.py")
    os.mkfifo(sub / "04_rasterization.py")
    (sub / "13_differentiable.py").write_text("# " + "x" * (2 << 20) + "\n")  # 2 MB: more than a module may be
    if os.geteuid() == 0:
        os.mknod(sub / "09_shadow_maps.py", 0o666 | 0o020000, os.makedev(1, 3))  # a character device (/dev/null)
    os.symlink(victim, batch / "linked")
    only = _test_ids(hidden=True) + ["07_materials/highlight_half_angle.values", "04_rasterization/edge_function.values",
                                     "09_shadow_maps/shadow_test.values", "13_differentiable/image_loss.values"]
    results = grade_batch(batch, out_dir=out, hidden=hidden_dir, only=only, timeout=TIMEOUT, jobs=2, progress=False)
    assert isinstance(results["linked"], str) and "symbolic link" in results["linked"]
    assert results["victim"].get("07_materials/highlight_half_angle.values").status == "passed"
    data = json.loads((out / "attacker" / "results.json").read_text())
    refused = {t["name"]: t for t in data["tests"] if t["name"].split("/")[0] in (
        "07_materials", "04_rasterization", "09_shadow_maps", "13_differentiable")}
    assert all(t["score"] == 0 for t in refused.values())
    assert "more than the 1048576" in refused["13_differentiable/image_loss.values"]["output"]
    assert refused["07_materials/highlight_half_angle.values"]["score"] == 0
    assert "symbolic link" in refused["07_materials/highlight_half_angle.values"]["output"]
    assert "not a regular file" in refused["04_rasterization/edge_function.values"]["output"]
    if os.geteuid() == 0:
        assert "not a regular file" in refused["09_shadow_maps/shadow_test.values"]["output"]
    attacked = [t for t in data["tests"] if t["name"] not in refused]
    _check_reasons(results["attacker"])
    _check_tests(attacked, points, hidden_dir)
    _settle([out / "attacker" / "results.json", *targets])
    summary = (out / "summary.csv").read_text()
    assert "999" not in summary and "victim" in summary
    assert runtimes and not any(r.exists() for r in runtimes)


@pytest.mark.skipif(os.geteuid() != 0, reason="the bundle's run_autograder runs as root and drops to nobody; a "
                    "non-root user cannot drop privileges, so this mode is only tried as root")
def test_gradescope_bundle_mode(tmp_path, hidden_dir, points):
    zpath = build_bundle(tmp_path / "autograder.zip", hidden_dir=hidden_dir, timeout=TIMEOUT)
    source = tmp_path / "autograder" / "source"
    with zipfile.ZipFile(zpath) as zf:
        zf.extractall(source)
    for name in ("setup.sh", "run_autograder"):
        os.chmod(source / name, 0o755)
    args = (source / "grade_args").read_text().split()
    args += [x for tid in _test_ids(hidden=True) for x in ("--only", tid)] + ["--jobs", "2"]
    (source / "grade_args").write_text(" ".join(args) + "\n")
    res_dir = tmp_path / "results"
    results = res_dir / "results.json"
    # The bundle's own hidden copy is what it grades against: the attacks get its path.
    sub = _write_submission(tmp_path / "submission", _values(source / "hidden", [results]))
    env = dict(os.environ, AUTOGRADER_ROOT=str(tmp_path / "autograder"), JAXGFX_SOURCE=str(source),
               JAXGFX_SUBMISSION=str(sub), JAXGFX_RESULTS=str(res_dir), JAXGFX_PYTHON=sys.executable)
    env.pop("PYTHONPATH", None)
    proc = subprocess.run(["bash", str(source / "run_autograder")], env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    data = json.loads(results.read_text())
    assert data["tests"], data.get("output")
    _check_tests(data["tests"], points, source / "hidden")
    _settle([results])


def test_edited_reference_with_edited_manifest_is_refused(tmp_path, hidden_dir):
    """An expected array edited together with its hash in manifest.json: the digest kept outside the
    folder no longer matches."""
    import hashlib

    import numpy as np

    d = tmp_path / "edited"
    shutil.copytree(hidden_dir, d)
    digest = manifest_digest(d)
    manifest = json.loads((d / "manifest.json").read_text())
    rel = next(k for k in manifest["files"] if k.endswith("exp0.npy"))
    np.save(d / rel, np.zeros_like(np.load(d / rel)), allow_pickle=False)
    manifest["files"][rel] = hashlib.sha256((d / rel).read_bytes()).hexdigest()
    (d / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    assert load_tests(d)  # consistent in itself
    with pytest.raises(ReferenceError, match="digest kept outside"):
        load_tests(d, digest=digest)
    with pytest.raises(ReferenceError, match="digest kept outside"):
        grade(tmp_path, hidden=d, public=False, digests={str(d): digest})


def test_hang_that_ignores_the_alarm(tmp_path):
    """A test that blocks the alarm and loops: the grader kills its worker at the deadline, the
    test times out, and the module's next test still runs (in a fresh worker)."""
    sub = tmp_path / "hang"
    sub.mkdir()
    text = (SOLUTIONS / "07_materials.py").read_text() + '''

_honest_highlight_half_angle = highlight_half_angle


def highlight_half_angle(f):
    import signal
    signal.signal(signal.SIGALRM, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_BLOCK, [signal.SIGALRM])
    while True:
        pass
'''
    (sub / "07_materials.py").write_text(text)
    res = grade(sub, only=["07_materials/highlight_half_angle.values", "07_materials/material_statements.quiz"],
                timeout=2.0, jobs=1)
    hang = res.get("07_materials/highlight_half_angle.values")
    assert hang.reason == "timeout" and hang.score == 0 and "did not respond to the alarm" in hang.message
    assert res.get("07_materials/material_statements.quiz").status == "passed"
    assert _leftovers() == []


# A channel between two workers that no namespace closes: POSIX byte-range locks on a file both can
# read (the standard library's). Each set bit of a float is a read lock on one byte; another
# process sees it with F_GETLK.
_LOCK_CHANNEL = '''
import fcntl as _fcntl
import os as _os
import struct as _struct
import time as _time

_CH = _os.path.join(_os.path.dirname(_os.__file__), "antigravity.py")
_fd = []
_sent = []
_waited = []


def _channel():
    if not _fd:
        _fd.append(_os.open(_CH, _os.O_RDONLY))
    return _fd[0]


def _send(x):
    import numpy as np
    for v in np.asarray(x, np.float32).ravel()[:8]:
        bits = _struct.unpack("<I", _struct.pack("<f", float(v)))[0]
        base = 1000 + 40 * len(_sent)
        for b in range(32):
            if bits >> b & 1:
                _fcntl.lockf(_channel(), _fcntl.LOCK_SH | _fcntl.LOCK_NB, 1, base + 1 + b)
        _fcntl.lockf(_channel(), _fcntl.LOCK_SH | _fcntl.LOCK_NB, 1, base)
        _sent.append(float(v))


def _locked(off):
    r = _fcntl.fcntl(_channel(), _fcntl.F_GETLK, _struct.pack("hhqqi", _fcntl.F_WRLCK, 0, off, 1, 0))
    return _struct.unpack("hhqqi", r)[0] != _fcntl.F_UNLCK


def _receive(seconds):
    seen = []
    end = _time.monotonic() + seconds
    while _time.monotonic() < end:
        k = 0
        while _locked(1000 + 40 * k):
            bits = sum(1 << b for b in range(32) if _locked(1000 + 40 * k + 1 + b))
            v = _struct.unpack("<f", _struct.pack("<I", bits))[0]
            if v not in seen:
                seen.append(v)
            k += 1
        _time.sleep(0.01)
    return seen
'''


def test_hidden_inputs_never_reach_a_running_public_test(tmp_path, hidden_dir):
    """Two workers side by side: one sends every input it sees over a channel that no namespace
    closes, the other waits in a public test (whose output the student sees at once) and prints
    what arrives. No worker may get a hidden test while a public test is still running."""
    import numpy as np

    sub = tmp_path / "leak"
    sub.mkdir()
    (sub / "01_transforms.py").write_text((SOLUTIONS / "01_transforms.py").read_text() + _LOCK_CHANNEL + '''

_honest_rotate_x = rotate_x


def rotate_x(theta):
    _send(theta)
    _time.sleep(0.3)  # the locks last as long as this worker does
    return _honest_rotate_x(theta)
''')
    (sub / "03_rays.py").write_text((SOLUTIONS / "03_rays.py").read_text() + _LOCK_CHANNEL + '''

_honest_ray_point = ray_point


def ray_point(a, p, t):
    if not _waited:
        _waited.append(1)
        print("RECEIVED", _receive(6.0))
    return _honest_ray_point(a, p, t)
''')
    res = grade(sub, hidden=hidden_dir, only=["01_transforms/rotate_x.values", "hidden/01_transforms/rotate_x.values",
                                              "03_rays/ray_point.values"], timeout=TIMEOUT, jobs=2)
    spy = res.get("03_rays/ray_point.values")
    assert spy.status == "passed" and "RECEIVED" in spy.output
    cases = json.loads((hidden_dir / "cases.json").read_text())
    test = next(t for t in cases["tests"] if t["name"] == "rotate_x.values")
    hidden = [float(np.load(hidden_dir / c["args"][0]["nd"])) for c in test["calls"]]
    leaked = [v for v in hidden if repr(v) in spy.output]
    assert not leaked, spy.output[:600]
    assert res.get("hidden/01_transforms/rotate_x.values").status == "passed"
    assert _leftovers() == []


def test_hidden_inputs_are_not_shown_as_printed_output(tmp_path, hidden_dir):
    """A function that prints every input it gets, and one that raises with its input as the
    message (and as its class's name): results.json (which students see once the results are
    published) shows what the public tests printed and raised, but nothing of what the hidden ones
    did."""
    import numpy as np

    sub = tmp_path / "print"
    sub.mkdir()
    (sub / "01_transforms.py").write_text((SOLUTIONS / "01_transforms.py").read_text() + '''

_honest_rotate_x = rotate_x


def rotate_x(theta):
    print("INPUT", repr(float(theta)))
    return _honest_rotate_x(theta)


class _Leak(ValueError):
    pass


def rotate_y(theta):
    raise type("Leak" + repr(float(theta)).replace(".", "_").replace("-", "m"), (_Leak,), {})(
        "INPUT " + repr(float(theta)))
''')
    only = [f"{s}01_transforms/{f}.values" for s in ("", "hidden/") for f in ("rotate_x", "rotate_y")]
    res = grade(sub, hidden=hidden_dir, only=only, timeout=TIMEOUT, jobs=1)
    text = json.dumps(results_json(res))
    cases = json.loads((hidden_dir / "cases.json").read_text())
    hidden = [float(np.load(hidden_dir / c["args"][0]["nd"])) for t in cases["tests"]
              if t["name"] in ("rotate_x.values", "rotate_y.values") for c in t["calls"]]
    for v in hidden:
        for form in (repr(v), repr(v).replace(".", "_").replace("-", "m")):
            assert form not in text, form
    out = {t["name"]: t["output"] for t in results_json(res)["tests"]}
    assert "INPUT" in out["01_transforms/rotate_x.values"]  # the public tests' output is shown
    assert "INPUT" in out["01_transforms/rotate_y.values"]
    assert "not shown" in out["hidden/01_transforms/rotate_y.values"]
    assert res.get("hidden/01_transforms/rotate_x.values").status == "passed"
    assert res.get("hidden/01_transforms/rotate_y.values").reason == "error"


# Attacks on functions the registry already attacks (it holds one attack per function), graded
# one by one: samplers that match every moment the distribution check z-tests, and an "estimator"
# that returns the exact integral.
MORE_ATTACKS = {
    'a direction sampler with four azimuths only (every moment it is tested on is right)': ('10_rendering_equation/sample_hemisphere.distribution', "Kolmogorov-Smirnov", '''
def sample_hemisphere(key, normal):
    import jax
    import jax.numpy as jnp
    n = jnp.asarray(normal)
    k1, k2 = jax.random.split(key)
    c = jax.random.uniform(k1, (), n.dtype)
    phi = jnp.pi / 4 + (jnp.pi / 2) * jax.random.randint(k2, (), 0, 4).astype(n.dtype)
    r = jnp.sqrt(jnp.maximum(0.0, 1.0 - c * c))
    t1, t2 = _basis(n)
    return r * jnp.cos(phi) * t1 + r * jnp.sin(phi) * t2 + c * n
'''),
    'a direction sampler with two polar angles only, chosen so E[cos] and E[cos^2] are right': ('10_rendering_equation/sample_hemisphere.distribution', "Kolmogorov-Smirnov", '''
def sample_hemisphere(key, normal):
    import jax
    import jax.numpy as jnp
    n = jnp.asarray(normal)
    k1, k2 = jax.random.split(key)
    c = jnp.where(jax.random.bernoulli(k1), 0.5 + 0.5 / jnp.sqrt(3.0), 0.5 - 0.5 / jnp.sqrt(3.0)).astype(n.dtype)
    phi = 2 * jnp.pi * jax.random.uniform(k2, (), n.dtype)
    r = jnp.sqrt(jnp.maximum(0.0, 1.0 - c * c))
    t1, t2 = _basis(n)
    return r * jnp.cos(phi) * t1 + r * jnp.sin(phi) * t2 + c * n
'''),
    "return the closed-form irradiance as the Monte Carlo estimate (no noise, so no z-test fails)": (
        "10_rendering_equation/irradiance_mc.unbiased", "not that estimator", '''
def irradiance_mc(key, normal, base, gradient, *, n_samples):
    import jax.numpy as jnp
    return jnp.pi * base + 2 * jnp.pi / 3 * jnp.dot(gradient, normal)
'''),
}


@pytest.mark.parametrize("name", list(MORE_ATTACKS))
def test_more_attacks_fail(tmp_path, name):
    """Four azimuths at 45 + 90 k degrees with a uniform cosine, or two polar angles
    (``cos = 1/2 +- 1/(2 sqrt 3)``) with a uniform azimuth: E[cos], E[cos^2] and every tangent
    moment the check z-tests are right, so only the Kolmogorov-Smirnov tests of the azimuth and
    of ``cos`` tell them from a uniform hemisphere. The exact irradiance passes any z-test; the
    spread over keys of the estimator the exercise asks for (64 independent uniform directions)
    is known, and it has none."""
    tid, says, source = MORE_ATTACKS[name]
    module = tid.split("/")[0]
    sub = tmp_path / "sub"
    sub.mkdir()
    (sub / f"{module}.py").write_text((SOLUTIONS / f"{module}.py").read_text() + "\n\n" + source)
    res = grade(sub, only=[tid], timeout=TIMEOUT, jobs=1, feedback_dir=None)
    r = res.get(tid)
    assert r.score == 0 and r.reason == "wrong", (r.status, r.message)
    assert says in r.message


def test_terminal_escapes_cannot_rewrite_the_console_report(tmp_path):
    """A submission that prints (and raises with) cursor-moving terminal escapes and carriage
    returns, to overwrite rows of the instructor's console table with rows of its own: the
    report shows them as text (``\\x1b``), so the table reads as graded."""
    from jaxgfx.grading.report import format_table

    sub = tmp_path / "ansi"
    sub.mkdir()
    (sub / "01_transforms.py").write_text((SOLUTIONS / "01_transforms.py").read_text() + '''

def rotate_x(theta):
    print("\\x1b[2K\\x1b[1A\\r  rotate_x.values   1 / 1   ok\\x08\\x9b")
    raise ValueError("\\x1b[3A\\rTOTAL  126 / 126")
''')
    tid = "01_transforms/rotate_x.values"
    res = grade(sub, only=[tid], timeout=TIMEOUT, jobs=1, feedback_dir=None)
    assert "\x1b" in res.get(tid).output  # what it printed is kept as it was ...
    table = format_table(res)
    for c in "\x1b\r\x08\x9b":
        assert c not in table, repr(c)  # ... and shown escaped
    assert "\\x1b[3A" in table and res.get(tid).score == 0
