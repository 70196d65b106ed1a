"""Ground truth of a rendered view: board corners by exact non-central projection through the
ground-truth surface (never from render AOVs), and per-pixel depth and region maps.

Corner visibility: a corner gets a pixel only if its reflection point lies on the stereo part
of the mirror, the pixel is inside the image, the board faces the mirror, and neither the ray
camera -> mirror nor mirror -> corner (nor mirror -> four points 0.3 squares around the corner)
is blocked by anything in the scene.  Otherwise it is ``None`` with a reason.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..dataset.format import REGION_CODES
from ..frames import apply_T, invert_T
from ..geometry.projection import project_points

__all__ = ["REGION_CODES", "CornerTruth", "corner_truth", "led_truth", "board_outline_px", "view_maps"]


@dataclass(frozen=True, eq=False)
class CornerTruth:
    """The ground truth of a board's ``N`` corners (row-major) in one camera: ``px`` ``(N, 2)`` pixels (NaN where
    not visible), ``visible`` ``(N,)``, ``reason`` ``(N,)`` why a corner is not visible (``""`` where it is),
    ``X_world`` ``(N, 3)`` the corners and ``P_world`` ``(N, 3)`` their reflection points on the mirror (mm, world;
    NaN where no reflection point was found), and the board's pose ``T_world_board``."""

    px: np.ndarray
    visible: np.ndarray
    reason: np.ndarray
    X_world: np.ndarray
    P_world: np.ndarray
    T_world_board: np.ndarray


def corner_truth(rr, renderer, camera: str, spec, T_world_board: np.ndarray, *,
                 image_margin_px: float = 3.0) -> CornerTruth:
    """Ground-truth pixels of all board corners in ``camera`` (see the module on visibility)."""
    cam = rr.cameras[camera]
    mir = rr.mirrors[cam.mirror]
    K = cam.intrinsics
    X_board = spec.corners_board()
    X_world = apply_T(T_world_board, X_board)
    T_mirror_world = invert_T(mir.T_world_mirror)
    X_mirror = apply_T(T_mirror_world, X_world)
    T_mc = rr.T_mirror_cam(camera)
    px, refl = project_points(mir.surface, K, T_mc, X_mirror, mir.r_stereo)
    n = len(X_world)
    reason = np.array([""] * n, dtype=object)
    reason[~refl.converged] = "no reflection point on the stereo part"
    inimg = K.in_image(px, image_margin_px)
    reason[(reason == "") & ~inimg] = "outside the image"
    P_world = apply_T(mir.T_world_mirror, refl.point)
    n_board = T_world_board[:3, :3] @ np.array([0.0, 0.0, -1.0])
    facing = np.sum((P_world - X_world) * n_board, axis=1) > 0
    reason[(reason == "") & ~facing] = "board seen from behind"
    todo = np.nonzero(reason == "")[0]
    if todo.size:
        C = np.broadcast_to(cam.T_world_cam[:3, 3], (todo.size, 3))
        blocked_in = renderer.segment_blocked(C, P_world[todo], eps0=0.1, eps1=0.05)
        blocked_out = renderer.segment_blocked(P_world[todo], X_world[todo], eps0=0.05, eps1=0.2)
        sq = spec.square_mm * 0.3
        nb_blocked = np.zeros(todo.size, bool)
        for dx, dy in ((sq, 0), (-sq, 0), (0, sq), (0, -sq)):
            Xn = apply_T(T_world_board, X_board[todo] + [dx, dy, 0.0])
            nb_blocked |= renderer.segment_blocked(P_world[todo], Xn, eps0=0.05, eps1=0.2)
        r = reason[todo]
        r[blocked_in] = "occluded between camera and mirror"
        r[(r == "") & blocked_out] = "occluded between mirror and board"
        r[(r == "") & nb_blocked] = "partly occluded"
        reason[todo] = r
    visible = reason == ""
    px = np.where(visible[:, None], px, np.nan)
    return CornerTruth(px, visible, reason, X_world, P_world, np.asarray(T_world_board, float))


