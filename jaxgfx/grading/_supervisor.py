"""The supervisor of one grading worker: the process that outlives everything a submission starts.

The grader starts one supervisor per worker (``python -I -S``, importing nothing but the standard
library from the worker runtime, never student code). The supervisor

1. becomes a child subreaper (``PR_SET_CHILD_SUBREAPER``), so that every orphan of the worker,
   ``setsid`` and double-fork descendants included, is re-parented to it rather than to init;
2. as root, where the kernel allows it, unshares a mount, a PID, a network and an IPC namespace:
   the worker has no network, shares no System V IPC with other processes, is PID 1 of its own
   PID namespace (the kernel kills every process in it when the worker dies), sees a fresh
   ``/proc`` of that namespace only, a private ``/tmp``, and empty file systems over the folders
   that hold the real package, the references, the hidden set and the results;
3. as root, where a pids controller is there, makes a cgroup that holds at most the worker's
   allowance of processes and threads (its own tree's alone), and forks the worker, which joins
   it, sets its resource limits (processes where there is no cgroup, file size, open files, no core
   dumps), drops to the unprivileged user when asked, and ``exec``s a fresh interpreter that can
   import only the worker runtime (no library, no suite builders, no references);
4. on ``sweep`` (the grader sends it when a test ends) kills every process of the worker's tree
   but the worker itself; on ``end``, or when the worker exits, kills the whole tree, waits until
   it is gone, deletes the worker's private temporary folder and exits.

Protocol on stdin / stdout (one JSON object per line): the first line of stdin is the
configuration; then ``{"cmd": "sweep"}`` / ``{"cmd": "end"}``; the supervisor answers
``{"ready": pid, "namespaces": bool}``, ``{"swept": n}`` and, last, ``{"exit": status}``. The
worker has no copy of these two pipes.
"""

from __future__ import annotations

import ctypes
import json
import os
import select
import shutil
import signal
import sys
import tempfile
import time

PR_SET_PDEATHSIG = 1
PR_SET_NO_NEW_PRIVS = 38
PR_SET_CHILD_SUBREAPER = 36
CLONE_NEWNS = 0x00020000
CLONE_NEWPID = 0x20000000
CLONE_NEWNET = 0x40000000
CLONE_NEWIPC = 0x08000000
MS_RDONLY, MS_NOSUID, MS_NODEV, MS_NOEXEC = 1, 2, 4, 8
MS_BIND, MS_REC, MS_PRIVATE = 4096, 16384, 1 << 18

_libc = ctypes.CDLL(None, use_errno=True)


def _prctl(option: int, arg: int) -> bool:
    return _libc.prctl(option, ctypes.c_ulong(arg), 0, 0, 0) == 0


def _mount(source: str, target: str, fstype: str | None, flags: int, data: str | None = None) -> None:
    rc = _libc.mount(source.encode(), target.encode(), fstype.encode() if fstype else None,
                     ctypes.c_ulong(flags), data.encode() if data else None)
    if rc != 0:
        e = ctypes.get_errno()
        raise OSError(e, f"mount {target}: {os.strerror(e)}")


def _cover(path: str) -> None:
    """An empty, read-only file system over ``path``: what was there is not there for the worker."""
    if os.path.isdir(path):
        _mount("none", path, "tmpfs", MS_RDONLY | MS_NOSUID | MS_NODEV | MS_NOEXEC, "size=4k,mode=0555")
    elif os.path.exists(path):
        _mount("/dev/null", path, None, MS_BIND)


def _expose(inner: str, scratch: str) -> None:
    """Make ``inner`` (e.g. a Python installation under the root-only /root) reachable while
    everything else under its first untraversable ancestor disappears: bind it aside, cover the
    ancestor with a fresh tmpfs, recreate the path in it and bind it back."""
    parts = os.path.abspath(inner).split(os.sep)[1:]
    top = None
    for k in range(1, len(parts)):
        d = os.sep + os.path.join(*parts[:k])
        if (os.stat(d).st_mode & 0o005) != 0o005:
            top = d
            break
    if top is None:
        return
    aside = tempfile.mkdtemp(dir=scratch)
    _mount(inner, aside, None, MS_BIND | MS_REC)
    _mount("none", top, "tmpfs", MS_NOSUID | MS_NODEV, "size=64k,mode=0755")
    os.makedirs(inner, mode=0o755, exist_ok=True)
    _mount(aside, inner, None, MS_BIND | MS_REC)
    _libc.umount2(aside.encode(), 2)  # MNT_DETACH


