"""Running a submission's tests in sandboxed workers, one request at a time, and judging them.

Modules are dealt out to up to ``jobs`` workers (:mod:`jaxgfx.grading._worker`), each under a
supervisor (:mod:`jaxgfx.grading._supervisor`) in the isolation :func:`jaxgfx.grading._sandbox.plan`
chose. The grader sends a worker one request at a time (import a module, run a test) with a fresh
nonce and accepts exactly one reply of the expected form per request; anything else costs the
test being run and the worker. When a test ends the supervisor kills whatever it left running.
Values are compared here (:mod:`jaxgfx.grading.checks`); exports of the ``jit``, ``vmap`` and
gradient tests run in a judge process on the grader's inputs. A worker that crashes, exits or
overruns its test's time limit is killed with everything it started, and a fresh one continues
with the remaining tests, so one bad function costs only its own test.
"""

from __future__ import annotations

import dataclasses
import multiprocessing.connection as mpc
import os
import re
import secrets
import shutil
import signal
import stat
import time
from collections.abc import Callable
from pathlib import Path

from . import _integrity, _sandbox, _wire, checks
from .references import TestSpec

__all__ = ["TestResult", "GradeResult", "run_submission", "module_files", "refused", "worker_view"]

_MODULE_RE = re.compile(r"^(\d\d_[A-Za-z0-9_]+)\.py$")
_MAX_SOURCE = 1 << 20  # bytes of one submitted module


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
    """``{"01_transforms": path}`` for the exercise modules in a folder (symbolic links, devices and
    fifos included: :func:`refused` says which of them cannot be graded)."""
    out = {}
    if submission.is_file() or submission.is_symlink():
        m = _MODULE_RE.match(submission.name)
        if m:
            out[m.group(1)] = submission
        return out
    for p in sorted(submission.iterdir()):
        m = _MODULE_RE.match(p.name)
        if m:
            out[m.group(1)] = p
    return out


def refused(path: Path) -> str | None:
    """Why a submitted file is not read (never following a link): None for a regular file."""
    try:
        st = os.lstat(path)
    except OSError as e:
        return f"{path.name} cannot be read: {e.strerror}"
    if stat.S_ISLNK(st.st_mode):
        return f"{path.name} is a symbolic link; submit the file itself (links are not followed)"
    if not stat.S_ISREG(st.st_mode):
        return f"{path.name} is not a regular file (a device, fifo or socket); submit a Python file"
    if st.st_size > _MAX_SOURCE:
        return f"{path.name} is {st.st_size} bytes, more than the {_MAX_SOURCE} a module may have"
    return None


def _read_source(path: Path) -> str:
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0))
    with os.fdopen(fd, "rb") as fh:
        return fh.read(_MAX_SOURCE + 1).decode("utf-8", "replace")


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


_EXPORT_MODES = ("jit", "vmap", "grad", "check_grads")
_STATUSES = {"ok", "timeout", "not_implemented", "error", "forbidden"}
# The keys each reply may have, by the request it answers (anything else is refused).
_REPLY_KEYS = {
    "config": ({"event", "nonce"}, set()),
    "import": ({"event", "nonce", "stdout", "stdout_bytes"}, {"status", "message", "traceback"}),
    "test": ({"event", "nonce", "status", "seconds", "stdout", "stdout_bytes"}, {"outputs", "message", "traceback"}),
    "judge": ({"event", "nonce", "status"}, {"outputs", "message"}),
    "bye": ({"event", "nonce", "cpu_seconds"}, set()),
}
_REPLY_EVENTS = {"config": {"ready"}, "import": {"imported", "import_error"}, "test": {"result"},
                 "judge": {"judged"}, "bye": {"done"}}


