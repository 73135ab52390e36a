"""Running a submission's tests in workers, with time and memory limits, and judging them.

One worker process per exercise module, forked from a zygote that imported jax but ran nothing
(:mod:`jaxgfx.grading._worker`); up to ``jobs`` workers at a time. The worker gets inputs only;
outputs come back over a pipe and are compared here (:mod:`jaxgfx.grading.checks`). A worker
that crashes, exits or overruns its test's time limit is killed (its whole process group) and a
fresh one continues with the remaining tests, so one bad function costs only its own test.
"""

from __future__ import annotations

import contextlib
import dataclasses
import multiprocessing as mp
import multiprocessing.connection as mpc
import os
import re
import shutil
import signal
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from . import _integrity, _wire, checks
from .references import TestSpec

__all__ = ["TestResult", "GradeResult", "run_submission", "module_files"]

_MODULE_RE = re.compile(r"^(\d\d_[A-Za-z0-9_]+)\.py$")


@dataclasses.dataclass
class TestResult:
    """The outcome of one test (one row of results.json)."""

    id: str
    module: str
    name: str
    max_score: float
    score: float
    status: str  # "passed" | "failed"
    reason: str  # passed | wrong | error | not_implemented | timeout | crash | forbidden | missing
    message: str = ""
    output: str = ""  # what the submission printed (capped)
    seconds: float = 0.0
    visibility: str = "visible"
    tags: tuple[str, ...] = ()
    description: str = ""
    images: list[str] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class GradeResult:
    """All tests of one submission."""

    submission: str
    results: list[TestResult]
    seconds: float
    module_seconds: dict[str, float] = dataclasses.field(default_factory=dict)  # worker wall time
    worker_cpu_seconds: float = 0.0  # CPU time of the workers that finished normally
    notes: list[str] = dataclasses.field(default_factory=list)  # e.g. privileges could not be dropped

    @property
    def score(self) -> float:
        return round(sum(r.score for r in self.results), 4)

    @property
    def max_score(self) -> float:
        return round(sum(r.max_score for r in self.results), 4)

    def by_module(self) -> dict[str, tuple[float, float]]:
        out: dict[str, list[float]] = {}
        for r in self.results:
            s = out.setdefault(r.module, [0.0, 0.0])
            s[0] += r.score
            s[1] += r.max_score
        return {k: (round(v[0], 4), round(v[1], 4)) for k, v in out.items()}

    def get(self, test_id: str) -> TestResult:
        for r in self.results:
            if r.id == test_id:
                return r
        raise KeyError(test_id)


def module_files(submission: Path) -> dict[str, Path]:
    """``{"01_transforms": path}`` for the exercise modules in a folder."""
    out = {}
    if submission.is_file():
        m = _MODULE_RE.match(submission.name)
        if m:
            out[m.group(1)] = submission
        return out
    for p in sorted(submission.iterdir()):
        m = _MODULE_RE.match(p.name)
        if m and p.is_file():
            out[m.group(1)] = p
    return out


_CTX = None


def _context():
    global _CTX
    if _CTX is None:
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(["jaxgfx.grading._worker"])
        _CTX = ctx
    return _CTX


def start_zygote() -> None:
    """Start the zygote now (it imports jax and jaxgfx in the background while the grader loads
    the references); the first worker waits for it either way."""
    from multiprocessing import forkserver

    _context()
    forkserver.ensure_running()


@contextlib.contextmanager
def _clean_preparation():
    """Start workers without the grader's ``__main__`` and ``sys.argv``.

    multiprocessing re-imports the parent's main script in the child and copies its argv (which
    names the hidden folder). Neither belongs in a process that runs student code, and a main
    script that is stdin or pytest cannot be re-imported anyway.
    """
    import multiprocessing.spawn as mp_spawn

    orig = mp_spawn.get_preparation_data

    def prep(name):
        data = orig(name)
        data.pop("init_main_from_path", None)
        data.pop("init_main_from_name", None)
        data["sys_argv"] = ["jaxgfx-grade-worker"]
        return data

    mp_spawn.get_preparation_data = prep
    try:
        yield
    finally:
        mp_spawn.get_preparation_data = orig


def _signal_name(code: int) -> str:
    try:
        return signal.Signals(-code).name
    except (ValueError, AttributeError):
        return f"signal {-code}"


