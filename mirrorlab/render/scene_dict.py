"""The Mitsuba scene as a plain dict (no renderer import): tests inspect it without rendering.

Transforms appear as ``{"transform": 4x4 nested list}`` and meshes built in
memory as ``{"type": "mirrorlab_mesh", ...arrays...}``; the adapter
(:mod:`mirrorlab.render.mitsuba_adapter`) turns them into Mitsuba objects.
Shape keys say what each shape is: ``mirror__<name>``, ``mirror_body__<name>``,
``camera_lens__<name>``, ``camera_front__<name>``, ``camera_body__<name>``, ``part__<name>``,
``room__<wall>``, ``board__<piece>``, ``led__<name>``, ``target__<name>``; sensors
are ``sensor__<camera>``.

Lighting (``[render] lighting``): ``self-lit``, every non-mirror surface is an area emitter with a
black BSDF (integrator ``mirrorlab_selflit``); ``lit``, the same surfaces are diffuse with the
self-lit radiances as albedos, LEDs stay emitters, the world's lamps (``light__<name>``, one-sided
rectangles) light them, and Mitsuba's ``path`` integrator renders it.  Mirrors are conductors,
rough (GGX ``roughconductor``) with the alpha of their deformation's chrome coat
(:func:`mirror_bsdf_dict`).  Units: mm.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..geometry.camera import PinholeCamera
from ..scene.world import BoardSpec

__all__ = ["valid_spp", "MITSUBA_FROM_OPENCV", "render_intrinsics", "camera_render_intrinsics", "build_scene_dict",
           "sensor_dict", "rect_T", "mirror_bsdf_dict", "integrator_dict"]

#: Mitsuba's camera frame (image u along -x, v along -y, looking along +z) from OpenCV's
MITSUBA_FROM_OPENCV = np.diag([-1.0, -1.0, 1.0, 1.0])


def _transform_dict(T: np.ndarray) -> dict[str, Any]:
    return {"transform": np.asarray(T, float).tolist()}


def _selflit_dict(value: float | list[float] | dict) -> dict[str, Any]:
    rad = value if isinstance(value, dict) else {"type": "rgb", "value": [float(value)] * 3 if np.isscalar(value) else list(value)}
    return {"bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}},
            "emitter": {"type": "area", "radiance": rad}}


def _lit_dict(value: float | list[float] | dict) -> dict[str, Any]:
    """The lit world's surface of a self-lit value: diffuse, that value its albedo, no emission."""
    alb = value if isinstance(value, dict) else {"type": "rgb", "value": [float(value)] * 3 if np.isscalar(value) else list(value)}
    return {"bsdf": {"type": "diffuse", "reflectance": alb}}


def mirror_bsdf_dict(rr, name: str) -> dict[str, Any]:
    """BSDF of mirror ``name`` of a realised rig: a GGX ``roughconductor`` whose alpha is the chrome
    coat's roughness of its deformation (:class:`~mirrorlab.deform.manufacturing.CoatSpec`); a smooth
    ``conductor`` for a mirror without deformation or with roughness 0.  Material: the mount's."""
    material = rr.scene.rig.mirror(name).material
    d = rr.mirrors[name].deformation
    alpha = float(d.spec.coat.roughness) if d is not None else 0.0
    if alpha <= 0.0:
        return {"type": "conductor", "material": material}
    return {"type": "roughconductor", "material": material, "distribution": "ggx", "alpha": alpha}


def integrator_dict(settings) -> dict[str, Any]:
    """The integrator of a :class:`~mirrorlab.scene.scene.RenderSettings`' lighting."""
    if settings.lit:
        return {"type": "path", "max_depth": int(settings.lit_max_depth), "hide_emitters": False}
    return {"type": "mirrorlab_selflit", "max_depth": int(settings.max_depth)}


