"""The persistent compilation cache jaxgfx turns on for its users.

Compiling a renderer takes seconds; loading the compiled program from disk takes milliseconds.
JAX can keep compiled programs in a folder (its persistent compilation cache) but leaves it off
until told where. ``enable()`` tells it, once per process, on the first ``render`` or ``fit`` call
and at the start of the command line, never at import time:

- where: ``$JAXGFX_CACHE_DIR``, else ``$XDG_CACHE_HOME/jaxgfx/xla``, else ``~/.cache/jaxgfx/xla``,
  in a sub-folder named after the jaxgfx, jax and jaxlib versions and the CPU (compiled CPU code
  uses the instructions of the machine that compiled it, and a home folder may be shared by
  machines of several kinds), so an upgrade starts an empty folder instead of reading stale entries;
- bounded: JAX's own least-recently-used eviction at ``$JAXGFX_CACHE_MAX_MB`` megabytes (default
  1024), which also takes a file lock around every read and write, so processes sharing the folder
  never read a half-written entry; folders of other versions unused for 30 days are removed;
- opt-out: ``JAXGFX_CACHE=0`` in the environment before the first render;
- beside the compiled programs, in ``exported/``, the traced render programs of
  :mod:`jaxgfx._exported` (bounded on their own), so a second process need not trace either;
- never over the user's choice: a cache folder already configured for JAX
  (``JAX_COMPILATION_CACHE_DIR`` or ``jax.config.update("jax_compilation_cache_dir", ...)``), the
  cache switched off (``jax_enable_compilation_cache``) or thresholds the user set are left alone.

The cache changes how fast a program starts, never what it computes: an entry is keyed by the
program's fingerprint, the XLA flags and the jaxlib version, and JAX falls back to compiling when
an entry cannot be read.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import platform
import re
import shutil
import threading
import time
from pathlib import Path

__all__ = ["CacheState", "base_dir", "clear", "enable", "exported_count", "folder_stats", "plan",
           "version_folder_name"]

ENV_SWITCH = "JAXGFX_CACHE"
ENV_DIR = "JAXGFX_CACHE_DIR"
ENV_MAX_MB = "JAXGFX_CACHE_MAX_MB"
DEFAULT_MAX_MB = 1024
# Entries of JAX's cache and its eviction bookkeeping (jax/_src/lru_cache.py).
_ENTRY_SUFFIX = "-cache"
_ATIME_SUFFIX = "-atime"
_LOCK_NAME = ".lockfile"
_MARKER_NAME = "last-used"
# A version folder nobody has opened for this long belongs to an old install.
_STALE_SECONDS = 30 * 24 * 3600
# Programs that compile faster than this are not worth a file. JAX's default (1 s) skips the many
# small programs a process compiles around a render or a fit step (array conversions, the key's
# seed, a fit's bookkeeping), which add up; reading a small entry back is far cheaper than
# compiling it (docs/cache.md has the measurement).
MIN_COMPILE_TIME_SECS = 0.01
_FOLDER_PATTERN = re.compile(r"^jaxgfx-.+_jax-.+_jaxlib-.+$")
_OFF_VALUES = ("0", "false", "no", "off")


@dataclasses.dataclass(frozen=True)
class CacheState:
    """What ``enable`` did or would do in this process.

    ``enabled`` says whether jaxgfx's folder is JAX's cache; ``directory`` is the folder compiled
    programs go to (jaxgfx's, or the user's own when ``owner == "user"``, or ``None``);
    ``reason`` says why, in words for ``jaxgfx cache info``.
    """

    enabled: bool
    directory: Path | None
    owner: str  # "jaxgfx", "user" (JAX configured by the user) or "off"
    reason: str
    max_bytes: int | None = None


_lock = threading.Lock()
_state: CacheState | None = None


def base_dir(environ=None) -> Path:
    """The folder that holds jaxgfx's version folders (``$JAXGFX_CACHE_DIR`` or the user cache)."""
    env = os.environ if environ is None else environ
    if env.get(ENV_DIR):
        return Path(env[ENV_DIR]).expanduser()
    xdg = env.get("XDG_CACHE_HOME")
    root = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return root / "jaxgfx" / "xla"


def _cpu_tag() -> str:
    """Architecture plus a short hash of the CPU's feature flags (Linux), else of its name."""
    flags = ""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith(("flags", "Features")):
                    flags = " ".join(sorted(line.split(":", 1)[1].split()))
                    break
    except OSError:
        pass
    flags = flags or platform.processor() or platform.machine()
    return f"{platform.machine() or 'cpu'}-{hashlib.sha256(flags.encode()).hexdigest()[:8]}"


def version_folder_name() -> str:
    """``jaxgfx-V_jax-V_jaxlib-V_ARCH-CPUHASH``: one folder per install and kind of machine."""
    import jax
    import jaxlib

    from . import __version__

    return f"jaxgfx-{__version__}_jax-{jax.__version__}_jaxlib-{jaxlib.__version__}_{_cpu_tag()}"


