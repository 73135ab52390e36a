"""Comparisons the grader makes in its own process between a submission's outputs and the
references. Each check kind takes the test's ``check`` parameters, the expected value per call
and what the worker returned per call, and says how much of the test passed and why not.

Messages say what was expected and what came: shape, dtype, the largest error and where, a few
values. Hidden tests (``detail=False``) report the kind of failure without values.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["Verdict", "evaluate", "CHECKS", "describe_value"]


@dataclasses.dataclass
class Verdict:
    fraction: float  # of the test's points earned, in [0, 1]
    message: str
    images: list[tuple[str, np.ndarray, np.ndarray]] = dataclasses.field(default_factory=list)


class Mismatch(Exception):
    def __init__(self, message: str, image: tuple[np.ndarray, np.ndarray] | None = None):
        super().__init__(message)
        self.message = message
        self.image = image


def _fmt_num(x: Any) -> str:
    if isinstance(x, (bool, np.bool_)):
        return str(bool(x))
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    try:
        return f"{float(x):.6g}"
    except (TypeError, ValueError):
        return repr(x)


def _fmt_values(a: np.ndarray, n: int = 6) -> str:
    flat = np.asarray(a).ravel()
    body = ", ".join(_fmt_num(v) for v in flat[:n])
    return "[" + body + (", ..." if flat.size > n else "") + "]"


def _fmt_whole(a: np.ndarray) -> str:
    """A small array in its shape (rows on their own lines), so a transposed matrix shows as one."""
    a = np.asarray(a)
    if a.dtype.kind == "f":
        a = a.astype(np.float64)
    text = np.array2string(a, precision=6, separator=", ", suppress_small=False, max_line_width=100)
    return text.replace("\n", "\n             ")


def _show_both(e: np.ndarray, x: np.ndarray) -> str:
    return f"\n    expected {_fmt_whole(e)}\n    got      {_fmt_whole(x)}"


SMALL = 16  # arrays of at most this many entries are shown whole in failure messages


def describe_value(x: Any) -> str:
    """Short description of a value: arrays by shape and dtype, others by type."""
    if isinstance(x, np.ndarray):
        return f"array of shape {x.shape} and dtype {x.dtype}"
    if isinstance(x, (tuple, list)):
        return f"{type(x).__name__} of {len(x)} items"
    if isinstance(x, dict):
        return f"dict with keys {sorted(x)}"
    if isinstance(x, frozenset):
        return f"set {sorted(x)}"
    return f"{type(x).__name__} {x!r}"[:200]


_KINDS = {"float": "f", "int": "iu", "bool": "b"}


def _as_array(got: Any, where: str) -> np.ndarray:
    if isinstance(got, (np.ndarray, np.generic)):
        return np.asarray(got)
    if isinstance(got, (bool, int, float)) and not isinstance(got, str):
        return np.asarray(got)
    raise Mismatch(f"{where}expected an array, got {describe_value(got)}")


def _compare_array(exp: np.ndarray, got: Any, p: dict, where: str, detail: bool) -> None:
    g = _as_array(got, where)
    if g.shape != exp.shape:
        raise Mismatch(f"{where}expected shape {exp.shape}, got shape {g.shape}")
    family = p.get("dtype") or ("bool" if exp.dtype.kind == "b" else "int" if exp.dtype.kind in "iu" else "float")
    if g.dtype.kind not in _KINDS[family]:
        raise Mismatch(f"{where}expected a {family} array (like {exp.dtype if family != 'float' else 'float32'}), "
                       f"got dtype {g.dtype}")
    if family == "float" and g.dtype.itemsize < 4:
        raise Mismatch(f"{where}expected float32 or float64, got {g.dtype} (too few bits)")
    if family in ("int", "bool"):
        differ = np.asarray(g != exp)
        if np.any(differ):
            # (np.argwhere of a 0-d array has no rows, so count and locate separately)
            idx = tuple(int(i) for i in np.unravel_index(int(np.argmax(differ)), exp.shape)) if exp.ndim else ()
            msg = f"{where}{int(differ.sum())} of {exp.size} entries differ"
            if detail:
                msg += (f"; first at index {idx}: expected {_fmt_num(exp[idx])}, got {_fmt_num(g[idx])}")
                if 1 < exp.size <= SMALL:
                    msg += _show_both(exp, g)
            raise Mismatch(msg, (exp, g))
        return
    e = exp.astype(np.float64)
    x = g.astype(np.float64)
    nonfinite = ~np.isfinite(x) & np.isfinite(e)
    if np.any(nonfinite):
        idx = tuple(int(i) for i in np.argwhere(nonfinite)[0])
        kind = "NaN" if np.isnan(x[idx]) else "inf"
        msg = f"{where}{int(nonfinite.sum())} of {e.size} values are NaN or inf where a finite value is expected"
        if detail:
            msg += f" (first at index {idx}: {kind}, expected {_fmt_num(e[idx])})"
        raise Mismatch(msg, (exp, g))
    inf_e = ~np.isfinite(e)
    wrong_inf = inf_e & ~((x == e) | (np.isnan(e) & np.isnan(x)))
    if np.any(wrong_inf):
        idx = tuple(int(i) for i in np.argwhere(wrong_inf)[0])
        msg = f"{where}{int(wrong_inf.sum())} values should be {_fmt_num(e[idx])} (e.g. a miss or an empty pixel)"
        if detail:
            msg += f"; at index {idx} got {_fmt_num(x[idx])}"
        raise Mismatch(msg, (exp, g))
    atol, rtol = float(p.get("atol", 1e-5)), float(p.get("rtol", 0.0))
    fin = np.isfinite(e)
    err = np.where(fin, np.abs(x - e), 0.0)
    tol = atol + rtol * np.abs(np.where(fin, e, 0.0))
    bad = err > tol
    if np.any(bad):
        worst = np.unravel_index(int(np.argmax(np.where(bad, err - tol, -np.inf))), e.shape) if e.ndim else ()
        msg = (f"{where}{int(bad.sum())} of {e.size} values are outside the tolerance "
               f"(|got - expected| <= {atol:g}" + (f" + {rtol:g} |expected|" if rtol else "") + ")")
        if detail:
            first = tuple(int(i) for i in np.argwhere(bad)[0]) if e.ndim else ()
            worst_t = tuple(int(i) for i in worst)
            msg += (f"; largest error {float(err[worst]):.3g} at index {worst_t}: "
                    f"expected {_fmt_num(e[worst])}, got {_fmt_num(x[worst])}")
            if first != worst_t:
                msg += f"; first difference at index {first}: expected {_fmt_num(e[first])}, got {_fmt_num(x[first])}"
            if 1 < e.size <= SMALL:
                msg += _show_both(e, x)
            elif e.ndim >= 2 and e.size > SMALL:
                # Images and other big arrays: the whole element (pixel, row) at the worst index.
                sub = tuple(int(i) for i in worst[:-1])
                msg += (f"\n    at {sub}: expected {_fmt_values(e[sub])}, got {_fmt_values(x[sub])}; "
                        f"{int(bad.any(axis=-1).sum())} of {int(np.prod(e.shape[:-1]))} "
                        f"{'pixels' if e.ndim == 3 else 'rows'} differ")
        raise Mismatch(msg, (exp, g))


def _compare_tree(exp: Any, got: Any, p: dict, where: str, detail: bool) -> None:
    if isinstance(exp, (np.ndarray, np.generic)):
        _compare_array(np.asarray(exp), got, p, where, detail)
    elif isinstance(exp, (tuple, list)):
        if not isinstance(got, (tuple, list)):
            raise Mismatch(f"{where}expected a tuple of {len(exp)} items, got {describe_value(got)}")
        if len(got) != len(exp):
            raise Mismatch(f"{where}expected a tuple of {len(exp)} items, got {len(got)} items")
        names = p.get("outputs") or [f"item {i}" for i in range(len(exp))]
        for i, (e, g) in enumerate(zip(exp, got, strict=True)):
            _compare_tree(e, g, p, f"{where}{names[i] if i < len(names) else i}: ", detail)
    elif isinstance(exp, dict):
        if not isinstance(got, dict):
            raise Mismatch(f"{where}expected a dict with keys {sorted(exp)}, got {describe_value(got)}")
        missing = sorted(set(exp) - set(got))
        if missing:
            raise Mismatch(f"{where}missing keys {missing}")
        for k in exp:
            _compare_tree(exp[k], got[k], p, f"{where}{k}: ", detail)
    elif isinstance(exp, (bool, int, float)):
        _compare_array(np.asarray(exp), got, p, where, detail)
    else:
        if exp != got:
            raise Mismatch(f"{where}expected {exp!r}, got {got!r}" if detail else f"{where}wrong answer")


def _call_label(p: dict, i: int, n: int) -> str:
    labels = p.get("labels")
    if labels and i < len(labels):
        return f"[{labels[i]}] "
    return f"[call {i + 1} of {n}] " if n > 1 else ""


def _per_call(check_one: Callable[[Any, Any, int], None]):
    """Wrap a per-call comparison into a check kind with optional partial credit."""

    def run(p: dict, expected: list, got: list, detail: bool) -> Verdict:
        n = len(expected)
        if not isinstance(got, list) or len(got) != n:
            return Verdict(0.0, f"internal: expected {n} results, got {describe_value(got)}")
        fails, images = [], []
        sel = p.get("select")
        for i in range(n):
            try:
                g = got[i]
                if sel is not None:
                    if not isinstance(g, (tuple, list)) or len(g) <= int(sel):
                        raise Mismatch(f"expected a tuple of outputs ({', '.join(p.get('returns', []))}), "
                                       f"got {describe_value(g)}")
                    g = g[int(sel)]
                check_one(expected[i], g, i, p, detail)
            except Mismatch as m:
                fails.append(_call_label(p, i, n) + m.message)
                if m.image is not None and p.get("image"):
                    images.append((f"call{i + 1}", *m.image))
        if not fails:
            return Verdict(1.0, "")
        frac = (n - len(fails)) / n if p.get("partial") else 0.0
        head = f"{len(fails)} of {n} cases wrong. " if n > 1 else ""
        return Verdict(frac, head + "\n".join(fails[:3]) + ("\n..." if len(fails) > 3 else ""), images)

    return run


@_per_call
def _allclose(exp, got, i, p, detail):
    _compare_tree(exp, got, p, "", detail)


@_per_call
def _consistent(exp, got, i, p, detail):
    # exp is None: the submission is compared with itself (jit vs eager, vmap vs a loop, twice).
    if not isinstance(got, dict):
        raise Mismatch(f"internal: unexpected result {describe_value(got)}")
    q = dict(p, partial=False)
    if "jit" in got:
        try:
            _compare_tree_self(got["eager"], got["jit"], q)
        except Mismatch as m:
            raise Mismatch("under jax.jit the result differs from the eager call: " + m.message) from None
    elif "vmap" in got:
        loop = got["loop"]
        try:
            stacked = _stack(loop)
        except ValueError as e:
            raise Mismatch(f"outputs of single calls do not stack: {e}") from None
        try:
            _compare_tree_self(stacked, got["vmap"], q)
        except Mismatch as m:
            raise Mismatch("under jax.vmap the result differs from calling item by item: " + m.message) from None
    elif "first" in got:
        if got["mutated"]:
            raise Mismatch(f"the function changed its input argument(s) {got['mutated']} in place; "
                           "pure functions return new arrays")
        try:
            _compare_tree_self(got["first"], got["second"], dict(q, atol=0.0, rtol=0.0))
        except Mismatch as m:
            raise Mismatch("two calls with the same inputs gave different results (hidden state?): "
                           + m.message) from None


def _stack(items: list) -> Any:
    first = items[0]
    if isinstance(first, (tuple, list)):
        return tuple(_stack([it[k] for it in items]) for k in range(len(first)))
    if isinstance(first, dict):
        return {k: _stack([it[k] for it in items]) for k in first}
    return np.stack([np.asarray(it) for it in items])


def _compare_tree_self(ref: Any, got: Any, p: dict) -> None:
    if isinstance(ref, (tuple, list)):
        if not isinstance(got, (tuple, list)) or len(got) != len(ref):
            raise Mismatch(f"structure differs: {describe_value(ref)} vs {describe_value(got)}")
        for a, b in zip(ref, got, strict=True):
            _compare_tree_self(a, b, p)
        return
    if isinstance(ref, dict):
        if not isinstance(got, dict) or set(ref) != set(got):
            raise Mismatch("structure differs")
        for k in ref:
            _compare_tree_self(ref[k], got[k], p)
        return
    if isinstance(ref, np.ndarray) or isinstance(got, np.ndarray):
        a, b = np.asarray(ref), np.asarray(got)
        if a.shape != b.shape:
            raise Mismatch(f"shape {b.shape} instead of {a.shape}")
        if a.dtype.kind in "fc" or b.dtype.kind in "fc":
            a64, b64 = a.astype(np.float64), b.astype(np.float64)
            same = (a64 == b64) | (np.isnan(a64) & np.isnan(b64))
            close = np.abs(a64 - b64) <= float(p.get("atol", 0.0)) + float(p.get("rtol", 0.0)) * np.abs(a64)
            bad = ~(same | close)
        else:
            bad = a != b
        if np.any(bad):
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            raise Mismatch(f"{int(bad.sum())} values differ, e.g. at {idx}: {_fmt_num(a[idx])} vs {_fmt_num(b[idx])}")
        return
    if ref != got:
        raise Mismatch(f"{ref!r} vs {got!r}")


def _choice(p: dict, expected: list, got: list, detail: bool) -> Verdict:
    """Multiple choice / matching answers. Dicts earn credit per key when ``partial``."""
    exp, g = expected[0], got[0]
    norm = _normalise_answer
    if isinstance(exp, dict):
        if not isinstance(g, dict):
            return Verdict(0.0, f"expected a dict answering {sorted(exp)}, got {describe_value(g)}")
        wrong = [k for k in exp if norm(g.get(k)) != norm(exp[k])]
        if not wrong:
            return Verdict(1.0, "")
        frac = (len(exp) - len(wrong)) / len(exp) if p.get("partial", True) else 0.0
        return Verdict(frac, f"{len(wrong)} of {len(exp)} answers are wrong: {', '.join(wrong)}")
    if norm(g) == norm(exp):
        return Verdict(1.0, "")
    if isinstance(exp, frozenset) and isinstance(g, (frozenset, set, list, tuple)):
        gs = norm(g)
        missing, extra = len(exp - gs), len(gs - exp)
        return Verdict(0.0, f"not the right set of choices ({missing} missing, {extra} that should not be there)")
    return Verdict(0.0, f"wrong answer (got {describe_value(g)})")


def _normalise_answer(a: Any) -> Any:
    if isinstance(a, str):
        return a.strip().upper()
    if isinstance(a, (set, frozenset, list, tuple)) and all(isinstance(v, str) for v in a):
        return frozenset(v.strip().upper() for v in a)
    return a


def _key_count(p: dict, label: str, samples: np.ndarray) -> str | None:
    """Why the samples are not one per key the test drew (None when they are)."""
    want = p.get("count")
    k = samples.shape[0] if samples.ndim else 0
    if (want is not None and k != int(want)) or k < 2:
        return f"{label}expected one estimate per key ({want if want is not None else 'at least 2'}), got {k}"
    return None


def _ztest(p: dict, expected: list, got: list, detail: bool) -> Verdict:
    """Monte Carlo estimators: the mean over keys must agree with the analytic value.

    ``z = (mean - expected) / (s / sqrt(K))`` per component; |z| <= ``z_max`` passes. With
    ``z_max = 4.5`` a correct estimator fails with probability below 1e-5 per component, while
    K is chosen by each test so that its standard error is a small fraction of the value and a
    biased estimator (a missing cosine or pdf factor) lands many standard errors away.

    The z-test alone rewards noise: a guess with a huge spread has a huge standard error, so any
    mean is "within 4.5 of them". The standard error must therefore also stay below ``max_rel_se``
    of max(|expected|, 1): by default 10%, where the course's estimators stay below 1% with the
    keys each test draws (and a valid but noisier one, such as Russian roulette with survival 1/2
    in the furnace, near 5%). A guess drowned in noise then earns nothing unless its mean is within
    45% of the value; a builder may set a tighter ``max_rel_se`` for its test.
    """
    fails = []
    for i, (exp, g) in enumerate(zip(expected, got, strict=True)):
        label = _call_label(p, i, len(expected))
        s = np.asarray(g["samples"], np.float64)
        e = np.asarray(exp["mean"], np.float64)
        why = _key_count(p, label, s)
        if why:
            fails.append(why)
            continue
        if s.shape[1:] != e.shape:
            fails.append(f"{label}each key should give an estimate of shape {e.shape}, got {s.shape[1:]}")
            continue
        if not np.all(np.isfinite(s)):
            fails.append(f"{label}{int((~np.isfinite(s)).sum())} of {s.size} estimates are NaN or inf")
            continue
        k = s.shape[0]
        mean = s.mean(axis=0)
        se = s.std(axis=0, ddof=1) / math.sqrt(k)
        floor = float(p.get("se_floor", 1e-6)) * np.maximum(np.abs(e), 1.0)
        z = (mean - e) / np.maximum(se, floor)
        zmax = float(p.get("z_max", 4.5))
        if np.any(np.abs(z) > zmax):
            j = np.unravel_index(int(np.argmax(np.abs(z))), z.shape) if z.ndim else ()
            msg = (f"{label}the mean over {k} keys is {abs(float(z[j])):.1f} standard errors from the "
                   f"expected value (biased estimator?)")
            if detail:
                msg += f": mean {float(mean[j]):.5g} +- {float(se[j]):.2g}, expected {float(e[j]):.5g}"
            fails.append(msg)
        rel = float(p.get("max_rel_se", 0.10))
        cap = rel * np.maximum(np.abs(e), 1.0)
        if np.any(se > cap):
            j = np.unravel_index(int(np.argmax(se / cap)), se.shape) if se.ndim else ()
            fails.append(f"{label}the estimate is too noisy to judge: standard error {float(se[j]):.3g} over {k} "
                         f"keys, more than {rel:.0%} of the value (an unbiased estimator of this integral with "
                         f"the given samples stays far below that)")
        elif "max_se" in exp and np.any(se > np.asarray(exp["max_se"])):
            fails.append(f"{label}the estimate is too noisy: standard error {float(np.max(se)):.3g} over {k} "
                         f"keys, a correct estimator stays below {float(np.max(exp['max_se'])):.3g}")
        elif "std" in exp and "std_ratio" in p:
            # The spread over keys of the estimator asked for is known: an answer without it
            # (the closed form returned as the "estimate") or with a different one is another
            # computation. The sample std of K keys is within a few 1/sqrt(2K) of the true one.
            ratio = s.std(axis=0, ddof=1) / np.maximum(np.asarray(exp["std"], np.float64), 1e-30)
            r_max = float(p["std_ratio"])
            if np.any((ratio < 1 / r_max) | (ratio > r_max)):
                j = np.unravel_index(int(np.argmax(np.abs(np.log(np.maximum(ratio, 1e-30))))), ratio.shape) if ratio.ndim else ()
                fails.append(f"{label}the estimates vary over the {k} keys {float(ratio[j]):.3g} times as much as "
                             f"those of the estimator asked for (independent uniform directions, as many as "
                             f"n_samples): not that estimator")
    if fails:
        return Verdict(0.0, "\n".join(fails))
    return Verdict(1.0, "")


def _hemisphere(p: dict, expected: list, got: list, detail: bool) -> Verdict:
    """Direction samplers: unit length, in the hemisphere of ``normal``, and the moments of
    ``cos = w . n`` (uniform: E[cos] = 1/2, E[cos^2] = 1/3) judged by z-tests over keys. The
    components s, t along two tangents (any orthonormal pair: a uniform azimuth makes them
    rotation invariant) must have E[s] = E[t] = E[s t] = E[s cos] = E[t cos] = 0 and
    E[s^2] = E[t^2] = (1 - E[cos^2]) / 2: the cosine's moments alone pass a sampler whose azimuth
    reuses the cosine's random number, or covers half the circle. Moments do not pin down a
    distribution (four azimuths, or two polar angles, match them all), so the azimuth
    ``atan2(t, s)`` must also pass a Kolmogorov-Smirnov test against the uniform circle, and
    ``cos`` one against the CDF ``x^cos_power`` when the reference gives it (1: uniform)."""
    fails = []
    for i, (exp, g) in enumerate(zip(expected, got, strict=True)):
        label = _call_label(p, i, len(expected))
        w = np.asarray(g["samples"], np.float64)
        n = np.asarray(exp["normal"], np.float64)
        why = _key_count(p, label, w)
        if why:
            fails.append(why)
            continue
        if w.ndim != 2 or w.shape[1] != 3:
            fails.append(f"{label}each key should give one direction of shape (3,), got {w.shape[1:]}")
            continue
        if not np.all(np.isfinite(w)):
            fails.append(f"{label}some directions are NaN or inf")
            continue
        length = np.linalg.norm(w, axis=1)
        if np.max(np.abs(length - 1)) > float(p.get("unit_atol", 1e-5)):
            fails.append(f"{label}directions must be unit vectors; lengths range "
                         f"{length.min():.6g} to {length.max():.6g}")
            continue
        c = w @ n
        if np.min(c) < -float(p.get("unit_atol", 1e-5)):
            fails.append(f"{label}{int((c < 0).sum())} of {len(c)} directions point below the surface (w . n < 0)")
            continue
        k = len(c)
        a = np.eye(3)[0] if abs(n[0]) < 0.9 else np.eye(3)[1]
        t1 = a - (a @ n) * n
        t1 /= np.linalg.norm(t1)
        t2 = np.cross(n, t1)
        s1, s2 = w @ t1, w @ t2
        side = (1.0 - float(exp["mean_cos2"])) / 2
        moments = (("E[cos]", c, exp["mean_cos"]), ("E[cos^2]", c * c, exp["mean_cos2"]),
                   ("E[s]", s1, 0.0), ("E[t]", s2, 0.0), ("E[s^2]", s1 * s1, side), ("E[t^2]", s2 * s2, side),
                   ("E[s t]", s1 * s2, 0.0), ("E[s cos]", s1 * c, 0.0), ("E[t cos]", s2 * c, 0.0))
        for name, vals, target in moments:
            se = vals.std(ddof=1) / math.sqrt(k)
            z = (vals.mean() - float(target)) / max(se, 1e-12)
            if abs(z) > float(p.get("z_max", 4.5)):
                fails.append(f"{label}{name} = {vals.mean():.4f} +- {se:.2g} over {k} keys, expected "
                             f"{float(target):.4f} ({abs(z):.1f} standard errors): not the distribution asked for"
                             + (" (s, t: components along two tangents)" if name[2] in "st" else ""))
                break
        else:
            fails += _ks_fails(p, label, exp, c, s1, s2)
    return Verdict(0.0, "\n".join(fails)) if fails else Verdict(1.0, "")


def _ks_fails(p: dict, label: str, exp: dict, c: np.ndarray, s1: np.ndarray, s2: np.ndarray) -> list[str]:
    """The hemisphere check's Kolmogorov-Smirnov tests of the azimuth and (when the reference
    gives ``cos_power``) of ``cos``; the first failure, or none."""
    k = len(c)
    # sqrt(k) D above 2.5 has probability 2 exp(-2 2.5^2) = 7.5e-6 for the right distribution,
    # the same as |z| > 4.5; four equally likely azimuths give D = 1/4.
    ks_max = float(p.get("ks_max", 2.5))
    cdfs = [("the azimuth atan2(t, s)", (np.arctan2(s2, s1) + math.pi) / (2 * math.pi), "uniform on the circle")]
    if "cos_power" in exp:
        power = float(exp["cos_power"])
        cdfs.append(("cos", np.clip(c, 0.0, 1.0) ** power, f"with CDF x^{power:g}"))
    for name, u, want in cdfs:
        d = _ks_uniform(u)
        if math.sqrt(k) * d > ks_max:
            return [f"{label}{name} is not distributed {want}: Kolmogorov-Smirnov distance "
                    f"{d:.3f} over {k} keys (a correct sampler stays below {ks_max / math.sqrt(k):.3f})"]
    return []


def _ks_uniform(u: np.ndarray) -> float:
    """Kolmogorov-Smirnov distance of the samples ``u`` from the uniform distribution on [0, 1]."""
    x = np.sort(np.asarray(u, np.float64))
    k = len(x)
    i = np.arange(1, k + 1)
    return float(max(np.max(i / k - x), np.max(x - (i - 1) / k)))


@_per_call
def _finite(exp, got, i, p, detail):
    """Stability probes: the right shape and no NaN or inf anywhere (values are free)."""
    def walk(e, g, where):
        if isinstance(e, (tuple, list)):
            if not isinstance(g, (tuple, list)) or len(g) != len(e):
                raise Mismatch(f"{where}expected {describe_value(e)}, got {describe_value(g)}")
            for k, (a, b) in enumerate(zip(e, g, strict=True)):
                walk(a, b, f"{where}item {k}: ")
            return
        ga = _as_array(g, where)
        if ga.shape != np.asarray(e).shape:
            raise Mismatch(f"{where}expected shape {np.asarray(e).shape}, got {ga.shape}")
        allow_inf = p.get("allow_inf", False)
        bad = np.isnan(ga) if allow_inf else ~np.isfinite(ga)
        if np.any(bad):
            raise Mismatch(f"{where}{int(bad.sum())} of {ga.size} values are NaN"
                           + ("" if allow_inf else " or inf") + " at this degenerate input")
    walk(exp, got, "")


@_per_call
def _grads_ok(exp, got, i, p, detail):
    """check_grads on the grader's side: the export's values must be right, and its reverse-mode
    gradient must agree with finite differences of the export itself (float64)."""
    if not isinstance(got, dict) or set(got) != {"value", "grads"}:
        raise Mismatch(f"internal: unexpected result {describe_value(got)}")
    if exp is not None:
        _compare_tree(exp, got["value"], p, "values: ", detail)
    if got["grads"] != "ok":
        raise Mismatch(str(got["grads"]))


def _pure(p: dict, expected: list, got: list, detail: bool) -> Verdict:
    """Two calls in a row: both must give the expected values, and the inputs must be unchanged."""
    inputs = p.get("inputs") or [None] * len(expected)
    q = {k: v for k, v in p.items() if k != "inputs"}

    @_per_call
    def one(exp, g, i, pp, det):
        if not isinstance(g, dict) or set(g) != {"first", "second", "after"}:
            raise Mismatch(f"internal: unexpected result {describe_value(g)}")
        after, before = g["after"], inputs[i]
        if before is not None:
            if not isinstance(after, list) or len(after) != len(before):
                raise Mismatch("internal: the arguments after the call did not come back")
            changed = [k for k, (a, b) in enumerate(zip(before, after, strict=True)) if isinstance(a, np.ndarray)
                       and not (isinstance(b, np.ndarray) and b.shape == a.shape
                                and np.array_equal(a, b, equal_nan=True))]
            if changed:
                raise Mismatch(f"the function changed its input argument(s) {changed} in place; "
                               "pure functions return new arrays")
        _compare_tree(exp, g["first"], pp, "first call: ", det)
        try:
            _compare_tree(exp, g["second"], pp, "", det)
        except Mismatch as m:
            raise Mismatch("a second call with the same inputs gave another result (hidden state?): "
                           + m.message) from None

    return one(q, expected, got, detail)


@_per_call
def _constraints(exp, got, i, p, detail):
    """Material constraints (exam answers 1): each key maps to a rule on the returned dict."""
    if not isinstance(got, dict):
        raise Mismatch(f"expected a dict with keys {sorted(exp)}, got {describe_value(got)}")
    problems = []
    for key, rule in exp.items():
        if key not in got:
            problems.append(f"missing key {key!r}")
            continue
        try:
            v = np.asarray(got[key], np.float64)
        except (TypeError, ValueError):
            problems.append(f"{key}: not a number or colour")
            continue
        op = rule[0]
        if op == "eq":
            target = np.asarray(rule[1], np.float64)
            if v.shape != target.shape or not np.allclose(v, target, atol=float(rule[2]) if len(rule) > 2 else 1e-6):
                problems.append(f"{key} should be {rule[3] if len(rule) > 3 else _fmt_values(target)}"
                                + (f", got {_fmt_values(v)}" if detail else ""))
        elif op == "range":
            lo, hi = float(rule[1]), float(rule[2])
            if v.size != 1 or not (lo <= float(v) <= hi):
                problems.append(f"{key} should lie in [{lo:g}, {hi:g}]" + (f", got {_fmt_values(v)}" if detail else ""))
        elif op == "white":
            lo, hi = float(rule[1]), float(rule[2])
            if v.shape != (3,) or not np.allclose(v, v[0]) or not (lo < v[0] <= hi):
                problems.append(f"{key} should be white, ks (1, 1, 1) with {lo:g} < ks <= {hi:g}"
                                + (f", got {_fmt_values(v)}" if detail else ""))
        else:
            problems.append(f"internal: unknown rule {op!r}")
    if problems:
        raise Mismatch("; ".join(problems))


@_per_call
def _loop_mesh(exp, got, i, p, detail):
    """One Loop step compared as a point set (vertex order is free) plus the face count."""
    ev, n_faces = exp
    if not isinstance(got, (tuple, list)) or len(got) != 2:
        raise Mismatch(f"expected (vertices, faces), got {describe_value(got)}")
    gv, gf = (_as_array(got[0], "vertices: "), _as_array(got[1], "faces: "))
    if gv.shape != ev.shape:
        raise Mismatch(f"vertices: expected shape {ev.shape} (old vertices plus one per edge), got {gv.shape}")
    if gf.ndim != 2 or gf.shape[1] != 3 or gf.shape[0] != int(n_faces):
        raise Mismatch(f"faces: expected shape ({int(n_faces)}, 3) (four per input face), got {gf.shape}")
    if gf.dtype.kind not in "iu" or gf.min() < 0 or gf.max() >= len(gv):
        raise Mismatch("faces: indices must be integers into the new vertices")
    x = gv.astype(np.float64)
    if not np.all(np.isfinite(x)):
        raise Mismatch("vertices: NaN or inf")
    d = np.linalg.norm(ev[:, None, :] - x[None, :, :], axis=-1)
    atol = float(p.get("atol", 1e-5))
    nearest = d.min(axis=1)
    if np.any(nearest > atol):
        k = int(np.argmax(nearest))
        msg = f"{int((nearest > atol).sum())} of {len(ev)} expected vertices have no match within {atol:g}"
        if detail:
            msg += f"; e.g. expected {_fmt_values(ev[k])}, nearest returned vertex is {nearest[k]:.3g} away"
        raise Mismatch(msg)
    back = d.min(axis=0)
    if np.any(back > atol):
        raise Mismatch(f"{int((back > atol).sum())} returned vertices match no expected vertex")
    inputs = p.get("inputs")
    if inputs is not None and inputs[i] is not None:
        _loop_faces(ev, np.argmin(d, axis=0), gf, inputs[i], atol)


def _loop_faces(ev: np.ndarray, match: np.ndarray, gf: np.ndarray, inputs: list, atol: float) -> None:
    """The returned faces are the four children of every input face: (v0, e01, e20), (e01, v1, e12),
    (e20, e12, v2), (e01, e12, e20), compared as vertex sets, through the returned vertices' matches
    (``match``: returned index -> expected index). The expected vertices are the V moved old ones
    in their order, then one per edge; which one is the edge's is found from the odd rule (3/8 of
    the edge's ends plus 1/8 of the two opposite vertices; the midpoint on a boundary)."""
    iv, f = np.asarray(inputs[0], np.float64), np.asarray(inputs[1], np.int64)
    nv = len(iv)
    if len(np.unique(match)) != len(match):
        raise Mismatch("vertices: two returned vertices are the same expected vertex (one is missing)")
    opposite: dict[tuple[int, int], list[int]] = {}
    for a, b, c in f:
        for x, y, z in ((a, b, c), (b, c, a), (c, a, b)):
            opposite.setdefault((min(x, y), max(x, y)), []).append(int(z))
    odd = ev[nv:]
    edge_vertex = {}
    for (a, b), opp in opposite.items():
        if len(opp) > 2:
            return  # not a manifold: no rule to place the edge's vertex by
        rule = (iv[a] + iv[b]) / 2 if len(opp) == 1 else 3 / 8 * (iv[a] + iv[b]) + sum(iv[o] for o in opp) / 8
        dist = np.linalg.norm(odd - rule, axis=1)
        k = int(np.argmin(dist))
        if dist[k] > atol:
            return  # the references place edge vertices by another rule: faces cannot be told apart here
        edge_vertex[(a, b)] = nv + k
    if len(odd) != len(edge_vertex) or len(set(edge_vertex.values())) != len(edge_vertex):
        return
    want = []
    for v0, v1, v2 in f:
        e01, e12, e20 = (edge_vertex[(min(x, y), max(x, y))] for x, y in ((v0, v1), (v1, v2), (v2, v0)))
        want += [(v0, e01, e20), (e01, v1, e12), (e20, e12, v2), (e01, e12, e20)]
    want_set = Counter(frozenset(int(x) for x in t) for t in want)
    got_set = Counter(frozenset(int(match[x]) for x in t) for t in gf)
    wrong = (got_set - want_set).total()
    if wrong:
        raise Mismatch(f"faces: {wrong} of {len(gf)} faces are not faces of the subdivided mesh (each input "
                       "face splits into its three corner triangles and the middle one)")


CHECKS: dict[str, Callable[[dict, list, list, bool], Verdict]] = {
    "allclose": _allclose,
    "consistent": _consistent,
    "choice": _choice,
    "ztest": _ztest,
    "hemisphere": _hemisphere,
    "finite": _finite,
    "check_grads": _grads_ok,
    "pure": _pure,
    "constraints": _constraints,
    "loop_mesh": _loop_mesh,
}


def evaluate(check: dict, expected: list, got: list, *, detail: bool = True) -> Verdict:
    """Run the check named by ``check["kind"]``."""
    kind = check.get("kind", "allclose")
    if kind not in CHECKS:
        raise KeyError(f"unknown check kind {kind!r}")
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):  # inf - inf in submissions
        return CHECKS[kind](check, expected, got, detail)
