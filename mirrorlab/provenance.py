"""Provenance: the versions a run used and the one rule that turns resolved arguments into a redo command.

Low in the package (it imports nothing of mirrorlab), so every stage that writes a result can
record where it came from without importing the orchestration above it.
"""

from __future__ import annotations

import platform
import shlex
from importlib import metadata
from typing import Any, Iterable, Mapping

__all__ = ["versions", "redo_command", "code_commit"]

PACKAGES = ("mirrorlab", "numpy", "scipy", "trimesh", "cadquery", "mitsuba", "drjit", "OpenEXR", "matplotlib")


def versions() -> dict[str, str]:
    """Versions of Python and the packages a run depends on."""
    out = {"python": platform.python_version()}
    for pkg in PACKAGES:
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def code_commit() -> str | None:
    """The git commit of the mirrorlab checkout that runs (``<hash>-dirty`` with uncommitted changes to tracked
    files); None outside a git checkout (an installed wheel)."""
    import subprocess
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    if not (root / ".git").exists():
        return None
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no", "--",
                                "mirrorlab"], capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return f"{head}-dirty" if dirty else head


def _fmt(v: Any) -> str:
    """Shortest exact text: ``0.5``, ``2``, ``12.345678``, ``1234567`` (never rounded)."""
    if isinstance(v, float):
        s = f"{v:g}"
        if float(s) == v and "e" not in s:
            return s
        return str(int(v)) if v.is_integer() and abs(v) < 1e16 else repr(v)
    return str(v)


def redo_command(command: str, positional: Iterable[Any] = (), options: Mapping[str, Any] | None = None) -> str:
    """``mirrorlab COMMAND POS... --opt value ...`` from *resolved* values (defaults filled in), so the
    command redoes the run even when the defaults change.

    ``options``: ``--name`` -> value; ``True``/``False`` become ``--name`` / ``--no-name``, ``None``
    is left out, a list or tuple repeats the option (``--intrinsics A --intrinsics B``).  Values
    are shell-quoted.
    """
    parts = ["mirrorlab", *command.split()] + [shlex.quote(_fmt(p)) for p in positional]
    for name, v in (options or {}).items():
        flag = name if name.startswith("--") else f"--{name}"
        if v is None:
            continue
        if isinstance(v, bool):
            parts.append(flag if v else f"--no-{flag[2:]}")
        elif isinstance(v, (list, tuple)):
            for x in v:
                parts += [flag, shlex.quote(_fmt(x))]
        else:
            parts += [flag, shlex.quote(_fmt(v))]
    return " ".join(parts)