def _max_bytes(env) -> int:
    raw = env.get(ENV_MAX_MB, "")
    if not raw:
        return DEFAULT_MAX_MB * 1024 * 1024
    try:
        mb = float(raw)
    except ValueError:
        raise ValueError(f"{ENV_MAX_MB}: expected a number of megabytes, got {raw!r}; "
                         f"unset it for the default of {DEFAULT_MAX_MB}") from None
    if not mb > 0:
        raise ValueError(f"{ENV_MAX_MB}: expected a positive number of megabytes, got {raw!r}; "
                         f"to switch the cache off set {ENV_SWITCH}=0")
    return int(mb * 1024 * 1024)


def plan(environ=None) -> CacheState:
    """What ``enable`` would do now, without changing anything (``jaxgfx cache info`` uses it)."""
    import jax

    env = os.environ if environ is None else environ
    max_bytes = _max_bytes(env)  # a bad value is reported even where it is not used
    if env.get(ENV_SWITCH, "").strip().lower() in _OFF_VALUES:
        return CacheState(False, None, "off", f"switched off by {ENV_SWITCH}={env[ENV_SWITCH]}")
    if not jax.config.jax_enable_compilation_cache:
        return CacheState(False, None, "off", "switched off in JAX's configuration "
                          "(jax_enable_compilation_cache is False)")
    user_dir = jax.config.jax_compilation_cache_dir
    if user_dir:
        if _state is not None and _state.owner == "jaxgfx" and Path(user_dir) == _state.directory:
            return _state
        return CacheState(False, Path(user_dir), "user",
                          "JAX's cache folder is set by the user (JAX_COMPILATION_CACHE_DIR or "
                          "jax_compilation_cache_dir); jaxgfx leaves it alone")
    try:
        import filelock  # noqa: F401
        reason = f"on ({ENV_SWITCH}=0 turns it off)"
    except ImportError:
        # Without filelock JAX neither bounds nor locks the folder: pruned here at each start.
        reason = "on, without the filelock package: pruned at start, reads and writes unlocked"
    return CacheState(True, base_dir(env) / version_folder_name(), "jaxgfx", reason, max_bytes)


def _file_lock(directory: Path):
    """JAX's own lock on the folder (the same file its reads and writes take), or None."""
    try:
        import filelock
    except ImportError:
        return None
    return filelock.FileLock(str(directory / _LOCK_NAME), timeout=10)


def _tidy(directory: Path, max_bytes: int) -> None:
    """Make the folder fit JAX's eviction: every entry has its access-time file, total under the bound.

    JAX's eviction reads an ``-atime`` file for every entry and fails on a missing one; entries
    written without eviction (an older jaxgfx, a copied folder, the fallback without ``filelock``)
    get one dated by the entry's modification time. Over the bound (the bound lowered since, or the
    fallback, which JAX does not bound), the least recently used entries go first.
    """
    entries = []
    for p in directory.glob(f"*{_ENTRY_SUFFIX}"):
        try:
            st = p.stat()
        except FileNotFoundError:  # removed by another process meanwhile
            continue
        key = p.name[: -len(_ENTRY_SUFFIX)]
        atime_path = directory / f"{key}{_ATIME_SUFFIX}"
        try:
            stamp = int.from_bytes(atime_path.read_bytes(), "little")
        except (FileNotFoundError, ValueError):
            stamp = int(st.st_mtime * 1e9)
            atime_path.write_bytes(stamp.to_bytes(8, "little"))
        entries.append((stamp, p, atime_path, st.st_size))
    total = sum(e[3] for e in entries)
    for _stamp, p, atime_path, size in sorted(entries):
        if total <= max_bytes:
            break
        p.unlink(missing_ok=True)
        atime_path.unlink(missing_ok=True)
        total -= size


def _remove_stale_siblings(directory: Path) -> None:
    now = time.time()
    for sib in directory.parent.iterdir():
        if sib == directory or not sib.is_dir() or not _FOLDER_PATTERN.match(sib.name):
            continue
        marker = sib / _MARKER_NAME
        try:
            last = marker.stat().st_mtime if marker.exists() else sib.stat().st_mtime
        except FileNotFoundError:
            continue
        if now - last > _STALE_SECONDS:
            shutil.rmtree(sib, ignore_errors=True)


