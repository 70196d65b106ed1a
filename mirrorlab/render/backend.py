"""Choosing a Mitsuba variant that works on this machine, without ever aborting.

Mitsuba's fast CPU variant ``llvm_ad_rgb`` JIT-compiles through whatever
libLLVM drjit finds.  On Debian 12 the system's libLLVM 14 is refused by drjit
(a catchable ImportError) and libLLVM 15 *aborts the whole process* inside a
kernel (``LLVM ERROR: Cannot select ... fminimum``), which no Python code can
catch.  libLLVM 19 (Debian package ``libllvm19``) works.  So:

1. list candidate libLLVM files (``DRJIT_LIBLLVM_PATH`` first, then the
   system's library folders, newest version first; versions <= 15 skipped),
2. probe each in a *subprocess* that renders a tiny scene using the kernels
   that trip old LLVMs, and cache the verdict per file and drjit version,
3. point ``DRJIT_LIBLLVM_PATH`` at the first that passes, before drjit is
   imported in this process.

Without a working libLLVM the choice falls back to ``scalar_rgb`` (several
times slower) with one warning.  ``cuda_ad_rgb`` is used only when asked for
and a probe shows a GPU.  ``MIRRORLAB_VARIANT`` forces a variant.

drjit compiles LLVM kernels for the host CPU: 16 lanes with AVX-512, 8 with AVX2, and the
instructions of that CPU, so renders differ in the last bits between machines (README
"Determinism").  ``MIRRORLAB_LLVM_TARGET=CPU:FEATURES:WIDTH`` (e.g.
``haswell:+avx2,+fma,+avx,+sse4.2:8``) makes it compile for another target the host can run, to
reproduce another machine's renders or to test that a result does not depend on the CPU;
``MIRRORLAB_RENDER_THREADS=N`` sets drjit's thread count (the renders do not depend on it).
What was used is recorded in :attr:`VariantChoice.llvm`.

This module imports neither drjit nor mitsuba itself; :func:`load_mitsuba`
does, after the choice.
"""

from __future__ import annotations

import glob
import json
import os
import re
import subprocess
import sys
import time
import warnings
from dataclasses import dataclass, field, replace
from importlib import metadata
from pathlib import Path
from typing import Any, Mapping

from ..atomic import atomic_path
from ..cache import cache_root
from ..errors import InputError

__all__ = ["VariantChoice", "Probe", "LlvmTarget", "llvm_candidates", "probe_llvm", "select_variant", "load_mitsuba",
           "cache_path", "configure_llvm"]

LLVM_VARIANT = "llvm_ad_rgb"
SCALAR_VARIANT = "scalar_rgb"
CUDA_VARIANT = "cuda_ad_rgb"

# versions known not to work with drjit 1.5 on this kind of machine
_KNOWN_BAD = {14: "refused by drjit (needs LLVM >= 15)", 15: "aborts the process (LLVM ERROR: Cannot select fminimum)"}

_SEARCH = (
    "/usr/lib/x86_64-linux-gnu/libLLVM*.so*",
    "/usr/lib/aarch64-linux-gnu/libLLVM*.so*",
    "/usr/lib/llvm-*/lib/libLLVM*.so*",
    "/usr/lib64/libLLVM*.so*",
    "/usr/lib/libLLVM*.so*",
    "/usr/local/lib/libLLVM*.so*",
    "/opt/homebrew/opt/llvm/lib/libLLVM*.dylib",
)

_PROBE_CODE = r"""
import sys
import mitsuba as mi
mi.set_variant(sys.argv[1])
T = mi.ScalarTransform4f
scene = mi.load_dict({
    'type': 'scene', 'integrator': {'type': 'path', 'max_depth': 4},
    'sensor': {'type': 'perspective', 'fov': 40, 'fov_axis': 'x',
               'to_world': T().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0]),
               'film': {'type': 'hdrfilm', 'width': 16, 'height': 16, 'rfilter': {'type': 'box'}}},
    'ball': {'type': 'sphere', 'bsdf': {'type': 'roughconductor', 'alpha': 0.05}},
    'board': {'type': 'rectangle', 'to_world': T().translate([0, 0, -2]).scale(5),
              'bsdf': {'type': 'diffuse', 'reflectance': {'type': 'checkerboard'}}},
    'sky': {'type': 'constant'},
})
img = mi.render(scene, spp=4)
import numpy as np
v = float(np.array(img).mean())
assert np.isfinite(v) and v > 0, v
print('MIRRORLAB_PROBE_OK', v)
"""