def _check_reply(op: str, header: dict) -> str | None:
    """Why a reply is not of the form its request asked for (None when it is)."""
    need, may = _REPLY_KEYS[op]
    keys = set(header)
    if not need <= keys:
        return f"missing {sorted(need - keys)}"
    if keys - need - may:
        return f"unexpected fields {sorted(keys - need - may)}"
    if header["event"] not in _REPLY_EVENTS[op]:
        return f"event {header['event']!r} does not answer a {op!r} request"
    if "status" in header and header["status"] not in _STATUSES:
        return f"unknown status {header['status']!r}"
    for k in ("stdout", "message", "traceback"):
        if k in header and not isinstance(header[k], str):
            return f"{k} is not text"
    for k in ("stdout_bytes", "seconds", "cpu_seconds"):
        if k in header and (isinstance(header[k], bool) or not isinstance(header[k], (int, float))):
            return f"{k} is not a number"
    if op in ("test", "judge") and (header["status"] == "ok") != ("outputs" in header):
        return "outputs must come with status ok, and only then"
    return None


def _spec_view(x):
    """Arrays replaced by their shape and dtype (what an export needs, and all it gets)."""
    import numpy as np

    if isinstance(x, np.ndarray):
        return {"__spec__": [list(x.shape), str(x.dtype)]}
    if isinstance(x, list):
        return [_spec_view(v) for v in x]
    if isinstance(x, tuple):
        return tuple(_spec_view(v) for v in x)
    if isinstance(x, dict):
        return {k: _spec_view(v) for k, v in x.items()}
    return x


def worker_view(spec: TestSpec) -> dict:
    """What a worker may see of a test: never the expected outputs, and for the tests judged on an
    export not even the input values (only their shapes and dtypes)."""
    calls = [{"args": c["args"], "kwargs": c["kwargs"]} for c in spec.calls]
    if spec.mode in _EXPORT_MODES:
        calls = [{"args": _spec_view(c["args"]), "kwargs": _spec_view(c["kwargs"])} for c in calls]
    return {"module": spec.module, "function": spec.function, "mode": spec.mode, "calls": calls,
            "in_axes": spec.in_axes, "keys": spec.keys}


@dataclasses.dataclass
class _Worker:
    label: str
    modules: dict[str, Path]
    tests: list[tuple[int, TestSpec]]  # (global index, spec) still to run, in order
    proc: _sandbox.Supervised | None = None
    pending: dict | None = None  # the one outstanding request: op, nonce, index / module, deadline
    answered: dict[str, int | None] = dataclasses.field(default_factory=dict)  # nonce -> test index
    imported: set[str] = dataclasses.field(default_factory=set)
    import_output: dict[str, str] = dataclasses.field(default_factory=dict)
    restarts_without_progress: int = 0
    progressed: bool = False
    started: float = 0.0
    held: bool = False  # its next test is hidden and some public test is still to finish


