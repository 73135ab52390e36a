"""Where and as whom the grading workers run: the worker runtime, the isolation plan, and a handle
on one supervised worker process (grader side).

The *worker runtime* is a private folder holding a package ``jaxgfx`` with nothing but
``grading/_worker.py``, ``_wire.py`` and ``_supervisor.py``. Workers are fresh interpreters
(``python -I -S``) whose path is that folder plus the folders of jax and numpy, so the library,
the suite builders, ``grading._refs`` and the references are not importable in them. What the
plan adds, as far as the machine allows (:func:`plan`):

- as root with mount and PID namespaces (:func:`namespaces_available`): the real package, the
  source checkout around it, the reference folders, the hidden set, the submission's own folder
  and the results folder are covered by empty file systems in the worker's mount namespace,
  ``/proc`` shows the worker's PID namespace only, ``/tmp``, ``/var/tmp``, ``/dev/shm`` and the
  other world-writable folders are private and empty (nothing written there outlives the worker);
- as root with ``drop_user``: the worker runs as that user (``nobody``), so it cannot undo those
  mounts, signal the grader, or read root-only files; where the Python installation sits under a
  folder that user cannot enter (``/root``), the namespace re-exposes just the installation;
- otherwise (not root): the worker runs as the grader's user, with the runtime and the
  containment of :mod:`~jaxgfx.grading._supervisor`; files on disk stay readable by path, which
  the report's notes say.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import re
import select
import shutil
import subprocess
import sys
import tempfile
import time
from multiprocessing.connection import Connection
from pathlib import Path

__all__ = ["Isolation", "plan", "build_runtime", "namespaces_available", "Supervised", "ProtocolError", "Adopter"]

_RUNTIME_FILES = ("_worker.py", "_wire.py", "_supervisor.py")

# Per-worker limits. JAX's CPU client runs a thread pool per core, and threads count as tasks:
# 512 leaves room for its pools while stopping a fork bomb. As root the supervisor counts them in
# a pids cgroup of the worker's own; otherwise RLIMIT_NPROC counts them per user. Files: outputs are returned through the pipe, so a
# worker has no business writing more than a few MB. Descriptors: the runtime needs a few dozen.
# A worker running as the grader's own user (no root) shares that user's count, which a desktop
# login may have filled past 512 already: there the allowance is added to what the user runs.
LIMITS = {"nproc": 512, "fsize": 64 * 1024 * 1024, "nofile": 256}


def tasks_of(uid: int) -> int:
    """Processes and threads the user ``uid`` runs now (what RLIMIT_NPROC counts; Linux)."""
    n = 0
    try:
        names = [p for p in os.listdir("/proc") if p.isdigit()]
    except OSError:
        return 0
    for p in names:
        try:
            with open(f"/proc/{p}/status") as fh:
                fields = dict(line.split(":", 1) for line in fh if ":" in line)
        except OSError:
            continue
        if int(fields.get("Uid", "-1").split()[0]) == uid:
            n += int(fields.get("Threads", "1").split()[0])
    return n


class ProtocolError(RuntimeError):
    """A worker or supervisor said something it should not have."""


def _package_dir() -> Path:
    import jaxgfx

    return Path(jaxgfx.__file__).resolve().parent


def site_dirs() -> list[str]:
    """Folders that hold jax, jaxlib, numpy and their dependencies (not the jaxgfx package)."""
    import jax
    import numpy as np

    out = []
    for mod_file in (jax.__file__, np.__file__):
        d = str(Path(mod_file).resolve().parent.parent)
        if d not in out:
            out.append(d)
    return out


# World-writable folders: each worker gets empty private ones (in its mount namespace), so that
# nothing it writes there outlives it or reaches another worker.
PRIVATE_DIRS = ("/tmp", "/var/tmp", "/dev/shm", "/run/lock", "/var/lock")


def _runtime_parent() -> str:
    # Not under a folder the worker gets a private copy of. As root, /run (root-only, writable):
    # the dropped user can read the runtime there but not add to it.
    if os.geteuid() == 0 and os.path.isdir("/run") and os.access("/run", os.W_OK):
        return "/run"
    for cand in ("/var/tmp", tempfile.gettempdir()):
        if os.path.isdir(cand) and os.access(cand, os.W_OK):
            return cand
    return tempfile.gettempdir()


def build_runtime() -> Path:
    """A fresh worker runtime folder (world-readable, so a dropped user can import it)."""
    root = Path(tempfile.mkdtemp(prefix="jaxgfx-rt-", dir=_runtime_parent()))
    os.chmod(root, 0o755)
    pkg = root / "jaxgfx" / "grading"
    pkg.mkdir(parents=True)
    for d in (root / "jaxgfx", pkg):
        os.chmod(d, 0o755)
    (root / "jaxgfx" / "__init__.py").write_text('"""The grading worker runtime (no library)."""\n')
    (pkg / "__init__.py").write_text("")
    src = Path(__file__).resolve().parent
    for name in _RUNTIME_FILES:
        shutil.copyfile(src / name, pkg / name)
    for p in (root / "jaxgfx" / "__init__.py", pkg / "__init__.py", *(pkg / n for n in _RUNTIME_FILES)):
        os.chmod(p, 0o644)
    sub = root / "submission"
    sub.mkdir()
    os.chmod(sub, 0o755)
    return root


def other_installations() -> list[str]:
    """Source folders of jaxgfx that an installation points at (an editable install's finder
    mapping, a ``direct_url.json``): they hold the library and the references too."""
    import glob
    import json as _json
    from importlib import metadata
    from urllib.parse import unquote, urlparse

    out: list[str] = []
    for site in site_dirs():
        for finder in glob.glob(os.path.join(site, "__editable__*jaxgfx*finder.py")):
            try:
                text = Path(finder).read_text()
            except OSError:
                continue
            m = re.search(r"MAPPING\s*(?::[^=]*)?=\s*(\{.*?\})", text, re.S)
            if m:
                for single, double in re.findall(r"'([^']+)'|\"([^\"]+)\"", m.group(1)):
                    if (single or double).startswith("/"):
                        out.append(single or double)
        if os.path.isdir(os.path.join(site, "jaxgfx")):
            out.append(os.path.join(site, "jaxgfx"))
    try:
        url = _json.loads(metadata.distribution("jaxgfx").read_text("direct_url.json") or "{}").get("url", "")
        if url.startswith("file:"):
            out.append(unquote(urlparse(url).path))
    except (metadata.PackageNotFoundError, ValueError, OSError):
        pass
    # A source checkout's whole folder (solutions/ sits beside the package).
    for p in list(out):
        if os.path.basename(p.rstrip("/")) == "jaxgfx" and os.path.exists(os.path.join(os.path.dirname(p), "pyproject.toml")):
            out.append(os.path.dirname(p.rstrip("/")))
    return list(dict.fromkeys(os.path.realpath(p) for p in out if os.path.exists(p)))


def _probe(question: dict) -> bool:
    """Ask :func:`jaxgfx.grading._supervisor.probe` in a fresh interpreter (never a fork of the
    grader, whose JAX threads make forking unsafe); whether the answer is yes."""
    path = Path(__file__).resolve().parent / "_supervisor.py"
    try:
        proc = subprocess.run([sys.executable, "-I", "-S", str(path)], input=json.dumps({"probe": question}) + "\n",
                              text=True, capture_output=True, timeout=60, env={"PATH": "/usr/bin:/bin"})
    except (OSError, subprocess.TimeoutExpired):
        return False
    return proc.returncode == 0


@functools.lru_cache(maxsize=1)
def namespaces_available() -> bool:
    """Whether this process may create mount and PID namespaces (root with CAP_SYS_ADMIN)."""
    if sys.platform != "linux" or os.geteuid() != 0:
        return False
    return _probe({"what": "namespaces"})


@dataclasses.dataclass
class Isolation:
    uid: int | None
    gid: int | None
    namespaces: bool
    hide: list[str]
    expose: list[str]
    notes: list[str]
    limits: dict = dataclasses.field(default_factory=lambda: dict(LIMITS))


def _readable_by(uid: int, gid: int, paths: list[str], expose: list[str] | None) -> bool:
    """Whether ``uid`` can read ``paths`` (inside a namespace that re-exposes ``expose``)."""
    return _probe({"what": "readable", "uid": uid, "gid": gid, "paths": paths, "expose": expose})


def plan(runtime: Path, *, drop_user: str | None, hide: list[str]) -> Isolation:
    """How the workers of this grade run (see the module docstring)."""
    notes: list[str] = []
    ns = namespaces_available()
    pkg = _package_dir()
    covered = [str(pkg)]
    if (pkg.parent / "pyproject.toml").exists():  # a source checkout: solutions/ sits beside it
        covered.append(str(pkg.parent))
    covered += other_installations()
    covered += [str(Path(h).resolve()) for h in hide if h]
    expose = list(dict.fromkeys([sys.base_prefix, sys.prefix, *site_dirs()]))
    # Never cover what the worker needs: the runtime, the Python installation, and their ancestors.
    needed = [str(runtime.resolve()), *expose, sys.executable]
    covered = [c for c in dict.fromkeys(covered)
               if c != "/" and not any(n == c or n.startswith(c.rstrip("/") + "/") for n in needed)]
    uid = gid = None
    if drop_user and os.geteuid() == 0:
        import pwd

        try:
            pw = pwd.getpwnam(drop_user)
        except KeyError:
            notes.append(f"no user {drop_user!r}: workers ran with the grader's privileges")
            pw = None
        if pw is not None:
            import jax

            need = [sys.executable, jax.__file__, str(runtime / "jaxgfx" / "grading" / "_worker.py")]
            if _readable_by(pw.pw_uid, pw.pw_gid, need, expose if ns else None):
                uid, gid = pw.pw_uid, pw.pw_gid
            else:
                notes.append(f"the Python installation is not readable by {drop_user!r}: workers ran with the "
                             "grader's privileges")
    elif drop_user:
        notes.append(f"--drop-user {drop_user} needs root: workers ran as the grader's user")
    if not ns and (drop_user or hide):
        notes.append("no mount namespaces here: files the workers' user can read stay readable by path")
    limits = dict(LIMITS)
    if uid is None or uid == os.getuid():
        limits["nproc"] += tasks_of(os.getuid())
    return Isolation(uid=uid, gid=gid, namespaces=ns, hide=covered if ns else [], expose=expose if ns else [],
                     notes=notes, limits=limits)


class Adopter:
    """The grader as a child subreaper for the length of a grade (Linux).

    A supervisor adopts every orphan of its worker, but a worker that runs as the grader's own
    user (no root, so no PID namespace and no other user) can kill its supervisor first; its
    orphans then re-parent to the grader, which :meth:`finish` kills with everything below
    them. Processes that were the grader's children before the grade began are left alone."""

    def __init__(self):
        from . import _supervisor as S

        self.before = set(self._children())
        flag = S.ctypes.c_int(0)
        self.was = S._libc.prctl(37, S.ctypes.byref(flag), 0, 0, 0) == 0 and bool(flag.value)  # GET
        self.active = sys.platform == "linux" and S._prctl(S.PR_SET_CHILD_SUBREAPER, 1)

    @staticmethod
    def _children() -> list[int]:
        from . import _supervisor as S

        return S._children_map().get(os.getpid(), []) if sys.platform == "linux" else []

    def finish(self, keep: set[int] = frozenset()) -> int:
        """Kill the adopted orphans and their descendants; how many processes were killed."""
        from . import _supervisor as S

        killed = 0
        if not self.active:
            return 0
        for _ in range(50):
            adopted = [p for p in self._children() if p not in self.before and p not in keep]
            if not adopted:
                break
            for p in adopted:
                for q in [*S._tree(p), p]:
                    try:
                        os.kill(q, 9)
                        killed += 1
                    except OSError:
                        pass
            for p in adopted:
                try:
                    os.waitpid(p, 0)
                except OSError:
                    pass
        if not self.was:
            S._prctl(S.PR_SET_CHILD_SUBREAPER, 0)
        return killed