def _exit_message(code: int | None, memory_mb: int | None) -> str:
    if code is None:
        return "the worker stopped responding"
    if code < 0:
        name = _signal_name(code)
        extra = {"SIGSEGV": " (segmentation fault)", "SIGABRT": " (aborted: often out of memory"
                 + (f", limit {memory_mb} MB above the JAX runtime" if memory_mb else "") + ")",
                 "SIGKILL": " (killed)", "SIGBUS": " (bus error)", "SIGFPE": " (arithmetic error)"}
        return f"the process crashed with {name}{extra.get(name, '')}"
    return f"the process exited with status {code} (os._exit or a crash in native code)"


def _short(x) -> str:
    import numpy as np

    if isinstance(x, np.ndarray):
        if x.size <= 9:
            vals = np.array2string(np.asarray(x, np.float64) if x.dtype.kind == "f" else x, precision=4,
                                   separator=", ", suppress_small=True).replace("\n", "")
            return vals
        return f"<{x.dtype} array {x.shape}>"
    return repr(x)


def _describe_call(function: str, c: dict, k: int, n: int) -> str:
    """``call 3 of 8: rotate_z(1.571)`` (small inputs shown, larger ones by shape)."""
    parts = [_short(a) for a in c["args"]] + [f"{key}={_short(v)}" for key, v in c["kwargs"].items()]
    text = f"{function}({', '.join(parts)})"
    if len(text) > 160:
        text = text[:157] + "..."
    return f"call {k + 1} of {n}: {text}"


@dataclasses.dataclass
class _Worker:
    label: str
    modules: dict[str, Path]
    tests: list[tuple[int, TestSpec]]  # (global index, spec) still to run, in order
    proc: object = None
    conn: object = None
    current: int | None = None
    importing: str | None = None
    phase: str = "starting"  # starting | running
    deadline: float = 0.0
    restarts_without_progress: int = 0
    progressed: bool = False


