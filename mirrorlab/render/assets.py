"""Render assets as files (pure numpy + file I/O, no renderer): mirror meshes from the
ground-truth surface, mirror bodies from the CAD model, board meshes, wall textures.

Mirror render meshes are regular (r, phi) grids of the ground-truth surface
with analytic per-vertex normals, never the CAD tessellation and never flat
facets (flat facets move corners seen in the mirror by 0.3 to 8 px; a
256 x 1024 grid with analytic normals by about 0.001 px).

The mirror meshes, CAD bodies and textures of :func:`prepare_assets` are kept in the cache (:mod:`mirrorlab.cache`,
by content: the surface's values, the design, the texture's parameters, and the code that makes them); a later
dataset, in this process or another, copies their bytes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from ..atomic import atomic_path
from ..cache import cached_file, code_identity
from ..io.ply import write_ply
from ..surfaces.mesh import surface_mesh
from ..scene.world import BoardSpec

__all__ = ["prepare_assets", "mirror_mesh_file", "body_mesh_file", "noise_texture", "write_texture", "board_meshes", "box_mesh"]


def mirror_mesh_file(path: Path, surface, r_min: float, r_max: float, grid: tuple[int, int]) -> Path:
    """Reflective render mesh of ``surface`` over ``r_min <= r <= r_max`` (mirror frame, mm)."""
    m = surface_mesh(surface, r_min, r_max, n_r=grid[0], n_phi=grid[1])
    return write_ply(path, m.vertices, m.faces, normals=m.normals)


def body_mesh_file(path: Path, design, tolerance: float = 0.05) -> Path:
    """Non-reflective faces of the CAD body (mirror frame, mm), outward wound, flat shaded."""
    from ..cad.solid import build_solid  # the CAD adapter (imports cadquery)

    solid = build_solid(design)
    v, t, refl = solid.tessellate(tolerance, angular_tolerance=0.2)
    t = t[~refl]
    used = np.unique(t)
    remap = np.full(len(v), -1)
    remap[used] = np.arange(len(used))
    return write_ply(path, v[used], remap[t])


def noise_texture(shape: tuple[int, int], feature_px: float, seed: int, lo: float, hi: float) -> np.ndarray:
    """Seeded multi-scale noise in ``[lo, hi]``, ``(H, W)`` float: octaves of Gaussian-filtered white
    noise from ``feature_px`` up to a quarter of the image, equal weight per octave (texture at every
    scale for stereo matching).  Filtered in the Fourier domain (periodic)."""
    rng = np.random.default_rng(seed)
    H, W = shape
    spec = np.fft.rfft2(rng.standard_normal(shape))
    fy = np.fft.fftfreq(H)[:, None]
    fx = np.fft.rfftfreq(W)[None, :]
    f2 = fx * fx + fy * fy
    gain = np.zeros_like(f2)
    s = max(0.7, feature_px / 2.0)
    while s < min(shape) / 4:
        g = np.exp(-2.0 * np.pi**2 * s * s * f2)
        gain += g / np.sqrt(np.sum(g * g) * 2.0 / (H * W))   # unit variance per octave
        s *= 2.0
    out = np.fft.irfft2(spec * gain, s=shape)
    out /= out.std() + 1e-12
    out = 0.5 + 0.18 * out                    # about +-2.7 sigma inside [0, 1]
    return lo + (hi - lo) * np.clip(out, 0.0, 1.0)


def write_texture(path: Path, img: np.ndarray) -> Path:
    """8-bit PNG of values in [0, 1] (read by the renderer as raw, linear values)."""
    import cv2

    path = Path(path)
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)):
            raise OSError(f"cannot write {path}")
    return path


def box_mesh(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed axis-aligned box, outward faces with flat normals: ``(V, 3), (F, 3), (V, 3)``."""
    verts, faces, normals = [], [], []
    for axis in range(3):
        for side in (0, 1):
            n = np.zeros(3)
            n[axis] = 1.0 if side else -1.0
            u, w = [(a) for a in range(3) if a != axis]
            quad = []
            for a, b in ((0, 0), (1, 0), (1, 1), (0, 1)):
                p = np.where(np.arange(3) == axis, hi[axis] if side else lo[axis], 0.0)
                p[u] = hi[u] if a else lo[u]
                p[w] = hi[w] if b else lo[w]
                quad.append(p)
            quad = np.array(quad)
            k = len(verts) * 4
            f = np.array([[k, k + 1, k + 2], [k, k + 2, k + 3]])
            if np.dot(np.cross(quad[1] - quad[0], quad[2] - quad[0]), n) < 0:
                f = f[:, ::-1]
            verts.append(quad)
            faces.append(f)
            normals.append(np.tile(n, (4, 1)))
    return np.concatenate(verts), np.concatenate(faces), np.concatenate(normals)