_warned_fallback = False


@dataclass(frozen=True)
class Probe:
    """One probe's verdict on a libLLVM (or, with ``variant``, on the CUDA variant): whether a tiny scene rendered
    in a subprocess, why not, how long it took and whether the verdict came from the probe cache."""

    path: str | None
    ok: bool
    reason: str
    seconds: float
    cached: bool = False
    variant: str | None = None

    def to_dict(self) -> dict[str, Any]:
        d = {"path": self.path, "ok": self.ok, "reason": self.reason, "seconds": self.seconds, "cached": self.cached}
        if self.variant is not None:
            d["variant"] = self.variant
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Probe":
        return cls(d.get("path"), bool(d["ok"]), str(d["reason"]), float(d["seconds"]), bool(d.get("cached", False)),
                   d.get("variant"))


@dataclass(frozen=True)
class LlvmTarget:
    """What drjit's LLVM kernels run with (:func:`configure_llvm`): the target CPU and vector width drjit reports
    (None where this drjit does not say), its thread count, the ``MIRRORLAB_LLVM_TARGET`` applied (None: the
    host's) and, where drjit's core library could not be opened, why."""

    forced: str | None
    threads: int
    target_cpu: str | None = None
    vector_width: int | None = None
    error: str | None = None

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"forced": self.forced}
        if self.error is not None:
            d["error"] = self.error
        d["threads"] = self.threads
        if self.target_cpu is not None:
            d["target_cpu"] = self.target_cpu
        if self.vector_width is not None:
            d["vector_width"] = self.vector_width
        return d


@dataclass(frozen=True)
class VariantChoice:
    """The chosen Mitsuba variant, the libLLVM it uses (if any) and why."""

    variant: str
    llvm_path: str | None
    reason: str
    probes: tuple[Probe, ...] = field(default=())
    llvm: LlvmTarget | None = None     # target CPU, vector width and threads the kernels run with

    def to_dict(self) -> dict[str, Any]:
        d = {"variant": self.variant, "llvm_path": self.llvm_path, "reason": self.reason,
             "probes": [p.to_dict() for p in self.probes]}
        if self.llvm is not None:
            d["llvm"] = self.llvm.to_dict()
        return d

    def summary_lines(self) -> list[str]:
        """What ``mirrorlab doctor`` prints of the choice: each probe, the variant and the reason."""
        out = [f"  probe {p.path or p.variant}: {'ok' if p.ok else 'FAILED'} ({p.reason})"
               f"{' [cached]' if p.cached else ''}" for p in self.probes]
        out.append(f"variant: {self.variant}" + (f" with {self.llvm_path}" if self.llvm_path else ""))
        out.append(f"reason: {self.reason}")
        return out


def _version_of(path: str) -> int | None:
    m = re.search(r"libLLVM[-.]?(?:so\.)?(\d+)", os.path.basename(path))
    return int(m.group(1)) if m else None


def llvm_candidates() -> list[str]:
    """Candidate libLLVM files, ``DRJIT_LIBLLVM_PATH`` first, then newest version first (<= 15 skipped)."""
    out: list[str] = []
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    if env:
        out.append(env)
    found: dict[str, int] = {}
    for pat in _SEARCH:
        for p in glob.glob(pat):
            v = _version_of(p)
            if v is None or v in _KNOWN_BAD or v < 14:
                continue
            real = os.path.realpath(p)
            if real not in found:
                found[real] = v
    for real, _v in sorted(found.items(), key=lambda kv: (-kv[1], kv[0])):
        if real not in out:
            out.append(real)
    return out


def cache_path() -> Path:
    """File caching probe verdicts, in the cache's folder (:func:`mirrorlab.cache.cache_root`:
    ``MIRRORLAB_CACHE_DIR`` or ``~/.cache/mirrorlab``)."""
    return cache_root() / "llvm-probe.json"


def _versions() -> str:
    try:
        return f"drjit-{metadata.version('drjit')}/mitsuba-{metadata.version('mitsuba')}"
    except metadata.PackageNotFoundError:
        return "unknown"


def _cache_key(path: str) -> str:
    try:
        st = os.stat(path)
        return f"{os.path.realpath(path)}|{st.st_size}|{int(st.st_mtime)}|{_versions()}"
    except OSError:
        return f"{path}|missing|{_versions()}"