def enable() -> CacheState:
    """Turn on jaxgfx's persistent compilation cache in this process (once; later calls are free).

    Returns what was done (see ``CacheState``). Never raises for an unusable folder (read-only
    home, full disk): the cache stays off and ``reason`` says why. A bad ``JAXGFX_CACHE_MAX_MB`` is
    a ``ValueError``.
    """
    global _state
    if _state is not None:
        return _state
    with _lock:
        if _state is not None:
            return _state
        state = plan()
        if state.owner != "jaxgfx":
            _state = state
            return _state
        import jax

        directory = state.directory
        try:
            directory.mkdir(parents=True, exist_ok=True)
            (directory / _MARKER_NAME).touch()
            lock = _file_lock(directory)
            bounded = lock is not None
            if bounded:
                with lock:
                    _tidy(directory, state.max_bytes)
            else:
                _tidy(directory, state.max_bytes)
            _remove_stale_siblings(directory)
        except OSError as e:
            _state = CacheState(False, None, "off", f"cannot use {directory}: {e}")
            return _state
        # Thresholds the user set (environment or jax.config) stay; the defaults are replaced.
        if ("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ
                and jax.config.jax_persistent_cache_min_compile_time_secs == 1.0):
            jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_TIME_SECS)
        if bounded and "JAX_COMPILATION_CACHE_MAX_SIZE" not in os.environ \
                and jax.config.jax_compilation_cache_max_size == -1:
            jax.config.update("jax_compilation_cache_max_size", state.max_bytes)
        jax.config.update("jax_compilation_cache_dir", str(directory))
        _state = state
        return _state


def folder_stats(directory: Path) -> tuple[int, int]:
    """``(entries, bytes)`` of a cache folder: compiled programs and every file below it."""
    entries = total = 0
    if not directory.is_dir():
        return 0, 0
    for root, _dirs, files in os.walk(directory):
        for name in files:
            try:
                total += os.stat(os.path.join(root, name)).st_size
            except FileNotFoundError:
                continue
            entries += name.endswith(_ENTRY_SUFFIX)
    return entries, total


def exported_count(directory: Path) -> int:
    """Exported render programs (``jaxgfx._exported``) kept in a version folder."""
    from . import _exported

    sub = directory / _exported.FOLDER
    return sum(1 for _ in sub.glob(f"*{_exported.SUFFIX}")) if sub.is_dir() else 0


def version_folders(environ=None) -> list[Path]:
    """jaxgfx's version folders under ``base_dir`` (this install's and older ones)."""
    base = base_dir(environ)
    if not base.is_dir():
        return []
    return sorted(p for p in base.iterdir() if p.is_dir() and _FOLDER_PATTERN.match(p.name))


def clear(environ=None) -> list[Path]:
    """Remove every jaxgfx version folder under ``base_dir``; returns the folders removed.

    Only folders named like jaxgfx's are touched, so a ``JAXGFX_CACHE_DIR`` pointed at a folder
    with other content loses nothing else. Each folder is emptied under JAX's lock (a process
    rendering meanwhile compiles again instead of reading a half-removed entry).
    """
    removed = []
    for folder in version_folders(environ):
        lock = _file_lock(folder)
        if lock is not None:
            with lock:
                for p in folder.iterdir():
                    if p.name == _LOCK_NAME:
                        continue
                    shutil.rmtree(p) if p.is_dir() else p.unlink(missing_ok=True)
        shutil.rmtree(folder, ignore_errors=True)
        removed.append(folder)
    return removed


def _human(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n} B"  # pragma: no cover


def main(argv: list[str] | None = None) -> int:
    """``jaxgfx cache info`` and ``jaxgfx cache clear``."""
    import argparse
    import json
    import sys

    parser = argparse.ArgumentParser(prog="jaxgfx cache", description="jaxgfx's persistent compilation cache")
    sub = parser.add_subparsers(dest="action", required=True)
    p = sub.add_parser("info", help="where the cache is, its size, entry count, and whether it is on")
    p.add_argument("--json", action="store_true")
    sub.add_parser("clear", help="remove every compiled program jaxgfx has kept (all versions)")
    args = parser.parse_args(argv)
    try:
        state = plan()
    except ValueError as e:
        print(f"jaxgfx cache: {e}", file=sys.stderr)
        return 2
    if args.action == "clear":
        removed = clear()
        for folder in removed:
            print(f"removed {folder}")
        if not removed:
            print(f"nothing to remove under {base_dir()}")
        if state.owner == "user":
            print(f"JAX's own cache folder {state.directory} (set by the user) was left alone")
        return 0
    folder = state.directory if state.directory is not None else base_dir() / version_folder_name()
    entries, size = folder_stats(folder)
    exported = exported_count(folder)
    others = [f for f in version_folders() if f != folder]
    other_bytes = sum(folder_stats(f)[1] for f in others)
    info = {
        "enabled": state.enabled,
        "status": state.reason,
        "directory": str(folder),
        "entries": entries,
        "exported_programs": exported,
        "bytes": size,
        "max_bytes": state.max_bytes,
        "other_version_folders": len(others),
        "other_version_bytes": other_bytes,
    }
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    status = state.reason if state.owner != "off" else f"off: {state.reason}"
    print(f"   status: {status}")
    print(f"directory: {folder}")
    print(f"  entries: {entries} compiled programs, {exported} exported (traced) programs, "
          f"{_human(size)}" + (f" (bound {_human(state.max_bytes)})" if state.max_bytes else ""))
    if others:
        print(f"    older: {len(others)} folders of other versions, {_human(other_bytes)} "
              "(jaxgfx cache clear removes them)")
    return 0