def board_meshes(spec: BoardSpec) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]]:
    """Board parts in the board frame (mm): ``checker`` (squares, uv period = 2 squares),
    ``margin`` (white surround just behind it) and ``back`` (the board's body).  Faces look
    towards ``-z`` (the printed side).  Values: ``(vertices, faces, normals, uv)``."""
    sq = spec.square_mm
    x0, y0 = -sq, -sq
    x1, y1 = spec.cols * sq, spec.rows * sq
    n_front = np.array([0.0, 0.0, -1.0])

    def quad(xa, ya, xb, yb, z, uv=False):
        v = np.array([[xa, ya, z], [xb, ya, z], [xb, yb, z], [xa, yb, z]])
        f = np.array([[0, 1, 2], [0, 2, 3]])
        if np.dot(np.cross(v[1] - v[0], v[2] - v[0]), n_front) < 0:
            f = f[:, ::-1]
        t = ((v[:, :2] - [x0, y0]) / (2 * sq)) if uv else None
        return v, f, np.tile(n_front, (4, 1)), t

    e = spec.margin_mm
    out = {"checker": quad(x0, y0, x1, y1, 0.0, uv=True),
           "margin": quad(x0 - e, y0 - e, x1 + e, y1 + e, 0.3)}
    v, f, n = box_mesh(np.array([x0 - e, y0 - e, 0.6]), np.array([x1 + e, y1 + e, max(spec.thickness_mm, 1.0)]))
    out["back"] = (v, f, n, None)
    return out


def _texture_file(p: Path, shape: tuple[int, int], feature_px: float, seed: int, lo: float, hi: float) -> None:
    """Write :func:`noise_texture` ``(shape, feature_px, seed, lo, hi)`` to ``p`` as :func:`write_texture` does, or
    copy the bytes it wrote before for those parameters and this code (:func:`mirrorlab.cache.cached_file`)."""
    args = (tuple(int(v) for v in shape), float(feature_px), int(seed), float(lo), float(hi))
    cached_file(p, "texture", list(args), lambda q: write_texture(q, noise_texture(*args)),
                code=code_identity(__name__, libraries=("numpy", "cv2")))


def _mirror_mesh(p: Path, surface, r_min: float, r_max: float, grid: tuple[int, int]) -> None:
    """:func:`mirror_mesh_file`, or the bytes it wrote before for a surface of the same content (its ``to_dict``: a
    height field's values exactly), radii, grid and this code (:func:`mirrorlab.cache.cached_file`)."""
    inputs = {"surface": surface.to_dict(), "r_min": float(r_min), "r_max": float(r_max),
              "grid": [int(v) for v in grid]}
    cached_file(p, "mirror-mesh", inputs, lambda q: mirror_mesh_file(q, surface, r_min, r_max, grid),
                code=code_identity(__name__))


def _body_mesh(p: Path, design, tolerance: float) -> None:
    """:func:`body_mesh_file`, or the bytes it wrote before for the same design, tolerance and code (cadquery and its
    OCC kernel included; :func:`mirrorlab.cache.cached_file`): a process that finds it there imports no cadquery."""
    cached_file(p, "body-mesh", {"design": design.to_dict(), "tolerance": float(tolerance)},
                lambda q: body_mesh_file(q, design, tolerance),
                code=code_identity(__name__, libraries=("numpy", "cadquery", "cadquery-ocp")))


def prepare_assets(out: Path, rr, say: Callable[[str], None]) -> dict[str, str]:
    """Render assets of the as-built rig ``rr`` under ``out/assets`` (made once, kept): per mirror its
    reflective mesh (from the ground-truth surface, analytic normals) and its CAD body; the room's
    wall textures and the targets' textures.  Returns asset key -> path."""
    sc = rr.scene
    a = out / "assets"
    a.mkdir(parents=True, exist_ok=True)
    paths: dict[str, str] = {}
    grid = sc.render.mesh_grid
    for name, m in rr.mirrors.items():
        prof = m.design.profile
        p = a / f"mirror__{name}.ply"
        if not p.exists():
            say(f"mesh of mirror {name!r}: {grid[0]}x{grid[1]} grid, analytic normals")
            _mirror_mesh(p, m.surface, prof.inner_radius, prof.outer_radius, grid)
        paths[f"mirror__{name}"] = str(p)
        b = a / f"mirror_body.{m.design.name}.ply"
        if not b.exists():
            say(f"CAD body of {m.design.name}")
            _body_mesh(b, m.design, sc.render.body_tolerance_mm)
        paths[f"mirror_body.{name}"] = str(b)
    room = sc.world.room
    size = np.array(room.size_mm)
    for k, (wall, dims) in enumerate((("floor", (0, 1)), ("ceiling", (0, 1)), ("wall_xmin", (1, 2)),
                                      ("wall_xmax", (1, 2)), ("wall_ymin", (0, 2)), ("wall_ymax", (0, 2)))):
        p = a / f"room__{wall}.png"
        if not p.exists():
            w_mm, h_mm = size[dims[0]], size[dims[1]]
            sc_px = room.texels / max(w_mm, h_mm)
            shape = (max(8, int(h_mm * sc_px)), max(8, int(w_mm * sc_px)))
            _texture_file(p, shape, room.feature_mm * sc_px, room.texture_seed * 100 + k, *room.shade)
        paths[f"room__{wall}"] = str(p)
    for t in sc.world.targets:
        p = a / f"target__{t.name}.png"
        if not p.exists():
            w, h = t.size_mm
            n = 1024
            s = n / max(w, h)
            _texture_file(p, (int(h * s), int(w * s)), t.feature_mm * s, 10_000 + t.texture_seed, 0.05, 0.95)
        paths[f"target__{t.name}"] = str(p)
    return paths