class _Session:
    def __init__(self, tests: list[TestSpec], *, timeout: float, memory_mb: int | None, output_cap: int,
                 drop_user: str | None, feedback_dir: Path | None, detail_hidden: bool,
                 on_result: Callable[[TestResult], None] | None, path_map: dict[str, str]):
        self.tests = tests
        self.timeout = timeout
        self.memory_mb = memory_mb
        self.output_cap = output_cap
        self.drop_user = drop_user
        self.feedback_dir = feedback_dir
        self.detail_hidden = detail_hidden
        self.on_result = on_result
        self.path_map = path_map
        self.results: dict[int, TestResult] = {}
        self.module_seconds: dict[str, float] = {}
        self._started: dict[int, float] = {}
        self._mark: dict[str, float] = {}
        self.cpu_seconds = 0.0
        self.notes: list[str] = []

    # ---------------------------------------------------------------- results

    def _clean(self, text: str) -> str:
        for tmp, orig in self.path_map.items():
            text = text.replace(tmp, orig)
        return text

    def record(self, index: int, reason: str, message: str = "", *, fraction: float = 0.0,
               output: str = "", seconds: float = 0.0, images=()) -> None:
        spec = self.tests[index]
        fraction = min(max(float(fraction), 0.0), 1.0)
        score = round(spec.points * fraction, 4)
        status = "passed" if fraction >= 1.0 else "failed"
        if status == "passed":
            reason = "passed"
        saved = []
        if images and self.feedback_dir is not None:
            from .imagediff import write_diff

            for tag, exp, got in images[:2]:
                name = spec.id.replace("/", "__") + (f"__{tag}" if len(images) > 1 else "") + ".png"
                path = self.feedback_dir / name
                try:
                    write_diff(path, exp, got, title=spec.id)
                    saved.append(str(path))
                except Exception as e:  # noqa: BLE001 - feedback pictures are a bonus
                    message += f"\n(could not write the image diff: {e})"
        if saved:
            message += "\nimage diff (reference | submission | difference): " + ", ".join(saved)
        r = TestResult(
            id=spec.id, module=spec.module, name=spec.name, max_score=spec.points, score=score,
            status=status, reason=reason, message=self._clean(message.strip()), output=self._clean(output),
            seconds=round(seconds, 3), visibility=spec.visibility, tags=spec.tags,
            description=spec.description, images=saved,
        )
        self.results[index] = r
        if self.on_result is not None:
            self.on_result(r)

    def judge(self, index: int, header: dict, arrays: list) -> None:
        spec = self.tests[index]
        status = header.get("status")
        out = str(header.get("stdout", ""))
        n_out = int(header.get("stdout_bytes", 0) or 0)
        if n_out > len(out.encode()):
            out += f"\n[... output truncated: {n_out} bytes printed, the first {self.output_cap} kept]"
        secs = float(header.get("seconds", 0.0) or 0.0)
        detail = spec.set == "public" or self.detail_hidden
        if header.get("violations"):
            names = ", ".join(header["violations"])
            self.record(index, "forbidden", f"calls {names}, the library's own version of what this exercise "
                        "asks you to write: 0 points. Write it yourself.", output=out, seconds=secs)
            return
        if status == "ok":
            try:
                got = _wire.tree_from_wire(header.get("outputs"), arrays)
                params = dict(spec.check)
                if detail and "labels" not in params and len(spec.calls) > 1:
                    params["labels"] = [_describe_call(spec.function, c, k, len(spec.calls))
                                        for k, c in enumerate(spec.calls)]
                v = checks.evaluate(params, spec.expected if spec.expected is not None else
                                    [None] * len(spec.calls), got, detail=detail)
            except Exception as e:  # noqa: BLE001 - a malformed reply is the submission's fault
                self.record(index, "error", f"could not judge the returned value: {type(e).__name__}: {e}",
                            output=out, seconds=secs)
                return
            self.record(index, "wrong" if v.fraction < 1 else "passed", v.message, fraction=v.fraction,
                        output=out, seconds=secs, images=v.images if detail else ())
            return
        msg = str(header.get("message", ""))
        if status == "timeout":
            self.record(index, "timeout", f"timed out after {self.timeout:g} s (infinite loop? too slow?)",
                        output=out, seconds=secs)
        elif status == "not_implemented":
            self.record(index, "not_implemented", f"not implemented yet ({msg})", output=out, seconds=secs)
        elif status == "forbidden":
            self.record(index, "forbidden", msg, output=out, seconds=secs)
        else:
            tb = header.get("traceback")
            if tb and detail:
                msg += "\n" + str(tb)
            self.record(index, "error", f"raised an error: {msg}", output=out, seconds=secs)

    # ---------------------------------------------------------------- workers

    def start(self, w: _Worker) -> None:
        ctx = _context()
        r, s = ctx.Pipe(duplex=False)
        needed = {spec.module for _, spec in w.tests}
        job = {
            "modules": {m: str(p) for m, p in w.modules.items() if m in needed},
            "tests": [spec.worker_view(i) for i, spec in w.tests],
            "timeout": self.timeout, "import_timeout": self.timeout,
            "memory_mb": self.memory_mb, "output_cap": self.output_cap, "drop_user": self.drop_user,
        }
        from . import _worker

        p = ctx.Process(target=_worker.worker_main, args=(s, job), daemon=True)
        with _clean_preparation():
            p.start()
        s.close()
        self._started[id(w)] = time.perf_counter()
        w.proc, w.conn, w.current, w.importing, w.phase, w.progressed = p, r, None, None, "starting", False
        # Starting covers the fork and the JAX backend; imports and tests have their own limits.
        w.deadline = time.monotonic() + 60.0 + self.timeout

    def kill(self, w: _Worker) -> None:
        p = w.proc
        if p is None:
            return
        self._started.pop(id(w), None)
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError, OSError):
            pass
        try:
            p.kill()
        except Exception:  # noqa: BLE001
            pass
        p.join(5)
        try:
            w.conn.close()
        except Exception:  # noqa: BLE001
            pass

    def fail_remaining(self, w: _Worker, reason: str, message: str, module: str | None = None) -> None:
        """Fail the worker's remaining tests (of one module, or all)."""
        keep = []
        for i, spec in w.tests:
            if module is None or spec.module == module:
                if i not in self.results:
                    self.record(i, reason, message)
            else:
                keep.append((i, spec))
        w.tests = keep

    def _clock(self, module: str, now: float) -> None:
        t0 = self._mark.get(module)
        if t0 is not None:
            self.module_seconds[module] = self.module_seconds.get(module, 0.0) + now - t0
        self._mark[module] = now

    def on_message(self, w: _Worker, header: dict, arrays: list) -> bool:
        """Handle one message; False when the worker is finished."""
        ev = header.get("event")
        now = time.monotonic()
        if ev == "note":
            text = str(header.get("text", ""))[:500]
            if text not in self.notes:
                self.notes.append(text)
        elif ev == "import":
            w.importing = str(header.get("module"))
            w.phase = "running"
            self._mark[w.importing] = time.perf_counter()
            w.deadline = now + self.timeout + 3.0
        elif ev == "import_error":
            module = str(header.get("module"))
            msg = f"the module could not be imported: {header.get('message', '')}"
            if header.get("traceback"):
                msg += "\n" + str(header["traceback"])
            self.fail_remaining(w, "error", msg, module=module)
            w.importing = None
            w.deadline = now + self.timeout + 3.0
        elif ev == "imported":
            w.importing = None
            w.deadline = now + self.timeout + 3.0
        elif ev == "start":
            w.current = int(header["index"])
            w.deadline = now + self.timeout + 3.0  # the alarm fires first; this is the backstop
        elif ev == "result":
            i = int(header["index"])
            self.judge(i, header, arrays)
            self._clock(self.tests[i].module, time.perf_counter())
            w.tests = [(j, s) for j, s in w.tests if j != i]
            w.current = None
            w.progressed = True
            w.deadline = now + self.timeout + 3.0
        elif ev == "done":
            self.cpu_seconds += float(header.get("cpu_seconds", 0.0) or 0.0)
            return False
        return True

    def on_death(self, w: _Worker, reason: str, message: str) -> None:
        """The worker died or was killed: charge the running test (or the module being
        imported), then the caller restarts a worker for the rest."""
        if w.current is not None:
            self.record(w.current, reason, message)
            w.tests = [(j, s) for j, s in w.tests if j != w.current]
            w.progressed = True
        elif w.importing is not None:
            self.fail_remaining(w, reason, f"{message} while importing the module", module=w.importing)
            w.progressed = True
        elif w.phase == "starting":
            w.restarts_without_progress += 1
            if w.restarts_without_progress >= 2:
                self.fail_remaining(w, reason, f"{message} while starting the worker")
            return
        if not w.progressed:
            w.restarts_without_progress += 1
        if w.restarts_without_progress >= 3:
            self.fail_remaining(w, reason, message)

    def run(self, workers: list[_Worker], jobs: int) -> None:
        queue = list(workers)
        active: list[_Worker] = []
        while queue or active:
            while queue and len(active) < jobs:
                w = queue.pop(0)
                if w.tests:
                    self.start(w)
                    active.append(w)
            if not active:
                continue
            now = time.monotonic()
            wait_for = max(0.0, min(w.deadline for w in active) - now)
            handles = [w.conn for w in active] + [w.proc.sentinel for w in active]
            ready = mpc.wait(handles, timeout=min(wait_for, 5.0))
            for w in list(active):
                finished = False
                if w.conn in ready or w.proc.sentinel in ready:
                    try:
                        while w.conn.poll():
                            data = w.conn.recv_bytes(_wire.MAX_MESSAGE)
                            header, arrays = _wire.decode(data)
                            if not self.on_message(w, header, arrays):
                                finished = True
                                break
                    except (EOFError, OSError, _wire.WireError) as e:
                        w.proc.join(2)
                        if isinstance(e, EOFError) or w.proc.exitcode is not None:
                            message = _exit_message(w.proc.exitcode, self.memory_mb)
                            reason = "crash"
                        else:
                            message = f"the reply could not be read ({e}); too large?"
                            reason = "error"
                        self.kill(w)
                        self.on_death(w, reason, message)
                        active.remove(w)
                        if w.tests:
                            queue.insert(0, w)
                        continue
                    if not finished and w.proc.sentinel in ready and not w.conn.poll():
                        w.proc.join(2)
                        self.kill(w)
                        self.on_death(w, "crash", _exit_message(w.proc.exitcode, self.memory_mb))
                        active.remove(w)
                        if w.tests:
                            queue.insert(0, w)
                        continue
                if finished:
                    self.kill(w)  # also reaps anything the submission left running
                    active.remove(w)
                    if w.tests:  # "done" without all results (should not happen): rerun the rest
                        queue.insert(0, w)
                    continue
                if time.monotonic() > w.deadline:
                    self.kill(w)
                    if w.current is not None:
                        self.on_death(w, "timeout", f"timed out after {self.timeout:g} s (the process was "
                                      "killed: it did not respond to the alarm)")
                    else:
                        self.on_death(w, "timeout", f"timed out after {self.timeout:g} s")
                    active.remove(w)
                    if w.tests:
                        queue.insert(0, w)


