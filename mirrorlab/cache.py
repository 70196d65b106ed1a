"""A content-addressed store on disk for values that are slow to make and pure in their inputs.

What it holds (each made afresh on a miss, bit for bit the same as the stored one): a realised mirror's ground
truth (:meth:`mirrorlab.deform.manufacturing.Deformation.ground_truth`, 1-3 s per compact-rig mirror), a dataset's
render assets (mirror meshes 1-1.6 s, room and target textures 0.3-0.6 s, the mirrors' CAD bodies 0.5 s after 4 s
importing cadquery; :mod:`mirrorlab.render.assets`) and the nominal focus choice of a thin lens
(:mod:`mirrorlab.scene.realise`).  A later call, in this process or in another one, reads the value back instead of
making it.

* **Key**: the SHA-256 of a canonical JSON of the value's kind, its inputs (:func:`canonical_json`: sorted keys,
  floats as their exact ``repr``, arrays by their bytes) and the identity of the code that makes it
  (:func:`code_identity`: the sources of the named modules and of every ``mirrorlab`` module they import, with the
  versions of the named libraries), so that a changed input or a changed line of that code never finds a stale value.
* **Values**: one file per key, ``ROOT/values/KIND/KEY``, written atomically (:mod:`mirrorlab.atomic`) with the
  SHA-256 of its payload in its first line; a file that does not match it is ignored (and made again).
* **Root**: ``MIRRORLAB_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/mirrorlab`` or ``~/.cache/mirrorlab``
  (:func:`cache_root`; the test suite points it into ``.pytest_cache/``).  It is kept under
  ``MIRRORLAB_CACHE_MAX_MB`` (default 2048) by removing the least recently used values after a write.
  **Clearing** it is always safe: ``rm -r ~/.cache/mirrorlab/values`` (or ``$MIRRORLAB_CACHE_DIR/values``), or
  :func:`clear` (one kind, or all).
* A cache that cannot be written (a read-only home) only costs the time: the value is made and returned.
"""

from __future__ import annotations

import base64
import functools
import hashlib
import io
import json
import os
import platform
import re
from pathlib import Path
from typing import Any, Callable, Generic, NamedTuple, TypeVar

import numpy as np

from .atomic import atomic_path

__all__ = ["cache_root", "canonical_json", "code_identity", "cache_key", "Codec", "ARRAY", "JSON", "cached",
           "cached_file", "read_value", "write_value", "clear"]

T = TypeVar("T")

#: the first bytes of every value file (then the payload's SHA-256 in hex and a newline)
_MAGIC = b"mirrorlab.cache/1 "
_DEFAULT_MAX_MB = 2048.0


def cache_root() -> Path:
    """The cache's folder: ``MIRRORLAB_CACHE_DIR``, else ``$XDG_CACHE_HOME/mirrorlab``, else ``~/.cache/mirrorlab``
    (read on every call: a test may point it elsewhere)."""
    env = os.environ.get("MIRRORLAB_CACHE_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return Path(xdg) / "mirrorlab" if xdg else Path.home() / ".cache" / "mirrorlab"


def _canonical_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        return {"__array__": a.dtype.str, "shape": list(a.shape),
                "base64": base64.b64encode(a.tobytes()).decode("ascii")}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"cannot key a cache on a {type(obj).__name__}")


def canonical_json(inputs: Any) -> str:
    """The one text of ``inputs`` (JSON data, numpy arrays and scalars, paths): sorted keys, no spaces, floats as
    Python writes them (``repr``: exact), arrays as dtype, shape and bytes; tuples are lists."""
    return json.dumps(inputs, sort_keys=True, separators=(",", ":"), default=_canonical_default)


def _module_file(name: str) -> Path | None:
    """The source file of ``mirrorlab`` module ``name`` (a package: its ``__init__.py``), None if there is none."""
    base = Path(__file__).resolve().parent.joinpath(*name.split(".")[1:])
    for p in (base.with_suffix(".py"), base / "__init__.py"):
        if p.is_file():
            return p
    return None