def _pid_ns(pid: int) -> str | None:
    try:
        return os.readlink(f"/proc/{pid}/ns/pid")
    except OSError:
        return None


def _children_map() -> dict[int, list[int]]:
    kids: dict[int, list[int]] = {}
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat", "rb") as fh:
                stat = fh.read()
        except OSError:
            continue
        # The command name may hold spaces and parentheses: the fields follow its last ')'.
        fields = stat[stat.rfind(b")") + 2:].split()
        kids.setdefault(int(fields[1]), []).append(int(name))
    return kids


def _tree(root: int) -> list[int]:
    kids = _children_map()
    out, todo = [], list(kids.get(root, []))
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(kids.get(p, []))
    return out


def _make_cgroup(limit: int) -> str | None:
    """A fresh cgroup with the pids controller, holding at most ``limit`` tasks (processes and
    threads of the worker's tree alone, whatever its user runs elsewhere); None where there is
    none to make (not root, no pids controller)."""
    bases = []
    if os.path.isfile("/sys/fs/cgroup/pids/cgroup.procs"):  # cgroup v1
        bases.append("/sys/fs/cgroup/pids")
    try:
        with open("/sys/fs/cgroup/cgroup.subtree_control") as fh:  # cgroup v2, pids delegated
            if "pids" in fh.read().split():
                bases.append("/sys/fs/cgroup")
    except OSError:
        pass
    for base in bases:
        path = os.path.join(base, f"jaxgfx-grade-{os.getpid()}")
        try:
            os.mkdir(path, 0o755)
            with open(os.path.join(path, "pids.max"), "w") as fh:
                fh.write(str(int(limit)))
            return path
        except OSError:
            try:
                os.rmdir(path)
            except OSError:
                pass
    return None


def _cgroup_pids(path: str | None) -> list[int]:
    if path is None:
        return []
    try:
        with open(os.path.join(path, "cgroup.procs")) as fh:
            return [int(x) for x in fh.read().split()]
    except OSError:
        return []