def render_intrinsics(K: PinholeCamera, margin_px: float = 2.0, centred: bool = False) -> tuple[PinholeCamera, tuple[int, int]]:
    """The ideal pinhole the renderer uses for camera ``K``, and the offset ``(ox, oy)`` of ``K``'s
    pixel grid inside it.  For an undistorted camera with square pixels it is ``K`` itself;
    otherwise (distortion, or ``fx != fy``: Mitsuba's camera has square pixels) it has square pixels
    of focal length ``max(fx, fy)`` and covers every pixel of ``K`` after undistortion plus a
    margin, and the image is resampled from it.  ``centred``: the render camera must have its
    principal point at the film's centre (Mitsuba's ``thinlens`` has no principal point offset), so
    a camera whose principal point is off centre is rendered through a centred one and resampled."""
    square = abs(K.fx - K.fy) <= 1e-12 * K.fx
    on_centre = abs(K.cx - (K.width - 1) / 2.0) <= 1e-9 and abs(K.cy - (K.height - 1) / 2.0) <= 1e-9
    if not K.has_distortion and square and (on_centre or not centred):
        return K, (0, 0)
    f = max(K.fx, K.fy)
    H, W = K.height, K.width
    edge = np.concatenate([np.stack([np.arange(W), np.zeros(W)], -1), np.stack([np.arange(W), np.full(W, H - 1)], -1),
                           np.stack([np.zeros(H), np.arange(H)], -1), np.stack([np.full(H, W - 1), np.arange(H)], -1)]).astype(float)
    d = K.rays(edge)
    u = f * d[:, 0] / d[:, 2]
    v = f * d[:, 1] / d[:, 2]
    if centred:
        hx = int(math.ceil(max(-u.min(), u.max()) + margin_px))
        hy = int(math.ceil(max(-v.min(), v.max()) + margin_px))
        return PinholeCamera(2 * hx + 1, 2 * hy + 1, f, f, float(hx), float(hy)), (hx, hy)
    ox = int(math.ceil(-u.min() + margin_px))
    oy = int(math.ceil(-v.min() + margin_px))
    w = int(math.ceil(u.max() + margin_px)) + ox + 1
    h = int(math.ceil(v.max() + margin_px)) + oy + 1
    return PinholeCamera(w, h, f, f, float(ox), float(oy)), (ox, oy)


def camera_render_intrinsics(cam) -> PinholeCamera:
    """The render camera of a realised camera (:class:`~mirrorlab.scene.realise.RealCamera`): centred
    when it has a thin lens."""
    return render_intrinsics(cam.intrinsics, centred=cam.lens is not None)[0]


def valid_spp(spp: int, sampler: str) -> int:
    """Mitsuba's ``stratified`` sampler needs a power of 4; other samplers take ``spp`` as is."""
    if sampler != "stratified":
        return int(spp)
    k = max(0, round(math.log(max(int(spp), 1), 4)))
    return 4**k


def sensor_dict(K_render: PinholeCamera, T_world_cam: np.ndarray, spp: int, sampler: str, *, seed: int = 0,
                lens=None) -> dict[str, Any]:
    """A Mitsuba sensor reproducing ``K_render`` exactly (OpenCV pixel convention): ``perspective``
    (a pinhole), or with ``lens`` (:class:`~mirrorlab.geometry.lens.ThinLens`) ``thinlens`` with the
    lens's aperture radius and focus distance, its pupil centre at the pinhole (so the chief rays,
    and the ground truth, are the pinhole's).  ``thinlens`` has no principal point offset:
    ``K_render`` must then be centred (:func:`render_intrinsics` with ``centred=True``)."""
    W, H = K_render.width, K_render.height
    spp = valid_spp(spp, sampler)
    fov = math.degrees(2.0 * math.atan(W / (2.0 * K_render.fx)))
    # Mitsuba: pixel centres at (i + 0.5) / W; its offset has the opposite sign of OpenCV's
    off_x = -(K_render.cx - (W / 2.0 - 0.5)) / W
    off_y = -(K_render.cy - (H / 2.0 - 0.5)) / H
    if lens is None:
        kind = {"type": "perspective", "principal_point_offset_x": off_x, "principal_point_offset_y": off_y}
    else:
        if abs(off_x) > 1e-12 or abs(off_y) > 1e-12:
            raise ValueError("a thin-lens render camera must have its principal point at the film centre")
        kind = {"type": "thinlens", "aperture_radius": float(lens.aperture_radius_mm),
                "focus_distance": float(lens.focus_distance_mm)}
    return {
        **kind,
        "fov_axis": "x",
        "fov": fov,
        "near_clip": 0.05,
        "far_clip": 1.0e6,
        "to_world": _transform_dict(np.asarray(T_world_cam) @ MITSUBA_FROM_OPENCV),
        "sampler": {"type": sampler, "sample_count": int(spp), "seed": int(seed)},
        "film": {"type": "hdrfilm", "width": int(W), "height": int(H), "rfilter": {"type": "box"},
                 "pixel_format": "rgb", "component_format": "float32"},
    }


