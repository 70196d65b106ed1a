"""Vertical-disparity stereo on two panoramas: semi-global matching and metric distance.

The two panoramas share their frame orientation and their viewpoints lie on the panorama ``z``
axis, so a world point appears in one column of both; the upper viewpoint sees it lower, at a
larger row: the disparity ``d = v_upper - v_lower >= 0`` (px) is measured with the *upper*
panorama as reference.  OpenCV's StereoSGBM matches along image rows, so both panoramas are
transposed; the lower one is expanded with ``num_disparities`` extra rows above its top so that
every row of the upper one can find its match.

Distance (mm), two ways:

* ``formula``: Ozawa et al.'s ``Y = B f_v / d``, with ``B`` the distance of the two viewpoints and
  ``f_v`` the panorama's vertical focal length: exact for central sensors on one axis;
* ``rays``: the two pixels' rays (stored with each expansion: exact also for non-central,
  deformed or calibrated mirrors) are intersected (closest approach); ``Y`` is the horizontal
  distance of the midpoint from the stereo axis.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import InputError
from .panorama import Expansion, PanoramaSpec, axis_distance

__all__ = ["MatcherSettings", "StereoPipeline", "DepthResult", "match_vertical", "distance_from_disparity",
           "triangulate_disparity", "depth_colour", "to_grey8", "refine_region"]

_MODES = {"sgbm": 0, "hh": 1, "3way": 2, "hh4": 3}


@dataclass(frozen=True)
class MatcherSettings:
    """StereoSGBM settings (OpenCV names in brackets); ``p1``/``p2`` multiply ``block_size^2``."""

    num_disparities: int = 96     # [numDisparities], multiple of 16
    min_disparity: int = 0        # [minDisparity]
    block_size: int = 5           # [blockSize], odd
    p1: int = 8                   # [P1] = p1 * block_size^2
    p2: int = 32                  # [P2] = p2 * block_size^2
    uniqueness: int = 5           # [uniquenessRatio], %
    speckle_window: int = 100     # [speckleWindowSize]
    speckle_range: int = 2        # [speckleRange]
    disp12_max_diff: int = 1      # [disp12MaxDiff]
    pre_filter_cap: int = 31      # [preFilterCap]
    mode: str = "3way"            # sgbm (5 paths), hh (8 paths), 3way (fast, threads), hh4

    def __post_init__(self) -> None:
        if self.num_disparities < 16 or self.num_disparities % 16:
            raise InputError(f"{self.num_disparities} must be a positive multiple of 16", field="num_disparities")
        if self.block_size < 1 or self.block_size % 2 == 0:
            raise InputError(f"{self.block_size} must be odd and >= 1", field="block_size")
        if self.mode not in _MODES:
            raise InputError(f"unknown mode {self.mode!r} ({', '.join(_MODES)})", field="mode")

    def create(self):
        import cv2

        bs2 = self.block_size * self.block_size
        return cv2.StereoSGBM_create(minDisparity=self.min_disparity, numDisparities=self.num_disparities,
                                     blockSize=self.block_size, P1=self.p1 * bs2, P2=self.p2 * bs2,
                                     disp12MaxDiff=self.disp12_max_diff, preFilterCap=self.pre_filter_cap,
                                     uniquenessRatio=self.uniqueness, speckleWindowSize=self.speckle_window,
                                     speckleRange=self.speckle_range, mode=_MODES[self.mode])

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def to_grey8(img: np.ndarray) -> np.ndarray:
    """8-bit grey of an RGB/grey, 8- or 16-bit image."""
    import cv2

    a = np.asarray(img)
    if a.dtype == np.uint16:
        a = (a >> 8).astype(np.uint8)
    elif a.dtype != np.uint8:
        a = np.clip(np.asarray(a, float) * 255.0, 0, 255).astype(np.uint8)
    if a.ndim == 3:
        a = cv2.cvtColor(np.ascontiguousarray(a[..., :3]), cv2.COLOR_RGB2GRAY)
    return a


def match_vertical(pano_upper: np.ndarray, pano_lower_ext: np.ndarray, settings: MatcherSettings,
                   valid_upper: np.ndarray | None = None, valid_lower_ext: np.ndarray | None = None,
                   matcher=None) -> np.ndarray:
    """Disparity ``(H, W)`` float32 px (NaN: no match) of the upper panorama ``(H, W)`` against the
    lower one ``(H + D, W)`` whose first ``D = num_disparities + min_disparity`` rows lie above
    the upper's first row (same ``f_v``)."""
    D = settings.num_disparities + settings.min_disparity
    H, W = pano_upper.shape[:2]
    if pano_lower_ext.shape[:2] != (H + D, W):
        raise InputError(f"lower panorama is {pano_lower_ext.shape[1]}x{pano_lower_ext.shape[0]}, expected {W}x{H + D} "
                         f"(the upper's size plus {D} rows on top)", field="pano_lower")
    left = np.zeros((W, H + D), np.uint8)
    left[:, D:] = pano_upper.T
    right = np.ascontiguousarray(pano_lower_ext.T)
    m = matcher if matcher is not None else settings.create()
    raw = m.compute(left, right)[:, D:].T          # (H, W) int16, 1/16 px
    d = raw.astype(np.float32) / 16.0
    bad = raw < settings.min_disparity * 16
    if valid_upper is not None:
        bad |= ~valid_upper
    if valid_lower_ext is not None:
        # the matched row (v - d) of the lower panorama must see its mirror
        rows = np.clip(np.rint(np.arange(H)[:, None] - d + D).astype(int), 0, H + D - 1)
        bad |= ~np.take_along_axis(valid_lower_ext, rows, axis=0)
    d[bad] = np.nan
    return d