class Supervisor:
    def __init__(self, cfg: dict):
        self.cfg = cfg
        self.namespaces = False
        self.worker = 0
        self.ns = None
        self.tmp = None
        self.status = None
        self.cgroup: str | None = None

    # ------------------------------------------------------------ the worker's tree

    def members(self) -> list[int]:
        """Every process the worker started (the worker excluded), wherever it re-parented."""
        me = os.getpid()
        found = set(_tree(me)) | set(_cgroup_pids(self.cgroup))
        if self.ns is not None:
            for name in os.listdir("/proc"):
                if name.isdigit() and _pid_ns(int(name)) == self.ns:
                    found.add(int(name))
        found.discard(self.worker)
        found.discard(me)
        return sorted(found)

    def reap(self) -> None:
        while True:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                return
            if pid == 0:
                return
            if pid == self.worker and self.status is None:
                self.status = os.waitstatus_to_exitcode(status)

    def sweep(self, include_worker: bool = False, wait: float = 5.0) -> int:
        """SIGKILL until nothing is left (a process forking while it is killed leaves an orphan
        that re-parents to this subreaper, and the next round finds it)."""
        killed = 0
        deadline = time.monotonic() + wait
        while True:
            targets = self.members()
            if include_worker and self.status is None and self.worker:
                targets.append(self.worker)
            self.reap()
            live = []
            for p in targets:
                try:
                    with open(f"/proc/{p}/stat", "rb") as fh:
                        state = fh.read().rsplit(b")", 1)[1].split()[0]
                except OSError:
                    continue
                if state in (b"Z", b"X"):
                    continue
                live.append(p)
            if not live:
                return killed
            for p in live:
                try:
                    os.kill(p, signal.SIGKILL)
                    killed += 1
                except OSError:
                    pass
            if time.monotonic() > deadline:
                return killed
            time.sleep(0.005)

    # ------------------------------------------------------------ start

    def start(self) -> None:
        cfg = self.cfg
        _prctl(PR_SET_CHILD_SUBREAPER, 1)
        _prctl(PR_SET_PDEATHSIG, signal.SIGKILL)  # the grader died: take the tree down with us
        uid, gid = cfg.get("uid"), cfg.get("gid")
        if cfg.get("namespaces") and os.geteuid() == 0:
            # No network (nothing to send test inputs to, neither another worker nor a server) and
            # no shared System V IPC, where the kernel allows them.
            self.namespaces = (_libc.unshare(CLONE_NEWNS | CLONE_NEWPID | CLONE_NEWNET | CLONE_NEWIPC) == 0
                               or _libc.unshare(CLONE_NEWNS | CLONE_NEWPID) == 0)
        if self.namespaces:
            _mount("none", "/", None, MS_REC | MS_PRIVATE)
            scratch = tempfile.mkdtemp(prefix="jaxgfx-mnt-")
            for inner in cfg.get("expose", []):
                try:
                    _expose(inner, scratch)
                except OSError:
                    pass
            for path in cfg.get("hide", []):
                try:
                    _cover(path)
                except OSError:
                    pass
            shutil.rmtree(scratch, ignore_errors=True)
        else:
            # Made by the grader, which also deletes it if this supervisor is killed first.
            self.tmp = cfg.get("tmp") or tempfile.mkdtemp(prefix="jaxgfx-worker-")
            if uid is not None:
                os.chown(self.tmp, uid, gid)
            os.chmod(self.tmp, 0o700)
        if os.geteuid() == 0:
            self.cgroup = _make_cgroup(int(cfg.get("limits", {}).get("nproc") or 512))
        r_req, w_rep = cfg["fds"]
        pid = os.fork()
        if pid == 0:  # the worker
            try:
                self._become_worker(r_req, w_rep)
            finally:
                os._exit(127)
        self.worker = pid
        os.close(r_req)
        os.close(w_rep)
        if self.namespaces:
            self.ns = None
            for _ in range(200):  # the child's namespace link appears once it runs
                ns = _pid_ns(pid)
                if ns is not None and ns != _pid_ns(os.getpid()):
                    self.ns = ns
                    break
                time.sleep(0.002)

    def _become_worker(self, r_req: int, w_rep: int) -> None:
        import resource

        cfg = self.cfg
        uid, gid = cfg.get("uid"), cfg.get("gid")
        tmp = self.tmp
        lim = dict(cfg.get("limits", {}))
        if self.cgroup is not None:
            try:
                with open(os.path.join(self.cgroup, "cgroup.procs"), "w") as fh:
                    fh.write("0")  # this process, and so everything it starts
                lim["nproc"] = None  # counted by the cgroup for this tree alone, not per user
            except OSError:
                pass
        if self.namespaces:
            # A mount namespace of its own, so that its /proc (of the new PID namespace) and its
            # private /tmp do not change what the supervisor sees.
            if _libc.unshare(CLONE_NEWNS) != 0:
                os._exit(126)
            _mount("none", "/", None, MS_REC | MS_PRIVATE)
            _mount("proc", "/proc", "proc", MS_NOSUID | MS_NODEV | MS_NOEXEC)
            for d in cfg.get("private", ["/tmp", "/dev/shm"]):
                if os.path.isdir(d) and not os.path.islink(d):
                    _mount("none", d, "tmpfs", MS_NOSUID | MS_NODEV, "size=256m,mode=1777")
            tmp = tempfile.mkdtemp(prefix="work-", dir="/tmp")
            if uid is not None:
                os.chown(tmp, uid, gid)
            os.chmod(tmp, 0o700)
        for name, value in (("RLIMIT_CORE", 0), ("RLIMIT_NPROC", lim.get("nproc")),
                            ("RLIMIT_FSIZE", lim.get("fsize")), ("RLIMIT_NOFILE", lim.get("nofile"))):
            if value is not None:
                try:
                    resource.setrlimit(getattr(resource, name), (int(value), int(value)))
                except (ValueError, OSError):
                    pass
        os.setsid()
        if uid is not None:
            os.setgroups([])
            os.setgid(gid)
            os.setuid(uid)
        _prctl(PR_SET_NO_NEW_PRIVS, 1)
        _prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        os.chdir(tmp)
        import fcntl

        rep, req = fcntl.fcntl(w_rep, fcntl.F_DUPFD, 100), fcntl.fcntl(r_req, fcntl.F_DUPFD, 100)
        devnull = os.open(os.devnull, os.O_RDWR)
        for fd in (0, 1, 2):  # never the supervisor's stdin / stdout (its pipes to the grader)
            os.dup2(devnull, fd)
        os.dup2(rep, 3)
        os.dup2(req, 4)
        os.closerange(5, 65536)  # nothing of the grader's or the supervisor's is inherited
        env = {"PATH": "/usr/local/bin:/usr/bin:/bin", "HOME": tmp, "TMPDIR": tmp, "LANG": "C.UTF-8",
               "PYTHONDONTWRITEBYTECODE": "1", "PYTHONHASHSEED": "0"}
        env.update(cfg.get("env", {}))
        boot = ("import sys; sys.path[:0] = [sys.argv[1]]; sys.path += sys.argv[2].split('\\0')\n"
                "from jaxgfx.grading._worker import main; main(3, 4)")
        py = cfg["python"]
        os.execve(py, [py, "-I", "-S", "-c", boot, cfg["runtime"], "\0".join(cfg["site"])], env)

    # ------------------------------------------------------------ loop

    def run(self) -> None:
        out = sys.stdout
        out.write(json.dumps({"ready": self.worker, "namespaces": self.namespaces}) + "\n")
        out.flush()
        signal.signal(signal.SIGCHLD, lambda *_: None)
        stdin = sys.stdin.fileno()
        buf = b""
        while True:
            self.reap()
            if self.status is not None:
                break
            try:
                ready, _, _ = select.select([stdin], [], [], 0.2)
            except InterruptedError:
                continue
            if not ready:
                continue
            data = os.read(stdin, 4096)
            if not data:
                break  # the grader is gone
            buf += data
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                cmd = json.loads(line).get("cmd")
                if cmd == "sweep":
                    n = self.sweep()
                    out.write(json.dumps({"swept": n}) + "\n")
                    out.flush()
                elif cmd == "end":
                    buf = b""
                    self.sweep(include_worker=True)
                    self.finish()
                    return
        self.sweep(include_worker=True)
        self.finish()

    def finish(self) -> None:
        self.sweep(include_worker=True)
        deadline = time.monotonic() + 5.0
        while self.status is None and time.monotonic() < deadline:
            self.reap()
            time.sleep(0.005)
        if self.tmp is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
        if self.cgroup is not None:
            for _ in range(200):  # empty once the killed tasks are reaped
                try:
                    os.rmdir(self.cgroup)
                    break
                except OSError:
                    self.sweep(include_worker=True, wait=0.05)
                    time.sleep(0.01)
        sys.stdout.write(json.dumps({"exit": self.status}) + "\n")
        sys.stdout.flush()


def probe(cfg: dict) -> bool:
    """What the grader asks before it plans (run in a fresh process of its own): whether mount
    and PID namespaces can be made, or whether ``uid`` can read ``paths`` (inside a namespace
    that re-exposes ``expose``)."""
    if cfg["what"] == "namespaces":
        return _libc.unshare(CLONE_NEWNS | CLONE_NEWPID) == 0
    if cfg.get("expose") is not None:
        if _libc.unshare(CLONE_NEWNS) != 0:
            return False
        _mount("none", "/", None, MS_REC | MS_PRIVATE)
        scratch = tempfile.mkdtemp(prefix="jaxgfx-probe-")
        try:
            for inner in cfg["expose"]:
                _expose(inner, scratch)
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
    os.setgroups([])
    os.setgid(cfg["gid"])
    os.setuid(cfg["uid"])
    return all(os.access(p, os.R_OK) for p in cfg["paths"])


def main() -> None:
    cfg = json.loads(sys.stdin.readline())
    if "probe" in cfg:
        try:
            ok = probe(cfg["probe"])
        except OSError:
            ok = False
        os._exit(0 if ok else 1)
    s = Supervisor(cfg)
    s.start()
    s.run()


if __name__ == "__main__":
    main()