def _load_cache(cp: Path) -> dict[str, Probe]:
    """The probe verdicts cached in ``cp``, by :func:`_cache_key` and variant (entries that do not read are
    left out)."""
    try:
        data = json.loads(cp.read_text())
    except (OSError, ValueError):
        return {}
    out = {}
    for k, v in (data.items() if isinstance(data, dict) else ()):
        try:
            out[k] = Probe.from_dict(v)
        except (KeyError, TypeError, ValueError, AttributeError):
            continue
    return out


def _store_cache(cp: Path, probes: Mapping[str, Probe]) -> None:
    data = {k: {"path": p.path, "ok": p.ok, "reason": p.reason, "seconds": p.seconds} for k, p in probes.items()}
    try:
        with atomic_path(cp) as tmp:
            tmp.write_text(json.dumps(data, indent=1))
    except OSError:
        pass  # a cache is an optimisation; a read-only home must not break rendering


def probe_llvm(path: str | None, variant: str = LLVM_VARIANT, timeout: float = 120.0, use_cache: bool = True) -> Probe:
    """Render a tiny scene with ``variant`` in a subprocess using libLLVM ``path``; never raises and never takes
    this process down, whatever the library does."""
    cp = cache_path()
    key = _cache_key(path or "<default>") + f"|{variant}"
    if use_cache:
        hit = _load_cache(cp).get(key)
        if hit is not None:
            return replace(hit, path=path, cached=True)
    if path is not None and not os.path.exists(path):
        return Probe(path, False, "file does not exist", 0.0)
    env = dict(os.environ)
    if path is not None:
        env["DRJIT_LIBLLVM_PATH"] = path
    t0 = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, "-c", _PROBE_CODE, variant], env=env, capture_output=True,
                              text=True, timeout=timeout)
        ok = proc.returncode == 0 and "MIRRORLAB_PROBE_OK" in proc.stdout
        if ok:
            reason = "renders"
        else:
            tail = (proc.stderr or proc.stdout).strip().splitlines()
            last = next((ln for ln in tail if "LLVM ERROR" in ln), tail[-1] if tail else "")
            sig = f"killed by signal {-proc.returncode}" if proc.returncode < 0 else f"exit {proc.returncode}"
            reason = f"{sig}: {last[:200]}"
    except subprocess.TimeoutExpired:
        ok, reason = False, f"probe timed out after {timeout:.0f} s"
    except OSError as e:
        ok, reason = False, f"probe could not start: {e}"
    res = Probe(path, ok, reason, time.perf_counter() - t0)
    if use_cache and "timed out" not in reason:
        _store_cache(cp, {**_load_cache(cp), key: res})
    return res


def select_variant(prefer: str | None = None, candidates: list[str] | None = None, warn: bool = True) -> VariantChoice:
    """Choose the variant for this process and, for LLVM, set ``DRJIT_LIBLLVM_PATH``.

    ``prefer``: ``None``/``"auto"`` (LLVM, else scalar), ``"llvm"``,
    ``"scalar"`` or ``"cuda"`` (CUDA if a probe shows it works, else as auto).
    ``MIRRORLAB_VARIANT`` (a Mitsuba variant name) overrides everything.
    Falling back to scalar warns once per process.
    """
    global _warned_fallback
    forced = os.environ.get("MIRRORLAB_VARIANT")
    if forced:
        return VariantChoice(forced, os.environ.get("DRJIT_LIBLLVM_PATH"), "forced by MIRRORLAB_VARIANT")
    prefer = (prefer or "auto").lower()
    if prefer in ("scalar", SCALAR_VARIANT):
        return VariantChoice(SCALAR_VARIANT, None, "asked for")
    probes: list[Probe] = []
    if prefer in ("cuda", CUDA_VARIANT):
        pr = probe_llvm(None, variant=CUDA_VARIANT)
        probes.append(replace(pr, variant=CUDA_VARIANT))
        if pr.ok:
            return VariantChoice(CUDA_VARIANT, None, "asked for; a GPU probe rendered", tuple(probes))
    if "drjit" in sys.modules:
        # too late to choose a library: drjit has loaded one already (or none)
        current = os.environ.get("DRJIT_LIBLLVM_PATH")
        pr = probe_llvm(current)
        probes.append(pr)
        if pr.ok:
            return VariantChoice(LLVM_VARIANT, current, "drjit already imported with a working libLLVM", tuple(probes))
    else:
        for path in (llvm_candidates() if candidates is None else candidates):
            pr = probe_llvm(path)
            probes.append(pr)
            if pr.ok:
                os.environ["DRJIT_LIBLLVM_PATH"] = path
                return VariantChoice(LLVM_VARIANT, path, f"libLLVM {_version_of(path) or '?'} renders", tuple(probes))
    reason = ("no working libLLVM found (" + "; ".join(f"{p.path}: {p.reason}" for p in probes if p.path)
              + "); install Debian's libllvm19 for the fast llvm_ad_rgb variant") if probes else \
        "no libLLVM found; install Debian's libllvm19 for the fast llvm_ad_rgb variant"
    if warn and not _warned_fallback:
        warnings.warn(f"mirrorlab: rendering with scalar_rgb (several times slower): {reason}", RuntimeWarning, stacklevel=2)
        _warned_fallback = True
    return VariantChoice(SCALAR_VARIANT, None, reason, tuple(probes))