def led_truth(rr, renderer, camera: str, image_margin_px: float = 2.0) -> list[dict[str, Any]]:
    """Ground-truth pixel of each LED's centre in ``camera``, through the stereo part and through
    the inner rim (``None`` with a reason where it has no unoccluded image there)."""
    cam = rr.cameras[camera]
    mir = rr.mirrors[cam.mirror]
    leds = rr.scene.world.leds
    if not leds:
        return []
    X_world = np.array([led.position_mm for led in leds], float)
    T_mirror_world = invert_T(mir.T_world_mirror)
    T_mc = rr.T_mirror_cam(camera)
    out = [{"name": led.name, "colour": list(led.colour), "radius_mm": led.radius_mm,
            "position_world": list(map(float, led.position_mm))} for led in leds]
    for region, rng in (("stereo", mir.r_stereo), ("rim", mir.r_rim)):
        if rng is None:
            for o in out:
                o[f"px_{region}"], o[f"reason_{region}"] = None, "this mirror has no inner rim"
            continue
        x_m = apply_T(T_mirror_world, X_world)
        px, refl = project_points(mir.surface, cam.intrinsics, T_mc, x_m, rng, rim=(region == "rim"))
        P_world = apply_T(mir.T_world_mirror, refl.point)
        ok = refl.converged & cam.intrinsics.in_image(px, image_margin_px)
        C = np.broadcast_to(cam.T_world_cam[:3, 3], X_world.shape)
        blocked_in = renderer.segment_blocked(C, P_world, eps0=0.1, eps1=0.05)
        radius = np.array([led.radius_mm for led in leds])
        d = X_world - P_world
        L = np.linalg.norm(d, axis=1, keepdims=True)
        X_front = P_world + d * (1.0 - (radius[:, None] + 0.2) / np.maximum(L, 1e-9))
        blocked_out = renderer.segment_blocked(P_world, X_front, eps0=0.05, eps1=0.0)
        for i, o in enumerate(out):
            why = (None if ok[i] and not blocked_in[i] and not blocked_out[i] else
                   "no reflection point there" if not refl.converged[i] else
                   "outside the image" if not ok[i] else "occluded")
            o[f"px_{region}"] = None if why else [float(px[i, 0]), float(px[i, 1])]
            o[f"reason_{region}"] = why
    return out


def board_outline_px(rr, camera: str, spec, T_world_board: np.ndarray, *, per_edge: int = 16) -> np.ndarray:
    """Pixels ``(M, 2)`` of points along the board's outer edge (margin included) seen through the
    stereo part of the mirror; NaN where a point has no image there."""
    cam = rr.cameras[camera]
    mir = rr.mirrors[cam.mirror]
    o = spec.outline_board()
    t = np.linspace(0.0, 1.0, per_edge, endpoint=False)[:, None]
    pts = np.concatenate([o[i] + t * (o[(i + 1) % 4] - o[i]) for i in range(4)])
    T_mirror_world = invert_T(mir.T_world_mirror)
    X_m = apply_T(T_mirror_world @ T_world_board, pts)
    px, _ = project_points(mir.surface, cam.intrinsics, rr.T_mirror_cam(camera), X_m, mir.r_stereo)
    return px


def square_px(px: np.ndarray, cols: int, rows: int) -> np.ndarray:
    """Smallest distance (px) from each corner to a visible grid neighbour; NaN if none."""
    g = px.reshape(rows, cols, 2)
    best = np.full((rows, cols), np.inf)
    for axis in (0, 1):
        dd = np.linalg.norm(np.diff(g, axis=axis), axis=-1)
        if axis == 0:
            best[1:] = np.fmin(best[1:], dd)
            best[:-1] = np.fmin(best[:-1], dd)
        else:
            best[:, 1:] = np.fmin(best[:, 1:], dd)
            best[:, :-1] = np.fmin(best[:, :-1], dd)
    best[~np.isfinite(best)] = np.nan
    return best.ravel()


