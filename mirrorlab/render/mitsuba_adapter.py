"""The Mitsuba adapter: the only module that imports mitsuba / drjit.

:class:`Renderer` loads a scene dict of :mod:`mirrorlab.render.scene_dict`,
renders its sensors, moves the board between frames (vertex update, no
reload), and traces arbitrary rays against the scene geometry (for the
per-pixel depth/region maps and ground-truth visibility).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .backend import load_mitsuba

__all__ = ["Renderer", "SELFLIT_INTEGRATOR"]

#: name of the integrator registered here: camera -> mirror (delta or glossy) bounces -> emission, nothing else
SELFLIT_INTEGRATOR = "mirrorlab_selflit"
_registered: set[str] = set()


def _register_selflit(mi, dr) -> None:
    """Register an integrator for self-lit scenes: follow the camera ray through the mirrors'
    reflections, delta (smooth conductor) or glossy (rough conductor: one BSDF sample per bounce,
    weighted by the sample's BSDF weight), up to ``max_depth`` hits, and add the emission of every
    surface hit.  A path ends on a surface whose sampled lobe is neither (the black diffuse
    BSDF of the self-lit surfaces) or whose weight is zero.  No light sampling, no MIS: in a scene
    where every non-mirror surface is an emitter with a black BSDF this equals Mitsuba's ``path``
    integrator (same expectation; identical image for smooth mirrors) at about a third of its cost."""
    if mi.variant() in _registered:
        return

    class SelfLit(mi.SamplingIntegrator):
        def __init__(self, props):
            super().__init__(props)
            self.max_depth = int(props.get("max_depth", 3))

        def sample(self, scene, sampler, ray, medium=None, active=True):
            if not dr.is_jit_v(mi.Float):
                return self._sample_scalar(scene, sampler, ray)
            ray = mi.Ray3f(ray)
            L = mi.Spectrum(0.0)
            beta = mi.Spectrum(1.0)
            active = mi.Bool(active)
            ctx = mi.BSDFContext()
            for _ in range(self.max_depth):
                si = scene.ray_intersect(ray, active)
                active &= si.is_valid()
                L += dr.select(active, beta * si.emitter(scene, active).eval(si, active), 0.0)
                bsdf = si.bsdf(ray)
                bs, w = bsdf.sample(ctx, si, sampler.next_1d(active), sampler.next_2d(active), active)
                specular = mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta) | mi.has_flag(bs.sampled_type, mi.BSDFFlags.Glossy)
                active &= specular & dr.any(w != 0)
                beta *= w
                ray = si.spawn_ray(si.to_world(bs.wo))
            return L, mi.Bool(True), []

        def _sample_scalar(self, scene, sampler, ray):
            ray = mi.Ray3f(ray)
            L = mi.Spectrum(0.0)
            beta = mi.Spectrum(1.0)
            ctx = mi.BSDFContext()
            for _ in range(self.max_depth):
                si = scene.ray_intersect(ray)
                if not si.is_valid():
                    break
                em = si.emitter(scene)
                if em is not None:
                    L += beta * em.eval(si)
                bs, w = si.bsdf(ray).sample(ctx, si, sampler.next_1d(), sampler.next_2d())
                specular = mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta) or mi.has_flag(bs.sampled_type, mi.BSDFFlags.Glossy)
                if not specular or not dr.any(w != 0):
                    break
                beta *= w
                ray = si.spawn_ray(si.to_world(bs.wo))
            return L, True, []

        def aov_names(self):
            return []

        def to_string(self):
            return f"SelfLit[max_depth={self.max_depth}]"

    mi.register_integrator(SELFLIT_INTEGRATOR, lambda props: SelfLit(props))
    _registered.add(mi.variant())


class Renderer:
    """A loaded scene.  ``prefer``: variant preference (``auto``, ``llvm``, ``scalar``, ``cuda``)."""

    def __init__(self, scene_dict: dict[str, Any], prefer: str | None = None):
        self.mi, self.choice = load_mitsuba(prefer)
        import drjit as dr

        self.dr = dr
        self.mi.set_log_level(self.mi.LogLevel.Error)
        _register_selflit(self.mi, dr)
        self.vectorised = not self.choice.variant.startswith("scalar")
        t0 = time.perf_counter()
        self._board_keys = [k for k, v in scene_dict.items() if isinstance(v, dict) and v.get("type") == "mirrorlab_mesh"
                            and "board_vertices" in v]
        self._board_local = {k: (scene_dict[k]["board_vertices"], scene_dict[k]["board_normals"]) for k in self._board_keys}
        self._dict = scene_dict
        if not self.vectorised:
            import tempfile

            self._tmp = tempfile.TemporaryDirectory(prefix="mirrorlab-scalar-")
        self.scene = self.mi.load_dict(self._convert(self._scalar_scene_dict(scene_dict) if not self.vectorised else scene_dict))
        self.load_seconds = time.perf_counter() - t0
        self._index_scene()
        self.params = self.mi.traverse(self.scene) if self.vectorised else None

    # -- dict conversion -----------------------------------------------------------
    def _convert(self, node: Any, key: str = "") -> Any:
        mi = self.mi
        if isinstance(node, dict):
            if set(node) == {"transform"}:
                return mi.ScalarTransform4f(np.asarray(node["transform"], float).tolist())
            if node.get("type") == "mirrorlab_mesh":
                return self._mesh(key, node)
            if node.get("type") == SELFLIT_INTEGRATOR and not self.vectorised:
                # a Python integrator runs per sample in scalar variants (about 50 k samples/s);
                # Mitsuba's C++ path tracer gives the same image of a self-lit scene much faster there
                return {"type": "path", "max_depth": int(node.get("max_depth", 3)), "hide_emitters": False}
            return {k: self._convert(v, k) for k, v in node.items()}
        return node

    def _mesh(self, key: str, node: dict[str, Any]):
        mi = self.mi
        v = np.asarray(node["vertices"], np.float32)
        f = np.asarray(node["faces"], np.uint32)
        props = mi.Properties()
        if "bsdf" in node:
            props["bsdf"] = mi.load_dict(self._convert(node["bsdf"]))
        if "emitter" in node:
            props["emitter"] = mi.load_dict(self._convert(node["emitter"]))
        uv = node.get("uv")
        mesh = mi.Mesh(key, len(v), len(f), props, has_vertex_normals=node.get("normals") is not None,
                       has_vertex_texcoords=uv is not None)
        if node.get("colors") is not None:
            c = np.asarray(node["colors"], np.float32)
            mesh.add_attribute("vertex_color", 3, c.ravel())
        p = mi.traverse(mesh)
        for key, arr in (("vertex_positions", v), ("faces", f), ("vertex_normals", node.get("normals")),
                         ("vertex_texcoords", uv)):
            if arr is None:
                continue
            a = np.ascontiguousarray(arr, np.uint32 if key == "faces" else np.float32).ravel()
            p[key] = type(p[key])(a)  # mi.Float / mi.UInt32, or dr.scalar.ArrayXf / ArrayXu
        p.update()
        return mesh

    def _scalar_scene_dict(self, d: dict[str, Any]) -> dict[str, Any]:
        """Scalar variants crash on in-memory meshes here: write them as PLY files instead, one
        file per colour piece (constant radiance) for vertex-coloured meshes."""
        from pathlib import Path

        from ..io.ply import write_ply

        out: dict[str, Any] = {}
        tmp = Path(self._tmp.name)
        for k, v in d.items():
            if not (isinstance(v, dict) and v.get("type") == "mirrorlab_mesh"):
                out[k] = v
                continue
            verts, faces = np.asarray(v["vertices"]), np.asarray(v["faces"])
            pieces = v.get("pieces") if v.get("colors") is not None else [{"name": "", "faces": [0, len(faces)]}]
            for i, pc in enumerate(pieces):
                a, b = pc["faces"]
                f = faces[a:b]
                used = np.unique(f)
                remap = np.full(len(verts), -1)
                remap[used] = np.arange(len(used))
                n = None if v.get("normals") is None else np.asarray(v["normals"])[used]
                uv = None if v.get("uv") is None else np.asarray(v["uv"])[used]
                path = write_ply(tmp / f"{k}.{i}.ply", verts[used], remap[f], normals=n, uv=uv)
                shape = {"type": "ply", "filename": str(path), "face_normals": n is None, "bsdf": v["bsdf"]}
                if "emitter" in v:
                    shape["emitter"] = dict(v["emitter"])
                if v.get("colors") is not None:
                    rgb = {"type": "rgb", "value": [float(x) for x in np.asarray(v["colors"])[f[0, 0]]]}
                    if "emitter" in v:        # self-lit: the colour is the radiance
                        shape["emitter"] = {"type": "area", "radiance": rgb}
                    else:                     # lit: the colour is the albedo
                        shape["bsdf"] = {"type": "diffuse", "reflectance": rgb}
                out[f"{k}__{i}" if len(pieces) > 1 else k] = shape
        return out

    def _index_scene(self) -> None:
        """Sensors by id; shape names and the ids ray queries report, in one order."""
        self.sensors = {s.id(): s for s in self.scene.sensors()}
        shapes = list(self.scene.shapes())
        self.shape_names: list[str] = [s.id() for s in shapes]
        self._shape_ids: list[int] = [self._ptr_id(s) for s in shapes]
        self._name_index = {n: i for i, n in enumerate(self.shape_names)}

    def _ptr_id(self, shape) -> int:
        if self.vectorised:
            return int(self.dr.reinterpret_array(self.mi.UInt32, self.mi.ShapePtr(shape))[0])
        return id(shape)

    # -- board ---------------------------------------------------------------------
    def set_board(self, T_world_board: np.ndarray) -> None:
        """Move every ``board__*`` mesh to ``T_world_board`` (4x4, mm)."""
        if not self._board_keys:
            raise ValueError("this scene has no board")
        T = np.asarray(T_world_board, float)
        if not self.vectorised:
            # scalar: rebuild the scene with the board's meshes moved (a second or two)
            for k in self._board_keys:
                v, n = self._board_local[k]
                self._dict[k] = {**self._dict[k], "vertices": v @ T[:3, :3].T + T[:3, 3], "normals": n @ T[:3, :3].T}
            self.scene = self.mi.load_dict(self._convert(self._scalar_scene_dict(self._dict)))
            self._index_scene()
            return
        for k in self._board_keys:
            v, n = self._board_local[k]
            vw = (v @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
            nw = (n @ T[:3, :3].T).astype(np.float32)
            for key, arr in (("vertex_positions", vw), ("vertex_normals", nw)):
                full = f"{k}.{key}"
                self.params[full] = type(self.params[full])(np.ascontiguousarray(arr).ravel())
        self.params.update()

    def set_transform(self, key: str, to_world: np.ndarray) -> None:
        """Move shape ``key`` (a scene-dict key, e.g. ``target__<name>``) to ``to_world`` (4x4, mm)."""
        if key not in self._dict:
            raise KeyError(f"no shape {key!r} in this scene")
        T = np.asarray(to_world, float)
        self._dict[key] = {**self._dict[key], "to_world": {"transform": T.tolist()}}
        name = f"{key}.to_world"
        if self.vectorised and self.params is not None and name in self.params.keys():
            self.params[name] = self.mi.Transform4f(T.tolist())
            self.params.update()
            return
        # scalar variants (no parameter updates): rebuild the scene
        self.scene = self.mi.load_dict(self._convert(self._scalar_scene_dict(self._dict) if not self.vectorised else self._dict))
        self._index_scene()
        self.params = self.mi.traverse(self.scene) if self.vectorised else None

    # -- rendering -----------------------------------------------------------------
    def render(self, camera: str, spp: int | None = None, seed: int = 0,
               crop: tuple[int, int, int, int] | None = None) -> np.ndarray:
        """Linear RGB radiance ``(H, W, 3)`` float32 of sensor ``sensor__<camera>``; with ``crop``
        ``(x0, y0, w, h)`` only that window of the film (same pixels as the full render)."""
        sensor = self.sensors[f"sensor__{camera}"]
        kw = {"seed": int(seed)}
        if spp is not None:
            kw["spp"] = int(spp)
        if crop is None:
            return np.array(self.mi.render(self.scene, sensor=sensor, **kw), dtype=np.float32)
        fp = self.mi.traverse(sensor.film())
        size0, off0 = self.mi.ScalarVector2u(fp["crop_size"]), self.mi.ScalarPoint2u(fp["crop_offset"])
        x0, y0, w, h = (int(v) for v in crop)
        fp["crop_offset"] = self.mi.ScalarPoint2u(x0, y0)
        fp["crop_size"] = self.mi.ScalarVector2u(w, h)
        fp.update()
        sensor.parameters_changed(["film"])  # the camera caches the film window in its transforms
        try:
            return np.array(self.mi.render(self.scene, sensor=sensor, **kw), dtype=np.float32)
        finally:
            fp["crop_offset"] = off0
            fp["crop_size"] = size0
            fp.update()
            sensor.parameters_changed(["film"])

    # -- ray queries ---------------------------------------------------------------
    def trace(self, origins: np.ndarray, directions: np.ndarray, chunk: int = 4_000_000,
              fields: tuple[str, ...] = ("t", "shape", "point", "normal")) -> dict[str, np.ndarray]:
        """First hits of rays ``(N, 3)`` (world, mm): ``t`` (inf: none), ``shape`` (index into
        :attr:`shape_names`, -1: none), ``point`` ``(N, 3)``, ``normal`` (shading normal) ``(N, 3)``;
        only the requested ``fields`` are transferred back."""
        o = np.asarray(origins, np.float64).reshape(-1, 3)
        d = np.asarray(directions, np.float64).reshape(-1, 3)
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        n = len(o)
        res: dict[str, np.ndarray] = {"t": np.full(n, np.inf), "shape": np.full(n, -1, np.int64),
                                      "point": np.full((n, 3), np.nan), "normal": np.full((n, 3), np.nan)}
        if not self.vectorised:
            out = self._trace_scalar(o, d, res["t"], res["shape"], res["point"], res["normal"])
            return {k: out[k] for k in fields}
        mi, dr = self.mi, self.dr
        lut_keys = np.array(self._shape_ids, np.int64)
        order = np.argsort(lut_keys)
        for a in range(0, n, chunk):
            b = min(n, a + chunk)
            ray = mi.Ray3f(mi.Point3f(o[a:b].T.astype(np.float32)), mi.Vector3f(d[a:b].T.astype(np.float32)))
            si = self.scene.ray_intersect(ray)
            want = {"valid": si.is_valid(), "t": si.t}
            if "shape" in fields:
                want["shape"] = dr.reinterpret_array(mi.UInt32, si.shape)
            if "point" in fields:
                want["point"] = si.p
            if "normal" in fields:
                want["normal"] = si.sh_frame.n
            dr.eval(*want.values())  # one kernel for all outputs (converting one by one would trace again each time)
            valid = np.array(want["valid"], bool)
            res["t"][a:b] = np.where(valid, np.array(want["t"], np.float64), np.inf)
            if "shape" in fields:
                ids = np.array(want["shape"], np.int64)
                pos = np.clip(np.searchsorted(lut_keys[order], ids), 0, len(order) - 1)
                idx = np.where(lut_keys[order][pos] == ids, order[pos], -1)
                idx[~valid] = -1
                res["shape"][a:b] = idx
            for k in ("point", "normal"):
                if k in fields:
                    v = np.array(want[k], np.float64).T
                    res[k][a:b][valid] = v[valid]
        return {k: res[k] for k in fields}

    def _trace_scalar(self, o, d, t, shape, pt, nr):
        mi = self.mi
        for i in range(len(o)):
            si = self.scene.ray_intersect(mi.Ray3f(mi.Point3f(*o[i]), mi.Vector3f(*d[i])))
            if si.is_valid():
                t[i] = si.t
                shape[i] = self._name_index.get(si.shape.id(), -1)
                pt[i] = np.array(si.p)
                nr[i] = np.array(si.sh_frame.n)
        return {"t": t, "shape": shape, "point": pt, "normal": nr}

    def segment_blocked(self, p0: np.ndarray, p1: np.ndarray, eps0: float = 0.05, eps1: float = 0.05) -> np.ndarray:
        """Whether anything lies on the segments ``p0 -> p1`` ``(N, 3)`` (world, mm), ignoring the
        first ``eps0`` and last ``eps1`` mm."""
        p0 = np.asarray(p0, float).reshape(-1, 3)
        p1 = np.asarray(p1, float).reshape(-1, 3)
        v = p1 - p0
        L = np.linalg.norm(v, axis=1)
        d = v / L[:, None]
        hit = self.trace(p0 + eps0 * d, d, fields=("t",))
        return hit["t"] < (L - eps0 - eps1)