class _GradeRun:
    def __init__(self, tests: list[TestSpec], *, timeout: float, memory_mb: int | None, output_cap: int,
                 feedback_dir: Path | None, detail_hidden: bool, runtime: Path, iso: _sandbox.Isolation,
                 on_result: Callable[[TestResult], None] | None, path_map: dict[str, str]):
        self.tests = tests
        self.timeout = timeout
        self.memory_mb = memory_mb
        self.output_cap = output_cap
        self.feedback_dir = feedback_dir
        self.detail_hidden = detail_hidden
        self.runtime = runtime
        self.iso = iso
        self.on_result = on_result
        self.path_map = path_map
        self.results: dict[int, TestResult] = {}
        self.module_seconds: dict[str, float] = {}
        self.cpu_seconds = 0.0
        self.notes: list[str] = list(iso.notes)
        self._judge: _sandbox.Supervised | None = None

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
        message = message.strip()
        if status != "passed" and spec.docs:
            message += f"\nsee {spec.docs}"
        r = TestResult(
            id=spec.id, module=spec.module, name=spec.name, max_score=spec.points, score=score,
            status=status, reason=reason, message=self._clean(message), output=self._clean(output),
            seconds=round(seconds, 3), visibility=spec.visibility, tags=spec.tags,
            description=spec.description, images=saved,
        )
        self.results[index] = r
        if self.on_result is not None:
            self.on_result(r)

    def _output(self, w: _Worker, spec: TestSpec, header: dict) -> str:
        out = str(header.get("stdout", ""))[:self.output_cap]
        n_out = int(header.get("stdout_bytes", 0) or 0)
        if n_out > len(out.encode()):
            out += f"\n[... output truncated: {n_out} bytes printed, the first {self.output_cap} kept]"
        at_import = w.import_output.pop(spec.module, "")
        if at_import:
            out = f"[printed while importing {spec.module}.py]\n{at_import}\n" + ("[printed by this test]\n" + out
                                                                                 if out else "")
        return out

    def judge(self, index: int, header: dict, arrays: list, out: str) -> None:
        spec = self.tests[index]
        status = header["status"]
        secs = float(header.get("seconds", 0.0))
        detail = spec.set == "public" or self.detail_hidden
        if status == "ok":
            try:
                got = _wire.tree_from_wire(header["outputs"], arrays)
                if spec.mode in _EXPORT_MODES:
                    got = self._run_exports(spec, got)
                params = dict(spec.check)
                if detail and "labels" not in params and len(spec.calls) > 1:
                    params["labels"] = [_describe_call(spec.function, c, k, len(spec.calls))
                                        for k, c in enumerate(spec.calls)]
                if spec.mode == "pure" or params.get("kind") == "loop_mesh":
                    params["inputs"] = [c["args"] for c in spec.calls]
                if spec.mode == "keys":
                    # The worker draws the keys, so a submission can make it draw fewer (one key has
                    # no spread, and a statistic of it passes every z-test): the count is checked here.
                    params["count"] = int(spec.keys["count"])
                v = checks.evaluate(params, spec.expected if spec.expected is not None else
                                    [None] * len(spec.calls), got, detail=detail)
            except _ExportFailed as e:
                self.record(index, "error", str(e), output=out, seconds=secs)
                return
            except Exception as e:  # noqa: BLE001 - a malformed reply is the submission's fault
                self.record(index, "error", f"could not judge the returned value: {type(e).__name__}: {e}",
                            output=out, seconds=secs)
                return
            self.record(index, "wrong" if v.fraction < 1 else "passed", v.message, fraction=v.fraction,
                        output=out, seconds=secs, images=v.images if detail else ())
            return
        if status == "timeout":
            self.record(index, "timeout", f"timed out after {self.timeout:g} s (infinite loop? too slow?)",
                        output=out, seconds=secs)
        elif status == "not_implemented":
            self.record(index, "not_implemented", "not implemented yet (raises NotImplementedError)",
                        output=_reported(header, out, detail), seconds=secs)
        elif status == "forbidden":
            self.record(index, "forbidden", "uses the jaxgfx library, which graded code may not call (it holds the "
                        "reference versions of the exercises): 0 points. Write it yourself.",
                        output=_reported(header, out, detail), seconds=secs)
        else:
            self.record(index, "error", "raised an error (the exception is shown with the printed output)",
                        output=_reported(header, out, detail), seconds=secs)

    # ---------------------------------------------------------------- the judge

    def _run_exports(self, spec: TestSpec, got) -> list:
        """Run each call's export in the judge on the grader's inputs; the outputs to compare."""
        if not isinstance(got, list) or len(got) != len(spec.calls):
            raise _ExportFailed(f"expected one export per call ({len(spec.calls)}), got {checks.describe_value(got)}")
        outs = []
        for c, g in zip(spec.calls, got, strict=True):
            if not isinstance(g, dict) or set(g) != {"export"}:
                raise _ExportFailed(f"expected an export, got {checks.describe_value(g)}")
            data = {"export": g["export"], "args": c["args"], "kwargs": c["kwargs"]}
            if spec.grad is not None:
                data["argnums"] = list(spec.grad["argnums"])
            if "cotangent" in c:
                data["cotangent"] = c["cotangent"]
            outs.append(self._judge_call(spec.mode, data))
        return outs

    def _judge_call(self, kind: str, data: dict):
        for attempt in (0, 1):
            if self._judge is None or self._judge.exit_status is not None:
                self._judge = self._start_proc()
                if self._judge is None:
                    raise _ExportFailed("the grader could not start its judge process")
            blobs: list = []
            nonce = secrets.token_hex(16)
            try:
                self._judge.req.send_bytes(_wire.encode(
                    {"op": "judge", "nonce": nonce, "kind": kind, "data": _wire.to_wire_tree(data, blobs)}, blobs))
                header, arrays = self._await(self._judge, nonce, "judge", self.timeout + 10.0)
            except _Dead as e:
                self._judge.end()
                self._judge = None
                if attempt:
                    raise _ExportFailed(f"running the exported function failed: {e}") from None
                continue
            if header["status"] != "ok":
                raise _ExportFailed(f"the function traced and exported, but running the export failed: "
                                    f"{header.get('message', header['status'])}")
            return _wire.tree_from_wire(header["outputs"], arrays)
        raise _ExportFailed("the judge process failed")

    def _await(self, proc: _sandbox.Supervised, nonce: str, op: str, timeout: float) -> tuple[dict, list]:
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise _Dead(f"no answer in {timeout:g} s")
            ready = mpc.wait([proc.rep, proc], timeout=left)
            if proc.rep in ready:
                try:
                    header, arrays = _wire.decode(proc.rep.recv_bytes(_wire.MAX_MESSAGE))
                except (EOFError, OSError, _wire.WireError) as e:
                    raise _Dead(str(e) or type(e).__name__) from None
                if header.get("nonce") != nonce:
                    raise _Dead("an answer to another request")
                why = _check_reply(op, header)
                if why:
                    raise _Dead(f"a malformed answer ({why})")
                return header, arrays
            if proc in ready:
                msg = proc.line(1.0)
                if msg is None or "exit" in msg:
                    raise _Dead(_exit_message(proc.exit_status, self.memory_mb))

    def _start_proc(self) -> _sandbox.Supervised | None:
        try:
            proc = _sandbox.Supervised(self.runtime, self.iso)
        except (_sandbox.ProtocolError, OSError) as e:
            self.notes.append(f"a worker could not be started: {e}")
            return None
        nonce = secrets.token_hex(16)
        try:
            proc.req.send_bytes(_wire.encode({"op": "config", "nonce": nonce, "output_cap": self.output_cap,
                                              "memory_mb": self.memory_mb, "timeout": self.timeout}))
            self._await(proc, nonce, "config", 120.0)
        except (_Dead, OSError) as e:
            proc.end()
            self.notes.append(f"a worker did not start: {e}")
            return None
        return proc

    def close(self) -> None:
        if self._judge is not None:
            self._judge.end()
            self._judge = None

    # ---------------------------------------------------------------- workers

    def fail_remaining(self, w: _Worker, reason: str, message: str, module: str | None = None,
                       output: str = "") -> None:
        """Fail the worker's remaining tests (of one module, or all)."""
        keep = []
        for i, spec in w.tests:
            if module is None or spec.module == module:
                if i not in self.results:
                    self.record(i, reason, message, output=output)
            else:
                keep.append((i, spec))
        w.tests = keep

    def _send(self, w: _Worker, op: str, header: dict, blobs=(), **info) -> None:
        nonce = secrets.token_hex(16)  # drawn now: the worker cannot know it before it is asked
        w.pending = {"op": op, "nonce": nonce, "deadline": time.monotonic() + self.timeout + 5.0, **info}
        w.proc.req.send_bytes(_wire.encode({"op": op, "nonce": nonce, **header}, list(blobs)))

    def next_request(self, w: _Worker) -> None:
        w.tests = [(i, s) for i, s in w.tests if i not in self.results]
        if not w.tests:
            self._send(w, "bye", {})
            return
        i, spec = w.tests[0]
        # No worker gets a hidden test while any public test of the grade is unfinished: workers
        # run side by side, and one that has seen hidden inputs could pass them (through any state
        # two processes share, a lock on a file both can read among them) to a worker still running
        # a public test, whose output the student sees right away.
        w.held = spec.set != "public" and self._public_left()
        if w.held:
            w.pending = None
            return
        if spec.module not in w.imported:
            path = self.submission_copy[spec.module]
            self._send(w, "import", {"module": spec.module, "path": str(path)}, module=spec.module)
            return
        blobs: list = []
        tree = _wire.to_wire_tree(worker_view(spec), blobs)
        self._send(w, "test", {"test": tree}, blobs, index=i)

    def _public_left(self) -> bool:
        return any(s.set == "public" and i not in self.results for i, s in enumerate(self.tests))

    def violation(self, w: _Worker, why: str) -> None:
        """The worker sent what was not asked for: the outstanding test is an error, the worker goes."""
        p = w.pending or {}
        msg = (f"the worker sent a message the grader did not ask for ({why}); only the outputs of the "
               "test being run are accepted: 0 points")
        if "index" in p:
            self.record(p["index"], "error", msg)
            w.progressed = True
        elif "module" in p:
            self.fail_remaining(w, "error", msg, module=p["module"])
            w.progressed = True

    def accept(self, w: _Worker, header: dict, arrays: list) -> bool:
        """One reply; False when the worker must go (finished, or broke the protocol)."""
        p = w.pending
        nonce = header.get("nonce")
        if p is None or nonce != p["nonce"]:
            if isinstance(nonce, str) and nonce in w.answered:
                # A second reply to a request already answered: the test it answered is an error
                # (whichever of the two came from the submission). The outstanding request is not
                # the submission's doing: a fresh worker runs it again.
                if w.answered[nonce] is not None:
                    self.record(w.answered[nonce], "error", "the worker sent a second reply for this test "
                                "(only the outputs of the test being run are accepted): 0 points")
                else:
                    self.violation(w, "a second reply")
                w.progressed = True
                return False
            self.violation(w, "a reply to no outstanding request")
            return False
        why = _check_reply(p["op"], header)
        if why:
            self.violation(w, f"a malformed reply: {why}")
            return False
        w.pending = None
        w.answered[nonce] = p.get("index")
        op = p["op"]
        if op == "bye":
            self.cpu_seconds += float(header["cpu_seconds"])
            return False
        if op == "import":
            module = p["module"]
            self.sweep(w)
            text = str(header.get("stdout", ""))[:self.output_cap]
            if header["event"] == "import_error":
                text = _reported(header, text, True)
                if header.get("status") == "forbidden":
                    for i, spec in w.tests:
                        if spec.module == module:
                            self.record(i, "forbidden", "importing the module uses the jaxgfx library, which graded "
                                        "code may not call: 0 points", output=text)
                    w.tests = [(i, s) for i, s in w.tests if s.module != module]
                elif header.get("status") == "timeout":
                    self.fail_remaining(w, "timeout", f"importing the module timed out after {self.timeout:g} s",
                                        module=module, output=text)
                else:
                    self.fail_remaining(w, "error", "the module could not be imported (the exception is shown with "
                                        "the printed output)", module=module, output=text)
                w.progressed = True
            else:
                w.imported.add(module)
                if text:
                    w.import_output[module] = text
            self._mark_time(module)
        elif op == "test":
            i = p["index"]
            self.sweep(w)
            spec = self.tests[i]
            self.judge(i, header, arrays, self._output(w, spec, header))
            self._mark_time(spec.module)
            w.progressed = True
        if w.proc.exit_status is not None:
            return False
        self.next_request(w)
        return True

    def sweep(self, w: _Worker) -> None:
        try:
            w.proc.sweep()
        except _sandbox.ProtocolError:
            pass

    def _mark_time(self, module: str) -> None:
        now = time.perf_counter()
        t0 = self._marks.get(module)
        if t0 is not None:
            self.module_seconds[module] = self.module_seconds.get(module, 0.0) + now - t0
        self._marks[module] = now

    def on_death(self, w: _Worker, reason: str, message: str) -> None:
        """The worker died or was killed: charge the running test (or the module being
        imported); the caller starts a worker for the rest."""
        p = w.pending or {}
        if "index" in p:
            if p["index"] not in self.results:
                self.record(p["index"], reason, message)
            w.progressed = True
        elif "module" in p:
            self.fail_remaining(w, reason, f"{message} while importing the module", module=p["module"])
            w.progressed = True
        if not w.progressed:
            w.restarts_without_progress += 1
        if w.restarts_without_progress >= 2:
            self.fail_remaining(w, reason, message)

    def stop(self, w: _Worker) -> int | None:
        status = w.proc.end() if w.proc is not None else None
        w.proc = None
        w.pending = None
        w.imported = set()
        return status

    def run(self, workers: list[_Worker], jobs: int) -> None:
        self._marks: dict[str, float] = {}
        queue = [w for w in workers if w.tests]
        active: list[_Worker] = []
        try:
            while queue or active:
                # A held worker waits idle: it does not take the place of one with public tests.
                while queue and sum(not w.held for w in active) < jobs:
                    w = queue.pop(0)
                    w.progressed = False
                    w.proc = self._start_proc()
                    if w.proc is None:
                        self.fail_remaining(w, "crash", "the worker process could not be started")
                        continue
                    for m in w.modules:
                        self._marks[m] = time.perf_counter()
                    active.append(w)
                    self.next_request(w)
                if not active:
                    continue
                if any(w.held for w in active) and (not self._public_left() or (
                        not queue and all(w.held for w in active))):
                    for w in active:
                        if w.held:
                            self.next_request(w)
                now = time.monotonic()
                deadlines = [w.pending["deadline"] for w in active if w.pending is not None]
                wait_for = max(0.0, min(deadlines) - now) if deadlines else 0.2
                handles = [w.proc.rep for w in active] + [w.proc for w in active]
                ready = mpc.wait(handles, timeout=min(wait_for, 5.0))
                for w in list(active):
                    keep = True
                    if w.proc.rep in ready:
                        try:
                            header, arrays = _wire.decode(w.proc.rep.recv_bytes(_wire.MAX_MESSAGE))
                            keep = self.accept(w, header, arrays)
                        except EOFError:
                            w.proc.line(2.0)
                            self.on_death(w, "crash", _exit_message(w.proc.exit_status, self.memory_mb))
                            keep = False
                        except (OSError, _wire.WireError) as e:
                            self.violation(w, f"an unreadable reply: {e}")
                            keep = False
                        except Exception as e:  # noqa: BLE001 - whatever a reply does, the grade goes on
                            self.violation(w, f"{type(e).__name__}: {e}")
                            keep = False
                    elif w.proc in ready:
                        w.proc.line(1.0)
                        if w.proc.exit_status is not None or w.proc.sup.poll() is not None:
                            # Replies sent just before the exit are still in the pipe.
                            try:
                                while keep and w.proc.rep.poll():
                                    header, arrays = _wire.decode(w.proc.rep.recv_bytes(_wire.MAX_MESSAGE))
                                    keep = self.accept(w, header, arrays)
                            except (EOFError, OSError, _wire.WireError):
                                pass
                            if w.pending is not None and w.pending["op"] != "bye":
                                self.on_death(w, "crash", _exit_message(w.proc.exit_status, self.memory_mb))
                            keep = False
                    elif w.pending is not None and time.monotonic() > w.pending["deadline"]:
                        self.on_death(w, "timeout", f"timed out after {self.timeout:g} s (the process was "
                                      "killed: it did not respond to the alarm)")
                        keep = False
                    if not keep:
                        self.stop(w)
                        active.remove(w)
                        w.tests = [(i, s) for i, s in w.tests if i not in self.results]
                        if w.tests:
                            queue.insert(0, w)
        finally:
            for w in active:
                self.stop(w)
            self.close()


