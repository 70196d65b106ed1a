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
from .panorama import Expansion, PanoramaSpec

__all__ = ["MatcherSettings", "StereoPipeline", "DepthResult", "match_vertical", "distance_from_disparity",
           "triangulate_disparity", "depth_colour", "to_grey8"]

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
    panorama's axis, mm) and ``gap`` (ray distance at closest approach, mm); for all pixels
    (float32 arithmetic), or for the pixels ``rows``, ``cols`` (index arrays into the upper
    panorama) only (float64).  The lower ray at a fractional row is interpolated linearly.
    """
    d = np.asarray(disparity)
    if rows is None:
        H, W = d.shape
        ft = np.float32
        o1 = exp_upper.ray_origin[exp_upper.extra_top:exp_upper.extra_top + H]
        d1 = exp_upper.ray_direction[exp_upper.extra_top:exp_upper.extra_top + H]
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
    Lo, Ld = exp_lower.ray_origin, exp_lower.ray_direction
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
    T = exp_upper.T_rig_pano
    rel = mid - T[:3, 3].astype(ft)
    z = T[:3, 2].astype(ft)
    horiz = rel - (rel @ z)[..., None] * z
    dist = np.linalg.norm(horiz, axis=-1)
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
            dist = triangulate_disparity(self.exp_upper, self.exp_lower, d)["distance"]
        t.append(time.perf_counter())
        D = self.exp_lower.extra_top
        return DepthResult(pu, pl[D:], d, dist.astype(np.float32), self.distance,
                           {"expansion": t[1] - t[0], "matching": t[2] - t[1], "distance": t[3] - t[2], "total": t[3] - t[0]})
