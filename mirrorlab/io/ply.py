"""Binary PLY meshes with per-vertex normals and texture coordinates (what Mitsuba reads)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..atomic import atomic_path

__all__ = ["write_ply", "read_ply"]


def write_ply(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray,
              normals: np.ndarray | None = None, uv: np.ndarray | None = None) -> Path:
    """Write ``vertices (V, 3)``, ``faces (F, 3)`` and optional ``normals (V, 3)``, ``uv (V, 2)``
    as little-endian binary PLY (float32 vertex data), atomically (temp file, then rename)."""
    path = Path(path)
    v = np.asarray(vertices, np.float32)
    cols = [v]
    props = ["x", "y", "z"]
    if normals is not None:
        cols.append(np.asarray(normals, np.float32))
        props += ["nx", "ny", "nz"]
    if uv is not None:
        cols.append(np.asarray(uv, np.float32))
        props += ["u", "v"]
    vdata = np.ascontiguousarray(np.concatenate(cols, axis=1), dtype="<f4")
    f = np.asarray(faces, np.int64)
    fdata = np.empty(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    fdata["n"] = 3
    fdata["i"] = f
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(v)}"]
    header += [f"property float {p}" for p in props]
    header += [f"element face {len(f)}", "property list uchar int vertex_indices", "end_header"]
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        fh.write(vdata.tobytes())
        fh.write(fdata.tobytes())
    return path


def read_ply(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ``(V, 3)`` and triangles ``(F, 3)`` of a mesh file (any format trimesh reads), unprocessed."""
    import trimesh

    m = trimesh.load(Path(path), process=False)
    return np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)