def rect_T(centre: np.ndarray, half_u: np.ndarray, half_v: np.ndarray) -> np.ndarray:
    """``to_world`` of Mitsuba's ``rectangle`` ([-1, 1]^2, normal +z) spanning ``centre +- half_u +- half_v``;
    it faces ``half_u x half_v``."""
    n = np.cross(half_u, half_v)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = half_u, half_v, n / np.linalg.norm(n), centre
    return T


def _cylinder_mesh(p0, p1, radius, sections: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """Closed cylinder (with caps) from ``p0`` to ``p1`` (mm), outward wound."""
    import trimesh

    m = trimesh.creation.cylinder(radius=float(radius), segment=np.array([p0, p1], float), sections=sections)
    return np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)


def _box_mesh(lo, hi, T_world_frame) -> tuple[np.ndarray, np.ndarray]:
    from .assets import box_mesh

    v, f, _ = box_mesh(np.asarray(lo, float), np.asarray(hi, float))
    return v @ T_world_frame[:3, :3].T + T_world_frame[:3, 3], f


def _sphere_mesh(centre, radius) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=3, radius=float(radius))
    return np.asarray(m.vertices, float) + np.asarray(centre, float), np.asarray(m.faces, np.int64)


def _merged_mesh_dict(pieces: list[tuple[str, np.ndarray, np.ndarray, Any]], surface=_selflit_dict) -> dict[str, Any]:
    """One self-lit mesh from ``(name, vertices, faces, shade)`` pieces; the shade becomes a
    per-vertex colour (Mitsuba ``mesh_attribute``), so the renderer has one emitter, not dozens
    (each emitter instance costs a virtual-call branch per sample).  ``surface``: :func:`_lit_dict` makes
    the colours albedos of one diffuse mesh instead."""
    verts, faces, cols, index = [], [], [], []
    n_v = n_f = 0
    for name, v, f, shade in pieces:
        rgb = np.broadcast_to(np.asarray([shade] * 3 if np.isscalar(shade) else shade, float), (len(v), 3))
        verts.append(v)
        faces.append(f + n_v)
        cols.append(rgb)
        index.append({"name": name, "faces": [n_f, n_f + len(f)]})
        n_v += len(v)
        n_f += len(f)
    return {"type": "mirrorlab_mesh", "vertices": np.concatenate(verts), "faces": np.concatenate(faces),
            "normals": None, "uv": None, "colors": np.concatenate(cols), "pieces": index,
            **surface({"type": "mesh_attribute", "name": "vertex_color"})}


def target_to_world(target, T_world_rig: np.ndarray) -> np.ndarray:
    """``to_world`` of the rectangle shape of a :class:`~mirrorlab.scene.world.FlatTarget` (faces the
    rig: its normal is the target frame's +z; half sizes in the first two columns)."""
    T = target.T_world_target(T_world_rig)
    w, h = target.size_mm
    R = T[:3, :3]
    return rect_T(T[:3, 3], R[:, 0] * w / 2, R[:, 1] * h / 2)