def distance_from_disparity(disparity: np.ndarray, f_v: float, baseline_mm: float) -> np.ndarray:
    """Ozawa et al.'s ``Y = B f / (u2 - u1)``: horizontal distance (mm) from the axis; NaN for ``d <= 0``."""
    d = np.asarray(disparity, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(d > 0, baseline_mm * f_v / d, np.nan)


def disparity_from_distance(distance_mm: np.ndarray, f_v: float, baseline_mm: float) -> np.ndarray:
    return baseline_mm * f_v / np.asarray(distance_mm, float)


def triangulate_disparity(exp_upper: Expansion, exp_lower: Expansion, disparity: np.ndarray,
                          rows: np.ndarray | None = None, cols: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Closest approach of the rays of upper pixel ``(u, v)`` and lower pixel ``(u, v - d)``.

    Returns ``point`` ``(..., 3)`` (rig frame, mm), ``distance`` (horizontal distance from the upper
    panorama's axis, mm) and ``gap`` (ray distance at closest approach, mm); for all pixels, or for
    the pixels ``rows``, ``cols`` (index arrays into the upper panorama) only.  Float64 throughout
    (float32 loses 0.4 % at 15 m in ``a c - b^2`` of nearly parallel rays).  The lower ray at a
    fractional row is interpolated linearly.  :func:`mirrorlab.stereo.kernels.triangulated_distance`
    is the compiled equivalent for whole maps (distance only).
    """
    d = np.asarray(disparity)
    if rows is None:
        H, W = d.shape
        ft = np.float64
        o1 = exp_upper.ray_origin[exp_upper.extra_top:exp_upper.extra_top + H].astype(ft)
        d1 = exp_upper.ray_direction[exp_upper.extra_top:exp_upper.extra_top + H].astype(ft)
        dd = d.astype(ft)
        cols = np.broadcast_to(np.arange(W), (H, W))
        vl = np.arange(H, dtype=ft)[:, None] - np.nan_to_num(dd) + exp_lower.extra_top
    else:
        ft = np.float64
        dd = d[rows, cols].astype(ft)
        vu = rows + exp_upper.extra_top
        o1 = exp_upper.ray_origin[vu, cols].astype(ft)
        d1 = exp_upper.ray_direction[vu, cols].astype(ft)
        vl = rows - np.nan_to_num(dd) + exp_lower.extra_top
    ok = np.isfinite(dd)
    n = exp_lower.ray_origin.shape[0]
    v0 = np.clip(np.floor(vl).astype(np.intp), 0, n - 2)
    w = np.clip(vl - v0, 0.0, 1.0).astype(ft)[..., None]
    Lo, Ld = exp_lower.ray_origin.astype(ft), exp_lower.ray_direction.astype(ft)
    o2 = Lo[v0, cols] * (1 - w) + Lo[v0 + 1, cols] * w
    d2 = Ld[v0, cols] * (1 - w) + Ld[v0 + 1, cols] * w
    ok &= exp_lower.valid[v0, cols] & exp_lower.valid[v0 + 1, cols]     # both rows see the mirror
    # closest approach of o1 + t1 d1 and o2 + t2 d2
    wv = o1 - o2
    a = np.einsum("...i,...i->...", d1, d1)
    b = np.einsum("...i,...i->...", d1, d2)
    c = np.einsum("...i,...i->...", d2, d2)
    e1 = np.einsum("...i,...i->...", d1, wv)
    e2 = np.einsum("...i,...i->...", d2, wv)
    den = a * c - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        good = ok & (den > 1e-12)
        t1 = np.where(good, (b * e2 - c * e1) / den, np.nan)
        t2 = np.where(good, (a * e2 - b * e1) / den, np.nan)
    p1 = o1 + t1[..., None] * d1
    p2 = o2 + t2[..., None] * d2
    mid = 0.5 * (p1 + p2)
    gap = np.linalg.norm(p1 - p2, axis=-1)
    dist = axis_distance(mid, exp_upper.T_rig_pano)
    dist[~good] = np.nan
    return {"point": mid, "distance": dist, "gap": np.where(good, gap, np.nan)}


def depth_colour(distance_mm: np.ndarray, range_mm: tuple[float, float] = (500.0, 10000.0)) -> np.ndarray:
    """RGB uint8 depth image after Ozawa et al. Fig. 17: distance as hue (red near, through
    yellow and green, to blue far; logarithmic between ``range_mm``), no match black."""
    import cv2

    d = np.asarray(distance_mm, float)
    ok = np.isfinite(d) & (d > 0)
    lo, hi = math.log(range_mm[0]), math.log(range_mm[1])
    s = np.clip((np.log(np.where(ok, d, range_mm[0])) - lo) / (hi - lo), 0.0, 1.0)
    hsv = np.zeros(d.shape + (3,), np.uint8)
    hsv[..., 0] = np.rint(s * 120).astype(np.uint8)        # OpenCV hue 0..180: 0 red .. 120 blue
    hsv[..., 1] = 255
    hsv[..., 2] = np.where(ok, 255, 0).astype(np.uint8)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)


@dataclass
class DepthResult:
    pano_upper: np.ndarray
    pano_lower: np.ndarray          # the lower panorama on the upper's rows (extra rows removed)
    disparity: np.ndarray           # (H, W) px, NaN: no match
    distance_mm: np.ndarray         # (H, W) horizontal distance from the axis, NaN: no match
    method: str
    timing_s: dict[str, float] = field(default_factory=dict)
    pano_lower_ext: np.ndarray | None = None   # with the extra rows on top (what was matched)

    @property
    def valid_fraction(self) -> float:
        return float(np.isfinite(self.distance_mm).mean())


class StereoPipeline:
    """Expansion + SGM + distance for one rig geometry (the expansion maps are made once).

    ``distance``: ``formula``, ``rays`` or ``auto`` (``formula`` for central expansions, ``rays``
    for model-based ones).
    """

    def __init__(self, geometry, spec: PanoramaSpec, matcher: MatcherSettings | None = None, method: str = "auto",
                 distance: str = "auto", radius_mm: float = 3000.0, progress=None, expansions=None):
        from .geometry import expand

        self.geometry = geometry
        self.spec = spec
        self.matcher = matcher or MatcherSettings()
        self.upper, self.lower = geometry.upper_lower()
        D = self.matcher.num_disparities + self.matcher.min_disparity
        t0 = time.perf_counter()
        if expansions is not None:
            self.exp_upper, self.exp_lower = expansions
        else:
            self.exp_upper = expand(geometry, self.upper, spec, method, radius_mm, 0, progress)
            self.exp_lower = expand(geometry, self.lower, spec, method, radius_mm, D, progress)
        self.prepare_s = time.perf_counter() - t0
        if self.exp_lower.extra_top != D or self.exp_upper.extra_top != 0:
            raise InputError("expansions do not match the matcher's disparity range", field="expansions")
        self.method = self.exp_upper.method
        self.distance = ("formula" if self.method == "central" else "rays") if distance == "auto" else distance
        if self.distance not in ("formula", "rays"):
            raise InputError(f"unknown distance method {distance!r} (formula, rays, auto)", field="--distance")
        self.baseline_mm = float(np.linalg.norm(self.exp_upper.viewpoint_rig - self.exp_lower.viewpoint_rig))
        self._sgbm = self.matcher.create()

    def panoramas(self, img_upper: np.ndarray, img_lower: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grey 8-bit panoramas (expanded first, then converted: the panorama is smaller than the image)."""
        return to_grey8(self.exp_upper.apply(img_upper)), to_grey8(self.exp_lower.apply(img_lower))

    def run(self, img_upper: np.ndarray, img_lower: np.ndarray) -> DepthResult:
        """Depth of one frame: images of the upper and the lower camera (RGB or grey)."""
        if img_upper.shape[:2] != img_lower.shape[:2] and self.exp_upper.image_size == self.exp_lower.image_size:
            raise InputError(f"the two images differ in size ({img_upper.shape[1]}x{img_upper.shape[0]} and "
                             f"{img_lower.shape[1]}x{img_lower.shape[0]})", field="images")
        t = [time.perf_counter()]
        pu, pl = self.panoramas(img_upper, img_lower)
        t.append(time.perf_counter())
        d = match_vertical(pu, pl, self.matcher, self.exp_upper.valid, self.exp_lower.valid, matcher=self._sgbm)
        t.append(time.perf_counter())
        if self.distance == "formula":
            dist = distance_from_disparity(d, self.spec.f_v, self.baseline_mm)
        else:
            from . import kernels

            dist = (kernels.triangulated_distance(self.exp_upper, self.exp_lower, d) if kernels.available()
                    else triangulate_disparity(self.exp_upper, self.exp_lower, d)["distance"])
        t.append(time.perf_counter())
        D = self.exp_lower.extra_top
        return DepthResult(pu, pl[D:], d, dist.astype(np.float32), self.distance,
                           {"expansion": t[1] - t[0], "matching": t[2] - t[1], "distance": t[3] - t[2], "total": t[3] - t[0]},
                           pl)

    def distance_at(self, u: float, v: float, disparity: float) -> float:
        """Distance (mm) of upper pixel ``(u, v)`` (nearest pixel's ray) with a given sub-pixel disparity."""
        if not np.isfinite(disparity):
            return float("nan")
        if self.distance == "formula":
            return float(distance_from_disparity(np.array([disparity]), self.spec.f_v, self.baseline_mm)[0])
        H, W = self.exp_upper.map_x.shape[0] - self.exp_upper.extra_top, self.spec.width
        r, c = int(np.clip(round(v), 0, H - 1)), int(round(u)) % W
        dm = np.full((H, W), np.nan)
        dm[r, c] = disparity
        return float(triangulate_disparity(self.exp_upper, self.exp_lower, dm, np.array([r]), np.array([c]))["distance"][0])


def refine_region(pano_upper: np.ndarray, pano_lower_ext: np.ndarray, extra_top: int, mask: np.ndarray,
                  disparity: np.ndarray, centre_uv: tuple[float, float], iters: int = 15) -> dict[str, Any] | None:
    """Sub-pixel disparity of a planar region by direct photometric alignment.

    Model over the pixels of ``mask`` (upper panorama): ``d(u, v) = d0 + g_u (u - u_c) + g_v (v - v_c)``
    and ``I_upper(u, v) = alpha I_lower(u, v - d) + beta`` (gain and offset), solved by Gauss-Newton
    with Huber weights from a robust plane fit of the SGM disparities, with the lower panorama
    interpolated linearly along its columns.  Returns ``d0`` at ``centre_uv`` (px), its standard
    error, the residual rms (grey levels) and the pixel count; None if too few pixels.
    """
    v, u = np.nonzero(mask)
    dv = disparity[v, u]
    ok = np.isfinite(dv)
    if ok.sum() < 30:
        return None
    uc, vc = centre_uv
    A = np.stack([np.ones(len(u)), u - uc, v - vc], 1).astype(float)
    # robust plane through the SGM disparities
    sel = ok.copy()
    p = np.array([np.median(dv[ok]), 0.0, 0.0])
    for _ in range(3):
        p = np.linalg.lstsq(A[sel], dv[sel], rcond=None)[0]
        res = np.abs(A @ p - np.where(ok, dv, np.inf))
        sel = ok & (res < max(1.0, 3.0 * 1.4826 * np.median(res[ok])))
        if sel.sum() < 30:
            return None
    import cv2

    Iu = pano_upper[v, u].astype(float)
    L = np.ascontiguousarray(pano_lower_ext, np.float32)
    uu = u.astype(np.float32)[None, :]

    def sample(y):   # bicubic: linear interpolation biases sub-pixel shifts by a few hundredths of a pixel
        return cv2.remap(L, uu, y.astype(np.float32)[None, :], cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)[0].astype(float)

    alpha, beta = 1.0, 0.0
    sig = None
    for _ in range(iters):
        y = v + extra_top - (A @ p)
        Ly = sample(y)
        Gy = sample(y + 0.5) - sample(y - 0.5)
        r = alpha * Ly + beta - Iu
        s = 1.4826 * np.median(np.abs(r - np.median(r))) + 1e-6
        k = 1.5 * s
        wt = k / np.maximum(np.abs(r), k)
        # d r / d p = -alpha Gy A ; d r / d alpha = Ly ; d r / d beta = 1
        J = np.concatenate([-(alpha * Gy)[:, None] * A, Ly[:, None], np.ones((len(u), 1))], 1)
        H = J.T @ (J * wt[:, None])
        g = J.T @ (wt * r)
        try:
            step = -np.linalg.solve(H, g)
        except np.linalg.LinAlgError:
            return None
        step[:3] = np.clip(step[:3], -2.0, 2.0)
        p = p + step[:3]
        alpha, beta = alpha + step[3], beta + step[4]
        sig = float(np.sqrt(np.sum(wt * r * r) / max(1, len(r) - 5)))
        if np.max(np.abs(step[:3])) < 1e-4:
            break
    cov = np.linalg.inv(H) * sig ** 2
    return {"d0_px": float(p[0]), "d0_se_px": float(np.sqrt(cov[0, 0])), "gradient": [float(p[1]), float(p[2])],
            "gain": float(alpha), "offset": float(beta), "residual_rms": sig, "pixels": int(len(u))}