def _reported(header: dict, printed: str, traceback: bool) -> str:
    """The output of a failed test: the exception the worker reported (text of the submission's
    making, so never part of the grader's message) and then what the test printed."""
    text = str(header.get("message", ""))[:2000]
    if traceback and header.get("traceback"):
        text += "\n" + str(header["traceback"])[:4000]
    text = text.strip()
    if not text:
        return printed
    return f"[raised]\n{text}" + (f"\n[printed]\n{printed}" if printed else "")


class _Dead(Exception):
    """A judge or a starting worker died, hung or broke the protocol."""


class _ExportFailed(Exception):
    """The test's export could not be run (the message says why)."""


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
        # Every public test before any hidden one: a hidden test's inputs reach the submission only
        # once everything a student sees right away (the public tests' output) is produced. Within
        # a set, the tests judged on an export run first: their inputs are those of the function's
        # value tests, so a worker that had already seen those inputs could export a lookup table of
        # answers it computed without tracing, instead of a program.
        tests = sorted((t for m in g for t in by_module[m]),
                       key=lambda t: (t[1].set != "public", t[1].mode not in _EXPORT_MODES, t[0]))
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
    hide: list[str | Path] = (),
) -> GradeResult:
    """Grade the exercise modules in ``submission`` (a folder, or one ``NN_topic.py``) on ``tests``.

    Modules missing from the folder score 0 on their tests ("file not found"); symbolic links,
    devices and fifos are refused unread. Every test gets a result, whatever the submission does.
    With ``group_modules`` the modules are dealt out to ``jobs`` workers (each runs its modules one
    after the other, paying JAX's warm-up once); otherwise each module gets a worker of its own.
    ``hide`` adds folders the workers must not see (a hidden set, a results folder). When this
    returns, every process the submission started is gone.
    """
    t0 = time.perf_counter()
    sub = Path(os.path.abspath(submission))
    if not sub.exists() and not sub.is_symlink():
        raise FileNotFoundError(f"submission {submission!s} does not exist")
    files = module_files(sub)
    fb = Path(feedback_dir) if feedback_dir is not None else None
    runtime = _sandbox.build_runtime()
    adopter = _sandbox.Adopter()
    try:
        iso = _sandbox.plan(runtime, drop_user=drop_user,
                            hide=[str(sub if sub.is_dir() else sub.parent), *(str(h) for h in hide)])
        path_map: dict[str, str] = {}
        grade_run = _GradeRun(tests, timeout=timeout, memory_mb=memory_mb, output_cap=output_cap,
                           feedback_dir=fb, detail_hidden=detail_hidden, runtime=runtime, iso=iso,
                           on_result=on_result, path_map=path_map)
        grade_run.submission_copy = {}
        by_module: dict[str, list[tuple[int, TestSpec]]] = {}
        sources: dict[str, str | None] = {}
        for i, spec in enumerate(tests):
            path = files.get(spec.module)
            if path is None:
                grade_run.record(i, "missing", f"{spec.module}.py not found in {sub}")
                continue
            if spec.module not in sources:
                why = refused(path)
                if why is None:
                    try:
                        sources[spec.module] = _read_source(path)
                    except OSError as e:
                        why = f"could not read {path.name}: {e.strerror}"
                if why is not None:
                    sources[spec.module] = None
                    grade_run.notes.append(why)
                else:
                    q = runtime / "submission" / f"{spec.module}.py"
                    q.write_text(sources[spec.module], encoding="utf-8")
                    os.chmod(q, 0o644)
                    grade_run.submission_copy[spec.module] = q
                    path_map[str(q)] = str(path)
            if sources[spec.module] is None:
                grade_run.record(i, "error", refused(path) or f"could not read {path.name}")
                continue
            used = _integrity.forbidden_uses(sources[spec.module], spec.forbid, function=spec.function)
            if used:
                grade_run.record(i, "forbidden", f"uses {', '.join(used)}, the library's own version of what this "
                               "exercise asks you to write: 0 points. Write it yourself (the static check found it "
                               "in the source).")
                continue
            by_module.setdefault(spec.module, []).append((i, spec))
        n_jobs = max(1, int(jobs or os.cpu_count() or 1))
        workers = _group(by_module, files, n_jobs if group_modules else len(by_module))
        grade_run.run(workers, n_jobs)
    finally:
        killed = adopter.finish()
        shutil.rmtree(runtime, ignore_errors=True)
    if killed:
        grade_run.notes.append(f"{killed} processes of the submission outlived their supervisor and were killed")
    for i in range(len(tests)):
        if i not in grade_run.results:  # defensive: every test gets a row
            grade_run.record(i, "error", "internal: the grader lost this test's result")
    results = [grade_run.results[i] for i in range(len(tests))]
    return GradeResult(submission=str(sub), results=results, seconds=time.perf_counter() - t0,
                       module_seconds={k: round(v, 3) for k, v in grade_run.module_seconds.items()},
                       worker_cpu_seconds=round(grade_run.cpu_seconds, 3), notes=grade_run.notes)