def build_scene_dict(rr, assets: dict[str, str], settings, board_spec: BoardSpec | None,
                     T_world_board: np.ndarray | None, *, seed: int = 0,
                     bodies: dict[str, tuple[np.ndarray, np.ndarray]] | None = None) -> dict[str, Any]:
    """Scene dict of a realised rig (:class:`~mirrorlab.scene.realise.RealRig`) in its world.

    ``assets``: file paths by key (``mirror__<name>`` meshes, ``room__<wall>`` and ``target__<name>``
    textures); ``bodies``: non-reflective CAD body meshes ``(vertices, faces)`` per mirror (mirror frame).
    All self-lit solids (camera bodies, mirror bodies, parts, LEDs) become one mesh ``static__solids``
    with per-vertex colours; its ``pieces`` list says which faces belong to what.  ``settings``: :class:`~mirrorlab.scene.scene.RenderSettings`.
    The board (if any) is an in-memory mesh placed at ``T_world_board``.
    """
    world = rr.scene.world
    lit = bool(settings.lit)
    surface = _lit_dict if lit else _selflit_dict
    d: dict[str, Any] = {"type": "scene", "integrator": integrator_dict(settings)}
    pieces: list[tuple[str, np.ndarray, np.ndarray, Any]] = []
    for name, c in rr.cameras.items():
        d[f"sensor__{name}"] = sensor_dict(camera_render_intrinsics(c), c.T_world_cam, settings.frame_spp,
                                           settings.active_sampler, seed=seed, lens=c.lens)
        pieces += _camera_pieces(name, c)
    for name, m in rr.mirrors.items():
        d[f"mirror__{name}"] = {"type": "ply", "filename": assets[f"mirror__{name}"], "face_normals": False,
                               "to_world": _transform_dict(m.T_world_mirror),
                               "bsdf": mirror_bsdf_dict(rr, name)}
        body = bodies.get(name) if bodies else None
        if body is not None:
            v, f = body
            pieces.append((f"mirror_body__{name}", v @ m.T_world_mirror[:3, :3].T + m.T_world_mirror[:3, 3], f, 0.3))
    pieces += _part_pieces(rr)
    # self-lit: the LEDs are in one mesh with the other solids; lit: they stay emitters, in meshes of their own
    leds = [(f"led__{led.name}", *_sphere_mesh(led.position_mm, led.radius_mm), [led.intensity * v for v in led.colour])
            for led in world.leds]
    if not lit:
        pieces += leds
    if pieces:
        d["static__solids"] = _merged_mesh_dict(pieces, surface)
    if lit:
        d.update(_lit_emitters_dict(leds, world))
    d.update(_room_dict(rr, assets, surface))
    if board_spec is not None and T_world_board is not None:
        d.update(_board_dict(board_spec, np.asarray(T_world_board, float), surface))
    return d


def _camera_pieces(name: str, c) -> list[tuple[str, np.ndarray, np.ndarray, Any]]:
    """The self-lit body of realised camera ``c``: its lens barrel (a closed cylinder) and its housing, behind the
    pinhole (camera frame, +z forward), in the world."""
    T = c.T_world_cam
    z0, z1 = -c.lens_front_mm, -c.lens_front_mm - c.lens_length_mm
    p0 = T[:3, :3] @ [0, 0, z0] + T[:3, 3]
    p1 = T[:3, :3] @ [0, 0, z1] + T[:3, 3]
    bx, by, bz = c.body_size_mm
    return [(f"camera_lens__{name}", *_cylinder_mesh(p1, p0, c.lens_radius_mm), 0.02),
            (f"camera_body__{name}", *_box_mesh([-bx / 2, -by / 2, z1 - bz], [bx / 2, by / 2, z1], T), 0.05)]


def _part_pieces(rr) -> list[tuple[str, np.ndarray, np.ndarray, Any]]:
    """The rig's parts (cylinders and boxes, in the rig's frame or the world's) as self-lit pieces in the world."""
    out = []
    for part in rr.scene.rig.parts:
        T = rr.T_world_rig if part.frame == "rig" else np.eye(4)
        if part.kind == "cylinder":
            p0 = T[:3, :3] @ np.array(part.p0_mm) + T[:3, 3]
            p1 = T[:3, :3] @ np.array(part.p1_mm) + T[:3, 3]
            out.append((f"part__{part.name}", *_cylinder_mesh(p0, p1, part.radius_mm), part.shade))
        else:
            c = np.array(part.centre_mm)
            h = np.array(part.size_mm) / 2
            out.append((f"part__{part.name}", *_box_mesh(c - h, c + h, T), part.shade))
    return out