def view_maps(rr, renderer, camera: str, rows_per_chunk: int = 256) -> dict[str, np.ndarray]:
    """Per-pixel maps of ``camera`` at its (scaled) resolution:

    * ``depth`` (float32, mm): length of the reflected ray from the mirror to the world point the
      pixel sees; NaN where the pixel does not see the mirror's stereo part or rim,
    * ``mask`` (uint8, :data:`REGION_CODES`): which mirror region the pixel sees.
    """
    cam = rr.cameras[camera]
    mir = rr.mirrors[cam.mirror]
    K = cam.intrinsics
    prof = mir.design.profile
    names = renderer.shape_names
    # Mitsuba may merge meshes that share a BSDF (both mirrors become one unnamed shape), so a
    # hit counts as the viewed mirror when it is a mirror shape and lies within 1 mm of that
    # mirror's sag range and radius; other mirror hits count as body.
    is_mirrorish = np.array([n.startswith("mirror__") or n == "" for n in names] + [False])
    is_static = np.array([n.split("__")[0] == "static" for n in names] + [False])
    rr_ = np.linspace(prof.inner_radius, prof.outer_radius, 256)
    z_prof = prof.z(rr_)
    z_lo, z_hi = float(z_prof.min()) - 1.0, float(z_prof.max()) + 1.0
    H, W = K.height, K.width
    depth = np.full((H, W), np.nan, np.float32)
    mask = np.zeros((H, W), np.uint8)
    T_mw = invert_T(mir.T_world_mirror)
    R = cam.T_world_cam[:3, :3]
    C = cam.T_world_cam[:3, 3]
    u = np.arange(W, dtype=float)
    for y0 in range(0, H, rows_per_chunk):
        y1 = min(H, y0 + rows_per_chunk)
        uu, vv = np.meshgrid(u, np.arange(y0, y1, dtype=float))
        d_cam = K.rays(np.stack([uu, vv], -1)).reshape(-1, 3)
        d_w = d_cam @ R.T
        o_w = np.broadcast_to(C, d_w.shape)
        hit = renderer.trace(o_w, d_w)
        sh = hit["shape"]
        p_m = apply_T(T_mw, hit["point"])
        r = np.hypot(p_m[:, 0], p_m[:, 1])
        on_viewed = (r <= prof.outer_radius + 1.0) & (p_m[:, 2] >= z_lo) & (p_m[:, 2] <= z_hi)
        m_hit = is_mirrorish[sh] & on_viewed
        other_mirror = is_mirrorish[sh] & ~on_viewed
        # aperture: the ray crosses the viewed mirror's vertex plane inside the aperture radius
        o_m = apply_T(T_mw, C)
        d_m = d_w @ T_mw[:3, :3].T
        with np.errstate(divide="ignore", invalid="ignore"):
            tz = -o_m[2] / d_m[:, 2]
        pz = o_m[None, :2] + tz[:, None] * d_m[:, :2]
        in_ap = (tz > 0) & (np.hypot(pz[:, 0], pz[:, 1]) < prof.aperture_radius) & ~m_hit
        code = np.zeros(len(sh), np.uint8)
        code[(is_static[sh] | other_mirror) & (sh >= 0)] = REGION_CODES["body"]
        code[in_ap] = REGION_CODES["aperture"]
        stereo = m_hit & (r >= prof.stereo_inner_radius)
        rim = m_hit & ~stereo
        code[stereo] = REGION_CODES["stereo"]
        code[rim] = REGION_CODES["rim"]
        dep = np.full(len(sh), np.nan)
        idx = np.nonzero(m_hit)[0]
        if idx.size:
            n = hit["normal"][idx]
            n /= np.linalg.norm(n, axis=1, keepdims=True)
            dd = d_w[idx]
            refl = dd - 2.0 * np.sum(dd * n, axis=1, keepdims=True) * n
            h2 = renderer.trace(hit["point"][idx] + 1e-3 * refl, refl, fields=("t",))
            dep[idx] = h2["t"] + 1e-3
        depth[y0:y1] = dep.reshape(y1 - y0, W)
        mask[y0:y1] = code.reshape(y1 - y0, W)
    return {"depth": depth, "mask": mask}