def load_mitsuba(prefer: str | None = None):
    """Import mitsuba with the chosen variant set; returns ``(mitsuba_module, VariantChoice)``."""
    choice = select_variant(prefer)
    import mitsuba as mi

    mi.set_variant(choice.variant)
    if choice.variant.startswith("llvm"):
        choice = replace(choice, llvm=configure_llvm())
    return mi, choice


def _core_lib():
    import ctypes

    import drjit as dr

    return ctypes.CDLL(os.path.join(os.path.dirname(dr.__file__), "libdrjit-core.so"))


# drjit-core's C++ entry points (drjit's Python API has no setter for the LLVM target); looked up
# by their mangled names, and missing ones only cost the MIRRORLAB_LLVM_TARGET override
_SYM_SET_TARGET = "_Z19jit_llvm_set_targetPKcS0_j"
_SYM_TARGET_CPU = "_Z19jit_llvm_target_cpuv"
_SYM_VECTOR_WIDTH = "_Z21jit_llvm_vector_widthv"


def configure_llvm() -> LlvmTarget:
    """Apply ``MIRRORLAB_LLVM_TARGET`` / ``MIRRORLAB_RENDER_THREADS`` to drjit's LLVM backend and
    return what the kernels will run with."""
    import ctypes

    import drjit as dr

    x = dr.llvm.Float(0.0, 1.0) + 1.0   # initialises the LLVM backend (its target is read from the host)
    dr.eval(x)
    error = None
    try:
        lib = _core_lib()
    except OSError as e:  # pragma: no cover - a drjit build without the core library beside it
        lib, error = None, str(e)
    forced = _set_llvm_target(lib)
    threads = os.environ.get("MIRRORLAB_RENDER_THREADS", "").strip()
    if threads:
        if not threads.isdigit() or int(threads) < 1:
            raise InputError(f"{threads!r}: expected a positive integer", field="MIRRORLAB_RENDER_THREADS",
                             source="environment")
        dr.set_thread_count(int(threads))
    found = {}
    for key, sym, typ in (("target_cpu", _SYM_TARGET_CPU, ctypes.c_char_p), ("vector_width", _SYM_VECTOR_WIDTH, ctypes.c_uint32)):
        fn = getattr(lib, sym, None) if lib is not None else None
        if fn is not None:
            fn.restype = typ
            v = fn()
            found[key] = v.decode() if isinstance(v, bytes) else int(v)
    return LlvmTarget(forced, int(dr.thread_count()), found.get("target_cpu"), found.get("vector_width"), error)


def _set_llvm_target(lib) -> str | None:
    """Point drjit's LLVM backend at ``MIRRORLAB_LLVM_TARGET`` (``CPU:FEATURES:WIDTH``) through drjit-core ``lib``;
    returns the target applied, None when there is none to apply (or this drjit cannot, with a warning)."""
    import ctypes

    want = os.environ.get("MIRRORLAB_LLVM_TARGET", "").strip()
    if not want or want == "native":
        return None
    parts = want.split(":")
    if len(parts) != 3 or not parts[2].isdigit():
        raise InputError(f"{want!r}: expected CPU:FEATURES:WIDTH, e.g. haswell:+avx2,+fma,+avx:8",
                         field="MIRRORLAB_LLVM_TARGET", source="environment")
    fn = getattr(lib, _SYM_SET_TARGET, None) if lib is not None else None
    if fn is None:
        warnings.warn(f"mirrorlab: MIRRORLAB_LLVM_TARGET ignored: this drjit has no {_SYM_SET_TARGET}",
                      RuntimeWarning, stacklevel=3)
        return None
    fn.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_uint32]
    fn.restype = None
    fn(parts[0].encode(), parts[1].encode(), int(parts[2]))
    return want