def _cost(spec: TestSpec) -> float:
    """A rough relative cost of a test, for balancing modules over workers."""
    return 1.0 + 0.2 * len(spec.calls) + {"keys": 3.0, "jit": 1.5, "vmap": 1.0, "check_grads": 1.5}.get(spec.mode, 0.0)


def _group(by_module: dict[str, list[tuple[int, TestSpec]]], files: dict[str, Path], n: int) -> list[_Worker]:
    """Deal modules to ``n`` workers, heaviest first onto the lightest worker (greedy balance)."""
    n = max(1, min(n, len(by_module)))
    loads = [0.0] * n
    groups: list[list[str]] = [[] for _ in range(n)]
    for module in sorted(by_module, key=lambda m: -sum(_cost(s) for _, s in by_module[m])):
        k = loads.index(min(loads))
        groups[k].append(module)
        loads[k] += sum(_cost(s) for _, s in by_module[module])
    workers = []
    for g in groups:
        g = sorted(g)
        tests = [t for m in g for t in by_module[m]]
        workers.append(_Worker("+".join(g), {m: files[m] for m in g}, tests))
    return workers


def run_submission(
    submission: str | Path,
    tests: list[TestSpec],
    *,
    timeout: float = 20.0,
    memory_mb: int | None = 4096,
    jobs: int | None = None,
    output_cap: int = 16384,
    drop_user: str | None = None,
    feedback_dir: str | Path | None = None,
    detail_hidden: bool = False,
    on_result: Callable[[TestResult], None] | None = None,
    group_modules: bool = True,
) -> GradeResult:
    """Grade the exercise modules in ``submission`` (a folder, or one ``NN_topic.py``) on ``tests``.

    Modules missing from the folder score 0 on their tests ("file not found"). Every test gets a
    result, whatever the submission does. With ``group_modules`` the modules are dealt out to
    ``jobs`` workers (each runs its modules one after the other, paying JAX's warm-up once);
    otherwise each module gets a worker of its own.
    """
    t0 = time.perf_counter()
    sub = Path(submission).resolve()
    if not sub.exists():
        raise FileNotFoundError(f"submission {submission!s} does not exist")
    files = module_files(sub)
    fb = Path(feedback_dir) if feedback_dir is not None else None
    tmp = None
    path_map: dict[str, str] = {}
    if drop_user and os.geteuid() == 0:
        # The worker will run as drop_user: give it a readable private copy of the files.
        tmp = Path(tempfile.mkdtemp(prefix="jaxgfx-grade-"))
        os.chmod(tmp, 0o755)
        for name, p in list(files.items()):
            q = tmp / p.name
            shutil.copyfile(p, q)
            os.chmod(q, 0o644)
            path_map[str(q)] = str(p)
            files[name] = q
    session = _Session(tests, timeout=timeout, memory_mb=memory_mb, output_cap=output_cap,
                       drop_user=drop_user, feedback_dir=fb, detail_hidden=detail_hidden,
                       on_result=on_result, path_map=path_map)
    by_module: dict[str, list[tuple[int, TestSpec]]] = {}
    sources: dict[str, str] = {}
    for i, spec in enumerate(tests):
        path = files.get(spec.module)
        if path is None:
            session.record(i, "missing", f"{spec.module}.py not found in {sub}")
            continue
        if spec.module not in sources:
            try:
                sources[spec.module] = path.read_text(encoding="utf-8", errors="replace")
            except OSError as e:
                sources[spec.module] = ""
                session.record(i, "error", f"could not read {path}: {e}")
                continue
        used = _integrity.forbidden_uses(sources[spec.module], spec.forbid, function=spec.function)
        if used:
            session.record(i, "forbidden", f"uses {', '.join(used)}, the library's own version of what this "
                           "exercise asks you to write: 0 points. Write it yourself (the static check found it "
                           "in the source).")
            continue
        by_module.setdefault(spec.module, []).append((i, spec))
    n_jobs = max(1, int(jobs or os.cpu_count() or 1))
    workers = _group(by_module, files, n_jobs if group_modules else len(by_module))
    try:
        session.run(workers, n_jobs)
    finally:
        for w in workers:
            if w.proc is not None and w.proc.is_alive():
                session.kill(w)
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    for i in range(len(tests)):
        if i not in session.results:  # defensive: every test gets a row
            session.record(i, "error", "internal: the grader lost this test's result")
    results = [session.results[i] for i in range(len(tests))]
    return GradeResult(submission=str(sub), results=results, seconds=time.perf_counter() - t0,
                       module_seconds={k: round(v, 3) for k, v in session.module_seconds.items()},
                       worker_cpu_seconds=round(session.cpu_seconds, 3), notes=session.notes)