#: an import statement: ``from .MOD import NAMES`` (names possibly in parentheses over lines) or ``import MODS``
_IMPORT = re.compile(r"^[ \t]*(?:from[ \t]+(\.*)([\w.]*)[ \t]+import[ \t]+(\([^)]*\)|[^\n]*)|import[ \t]+([\w., \t]+))",
                     re.MULTILINE)


@functools.lru_cache(maxsize=None)
def _imports(name: str, path: Path) -> frozenset[str]:
    """The ``mirrorlab`` modules that module ``name`` (file ``path``) imports anywhere in its body, with the packages
    above each (whose ``__init__`` runs on import).  Read from its import statements' text (a line in a docstring
    that reads like one only widens the set)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for dots, module, names, plain in _IMPORT.findall(path.read_text()):
        if plain:
            found |= {m.split()[0] for m in plain.split(",") if m.strip()}
            continue
        if dots:
            parts = package.split(".")
            base = ".".join(parts[:len(parts) - len(dots) + 1] + ([module] if module else []))
        else:
            base = module
        found.add(base)
        found |= {f"{base}.{n.split()[0]}" for n in names.strip("()").replace("\\", " ").split(",") if n.split()}
    out: set[str] = set()
    for mod in found:
        parts = mod.split(".")
        if parts[0] == "mirrorlab":
            out |= {".".join(parts[:k]) for k in range(1, len(parts) + 1)}
    return frozenset(m for m in out if _module_file(m) is not None)


@functools.lru_cache(maxsize=None)
def code_identity(*modules: str, libraries: tuple[str, ...] = ("numpy",)) -> str:
    """SHA-256 (hex) of the code that makes a value: the sources of ``modules`` (dotted ``mirrorlab`` names) and of
    every ``mirrorlab`` module they import, directly or not (function-level imports included), the versions of
    ``libraries`` (distribution or import names), Python's version and the machine's architecture.  Read once per
    process (the code a process runs does not change under it)."""
    from importlib import import_module, metadata

    todo, seen = list(modules), {}
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        path = _module_file(name)
        if path is None:
            raise ValueError(f"{name!r} is not a mirrorlab module")
        seen[name] = hashlib.sha256(path.read_bytes()).hexdigest()
        todo += sorted(_imports(name, path) - set(seen))
    versions = {}
    for lib in libraries:
        try:
            versions[lib] = metadata.version(lib)
        except metadata.PackageNotFoundError:
            versions[lib] = str(getattr(import_module(lib), "__version__", "unknown"))
    doc = {"sources": seen, "libraries": versions, "python": platform.python_version(), "machine": platform.machine()}
    return hashlib.sha256(canonical_json(doc).encode()).hexdigest()


def cache_key(kind: str, inputs: Any, code: str) -> str:
    """The key (SHA-256, hex) of a value of ``kind`` made from ``inputs`` by the code ``code``
    (:func:`code_identity`)."""
    return hashlib.sha256(canonical_json({"kind": kind, "inputs": inputs, "code": code}).encode()).hexdigest()


class Codec(NamedTuple, Generic[T]):
    """How a value becomes the bytes of its file and back, exactly."""

    encode: Callable[[T], bytes]
    decode: Callable[[bytes], T]


def _array_bytes(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asarray(a), allow_pickle=False)
    return buf.getvalue()


def _array_of(data: bytes) -> np.ndarray:
    return np.load(io.BytesIO(data), allow_pickle=False)


#: a numpy array (``.npy``: dtype, shape and bytes exact)
ARRAY: Codec[np.ndarray] = Codec(_array_bytes, _array_of)
#: JSON data (floats exact: Python writes and reads them by ``repr``; NaN and infinities kept)
JSON: Codec[Any] = Codec(lambda v: json.dumps(v).encode(), lambda b: json.loads(b.decode()))


def _value_path(kind: str, key: str) -> Path:
    if not kind or any(c in kind for c in "/\\.") or len(key) != 64:
        raise ValueError(f"bad cache kind {kind!r} or key {key!r}")
    return cache_root() / "values" / kind / key


def read_value(kind: str, key: str) -> bytes | None:
    """The payload stored for ``key``, None when there is none or its file does not match its SHA-256."""
    p = _value_path(kind, key)
    try:
        raw = p.read_bytes()
    except OSError:
        return None
    head, sep, payload = raw.partition(b"\n")
    if not sep or not head.startswith(_MAGIC) or head[len(_MAGIC):].decode("ascii", "replace") != \
            hashlib.sha256(payload).hexdigest():
        return None
    try:
        os.utime(p)                  # recently used: kept longest when the cache is trimmed
    except OSError:
        pass
    return payload


def write_value(kind: str, key: str, payload: bytes) -> None:
    """Store ``payload`` for ``key`` (atomically; two processes writing one key write the same bytes), then trim the
    cache to ``MIRRORLAB_CACHE_MAX_MB``.  A cache that cannot be written is left as it is."""
    p = _value_path(kind, key)
    try:
        with atomic_path(p, mode=0o644) as tmp:
            tmp.write_bytes(_MAGIC + hashlib.sha256(payload).hexdigest().encode("ascii") + b"\n" + payload)
        _trim(cache_root() / "values")
    except OSError:
        pass


def _trim(values: Path) -> None:
    """Remove the least recently used value files until the folder holds at most ``MIRRORLAB_CACHE_MAX_MB``."""
    limit = float(os.environ.get("MIRRORLAB_CACHE_MAX_MB") or _DEFAULT_MAX_MB) * 1e6
    files = []
    for d in values.iterdir():
        if d.is_dir():
            for f in d.iterdir():
                if f.name.startswith("."):     # a value being written (atomic_path's temporary file)
                    continue
                try:
                    st = f.stat()
                except OSError:       # removed meanwhile by another process
                    continue
                files.append((st.st_mtime, st.st_size, f))
    total = sum(s for _, s, _ in files)
    for _, size, f in sorted(files, key=lambda x: x[0]):
        if total <= limit:
            break
        f.unlink(missing_ok=True)
        total -= size


def cached(kind: str, inputs: Any, make: Callable[[], T], *, code: str, codec: Codec[T]) -> T:
    """The value of ``kind`` for ``inputs``: read back from the cache, or ``make()`` stored and returned.  ``code``:
    the :func:`code_identity` of what ``make`` runs.  The value read back is the one stored, exactly (``codec``)."""
    key = cache_key(kind, inputs, code)
    data = read_value(kind, key)
    if data is not None:
        return codec.decode(data)
    value = make()
    write_value(kind, key, codec.encode(value))
    return value


def cached_file(path: str | os.PathLike, kind: str, inputs: Any, make: Callable[[Path], Any], *, code: str) -> Path:
    """Write the file ``path`` as ``make(path)`` writes it, or with the bytes an earlier ``make`` wrote for the same
    ``inputs`` and ``code`` (copied atomically).  Returns ``path``."""
    path = Path(path)
    key = cache_key(kind, inputs, code)
    data = read_value(kind, key)
    if data is not None:
        with atomic_path(path) as tmp:
            tmp.write_bytes(data)
        return path
    make(path)
    write_value(kind, key, path.read_bytes())
    return path


def clear(kind: str | None = None) -> int:
    """Remove the stored values of ``kind`` (None: of every kind); returns how many files were removed."""
    values = cache_root() / "values"
    dirs = [values / kind] if kind is not None else (list(values.iterdir()) if values.is_dir() else [])
    n = 0
    for d in dirs:
        if d.is_dir():
            for f in d.iterdir():
                f.unlink(missing_ok=True)
                n += 1
    return n