def _lit_emitters_dict(leds: list[tuple[str, np.ndarray, np.ndarray, Any]], world) -> dict[str, Any]:
    """A lit world's emitters: one shape per LED with a constant radiance, so that the path integrator's emitter
    sampling (next-event estimation) needs no per-vertex radiance (mesh_attribute), which this project has not
    checked under emitter sampling; and the world's lamps (one-sided rectangles)."""
    d: dict[str, Any] = {}
    for name, v, f, rgb in leds:
        d[f"static__{name}"] = {"type": "mirrorlab_mesh", "vertices": v, "faces": f, "normals": None, "uv": None,
                                **_selflit_dict([float(x) for x in rgb])}
    for lamp in world.lamps():
        d[f"light__{lamp.name}"] = {"type": "rectangle", "to_world": _transform_dict(lamp.to_world()),
                                    "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}},
                                    "emitter": {"type": "area", "radiance": {"type": "rgb", "value": list(lamp.radiance)}}}
    return d


def _room_dict(rr, assets: dict[str, str], surface) -> dict[str, Any]:
    """The room's six inward-facing textured walls and the world's flat targets (``surface``: self-lit or lit)."""
    world = rr.scene.world
    lo, hi = world.room.lo, world.room.hi
    c = (lo + hi) / 2
    hx, hy, hz = (hi - lo) / 2
    X, Y, Z = np.eye(3)
    walls = {"floor": (np.array([c[0], c[1], lo[2]]), hx * X, hy * Y),
             "ceiling": (np.array([c[0], c[1], hi[2]]), hx * X, -hy * Y),
             "wall_xmin": (np.array([lo[0], c[1], c[2]]), hy * Y, hz * Z),
             "wall_xmax": (np.array([hi[0], c[1], c[2]]), -hy * Y, hz * Z),
             "wall_ymin": (np.array([c[0], lo[1], c[2]]), -hx * X, hz * Z),
             "wall_ymax": (np.array([c[0], hi[1], c[2]]), hx * X, hz * Z)}
    d: dict[str, Any] = {}
    for wall, (ctr, u, v) in walls.items():
        tex = {"type": "bitmap", "filename": assets[f"room__{wall}"], "raw": True, "filter_type": "bilinear",
               "wrap_mode": "clamp"}
        d[f"room__{wall}"] = {"type": "rectangle", "to_world": _transform_dict(rect_T(ctr, u, v)), **surface(tex)}
    for t in world.targets:
        tex = {"type": "bitmap", "filename": assets[f"target__{t.name}"], "raw": True, "filter_type": "bilinear"}
        d[f"target__{t.name}"] = {"type": "rectangle", "to_world": _transform_dict(target_to_world(t, rr.T_world_rig)),
                                  **surface(tex)}
    return d


def _board_dict(board_spec: BoardSpec, Tb: np.ndarray, surface) -> dict[str, Any]:
    """The board at ``Tb`` (``T_world_board``): its checker (an in-memory mesh with uv), and its margin and back in
    one mesh with per-vertex shades (flat, so no normals needed); the board-frame vertices kept for moving it."""
    from .assets import board_meshes

    parts = board_meshes(board_spec)
    v, f, n, uv = parts["checker"]
    checker = {"type": "mirrorlab_mesh", "vertices": v @ Tb[:3, :3].T + Tb[:3, 3], "faces": f,
               "normals": n @ Tb[:3, :3].T, "uv": uv, "board_vertices": v, "board_normals": n,
               **surface({"type": "checkerboard",
                          "color0": {"type": "rgb", "value": [board_spec.black] * 3},
                          "color1": {"type": "rgb", "value": [board_spec.white] * 3}})}
    vm, fm, nm, _ = parts["margin"]
    vb, fb, nb, _ = parts["back"]
    vv = np.concatenate([vm, vb])
    nn = np.concatenate([nm, nb])
    m = _merged_mesh_dict([("margin", vm, fm, board_spec.white), ("back", vb, fb, 0.2)], surface)
    m.update(vertices=vv @ Tb[:3, :3].T + Tb[:3, 3], normals=nn @ Tb[:3, :3].T, board_vertices=vv, board_normals=nn)
    return {"board__checker": checker, "board__surround": m}