class Supervised:
    """One worker under its supervisor; requests go to the worker, sweeps to the supervisor."""

    def __init__(self, runtime: Path, iso: Isolation, *, fast_compile: bool = True):
        r_req, w_req = os.pipe()
        r_rep, w_rep = os.pipe()
        env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "LANG": "C.UTF-8"}
        boot = ("import sys; sys.path[:0] = [sys.argv[1]]\n"
                "from jaxgfx.grading._supervisor import main; main()")
        self.sup = subprocess.Popen([sys.executable, "-I", "-S", "-c", boot, str(runtime)], stdin=subprocess.PIPE,
                                    stdout=subprocess.PIPE, pass_fds=(r_req, w_rep), env=env, close_fds=True)
        os.close(r_req)
        os.close(w_rep)
        xla = os.environ.get("XLA_FLAGS", "")
        if fast_compile:
            # Test inputs are tiny: compile time dominates, so skip LLVM's expensive optimisations,
            # and use XLA's elemental CPU emitters, which compile in about half the time
            # (docs/benchmarks.md, "Grader": a full grade of the solutions takes 0.71x the CPU).
            xla += " --xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
            if "xla_cpu_use_fusion_emitters" not in xla:
                xla += " --xla_cpu_use_fusion_emitters=false"
        self.tmp = tempfile.mkdtemp(prefix="jaxgfx-worker-")  # the worker's, where it has no private /tmp
        cfg = {"fds": [r_req, w_rep], "tmp": self.tmp, "uid": iso.uid, "gid": iso.gid, "namespaces": iso.namespaces,
               "hide": iso.hide, "expose": iso.expose, "runtime": str(runtime), "site": site_dirs(),
               "python": sys.executable, "limits": iso.limits,
               "private": [d for d in PRIVATE_DIRS if not str(runtime.resolve()).startswith(d + "/")],
               "env": {"XLA_FLAGS": xla.strip(), "JAX_PLATFORMS": "cpu", "TF_CPP_MIN_LOG_LEVEL": "2"}}
        self.sup.stdin.write((json.dumps(cfg) + "\n").encode())
        self.sup.stdin.flush()
        self.req = Connection(w_req, readable=False)
        self.rep = Connection(r_rep, writable=False)
        self._buf = b""
        self.exit_status: int | None = None
        self.ended = False
        ready = self.line(30.0)
        if ready is None or "ready" not in ready:
            self.end()
            raise ProtocolError(f"the worker's supervisor did not start ({ready})")
        self.namespaces = bool(ready.get("namespaces"))

    # ---------------------------------------------------------------- supervisor channel

    def fileno(self) -> int:
        return self.sup.stdout.fileno()

    def line(self, timeout: float) -> dict | None:
        """The supervisor's next status line (None on timeout or when it is gone)."""
        deadline = time.monotonic() + timeout
        while b"\n" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            r, _, _ = select.select([self.fileno()], [], [], left)
            if not r:
                return None
            data = os.read(self.fileno(), 4096)
            if not data:
                return None
            self._buf += data
        line, self._buf = self._buf.split(b"\n", 1)
        msg = json.loads(line)
        if "exit" in msg:
            self.exit_status = msg["exit"]
        return msg

    def _cmd(self, cmd: str) -> None:
        try:
            self.sup.stdin.write((json.dumps({"cmd": cmd}) + "\n").encode())
            self.sup.stdin.flush()
        except (BrokenPipeError, OSError):
            pass

    def sweep(self, timeout: float = 10.0) -> None:
        """Kill whatever the submission left running; returns when it is gone."""
        self._cmd("sweep")
        while True:
            msg = self.line(timeout)
            if msg is None:
                raise ProtocolError("the supervisor did not answer a sweep")
            if "swept" in msg:
                return
            if "exit" in msg:
                return  # the worker died meanwhile: the caller sees exit_status

    def end(self) -> int | None:
        """Kill the worker and everything it started, wait until all are gone; the exit status."""
        if self.ended:
            return self.exit_status
        self.ended = True
        self._cmd("end")
        while self.exit_status is None:
            if self.line(15.0) is None:
                break
        try:
            self.sup.wait(15)
        except subprocess.TimeoutExpired:
            self.sup.kill()
            self.sup.wait()
        for c in (self.req, self.rep):
            try:
                c.close()
            except OSError:
                pass
        for f in (self.sup.stdin, self.sup.stdout):
            try:
                f.close()
            except OSError:
                pass
        shutil.rmtree(self.tmp, ignore_errors=True)
        return self.exit_status
