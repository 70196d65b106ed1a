"""The mirror's outer rim in a catadioptric image: its centre, as a user of a central expansion measures it.

Ozawa et al.'s closed-form expansion places the image point of a world point relative to
``(x_c, y_c)``, "the image center coordinates": in practice the centre of the mirror's circular
image, found in the picture after assembly.  :func:`detect_rim` measures it from the image alone:

1. ``n_rays`` rays from a guess of the centre; along each, the grey image is sampled every
   ``step_px`` over the radii ``r_search`` (px) that hold the rim's edge and, outside it, a
   uniform border (the mirror's holder) for any centre within about a quarter of that range of the guess;
2. the profile is smoothed (Gaussian, ``smooth_px``) and differentiated; the outer quarter of the
   search range is the border, its spread sets the noise of the derivative; the edge is the
   *outermost* peak of ``|dI/dr|`` above ``k_sigma`` times that noise and above ``min_fraction``
   of the ray's largest peak (the first strong change coming in from the uniform border: texture
   inside the mirror does not count), placed to sub-sample precision by a parabola through the
   peak and its two neighbours;
3. an ellipse is fitted to the edge points by linear least squares (conic ``A x^2 + B xy + C y^2 +
   D x + E y = 1`` in coordinates about the points' mean), refitted without the points whose
   distance from it exceeds ``reject_sigma`` robust standard deviations (median absolute
   deviation), until none is dropped.

The centre of the fitted ellipse is the image of the rim's centre only up to the perspective
bias of a tilted circle (of order ``f * tilt * (R / Z)^2``: about 0.2 px for the Ozawa rig's
1 mrad and ``R / Z = 0.22``); that is part of the method being modelled, not of the detector.

Pure array code (numpy; OpenCV's ``remap`` samples the profiles).  Pixels in OpenCV's convention:
the centre of the top-left pixel is ``(0, 0)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InputError

__all__ = ["RimFit", "EllipseFit", "detect_rim", "find_rim", "rim_edge_points", "fit_ellipse", "fit_ellipse_robust"]


@dataclass(frozen=True)
class EllipseFit:
    """An ellipse (px): centre ``(x, y)``, semi-axes ``(a, b)`` with ``a >= b``, ``angle_rad`` of the
    ``a`` axis from ``+x``; ``rms_px``: rms distance of the points used from it."""

    centre: tuple[float, float]
    axes: tuple[float, float]
    angle_rad: float
    rms_px: float
    n_points: int

    def distance(self, pts: np.ndarray) -> np.ndarray:
        """Approximate distance (px) of points ``(N, 2)`` from the ellipse: the radial excess in the
        ellipse's own frame, ``(s - 1) * sqrt(a b)`` with ``s = sqrt((x/a)^2 + (y/b)^2)``."""
        p = np.asarray(pts, float) - self.centre
        c, s = math.cos(self.angle_rad), math.sin(self.angle_rad)
        x = p[:, 0] * c + p[:, 1] * s
        y = -p[:, 0] * s + p[:, 1] * c
        a, b = self.axes
        return (np.hypot(x / a, y / b) - 1.0) * math.sqrt(a * b)

    def to_dict(self) -> dict[str, Any]:
        return {"centre_px": list(self.centre), "axes_px": list(self.axes), "angle_rad": self.angle_rad,
                "rms_px": self.rms_px, "n_points": self.n_points}


@dataclass(frozen=True)
class RimFit:
    """:func:`detect_rim`'s result: the fitted ``ellipse``, how many rays gave an edge, how many of
    those the robust fit kept, and the guess it started from."""

    ellipse: EllipseFit
    n_rays: int
    n_edges: int
    guess: tuple[float, float]

    @property
    def centre(self) -> tuple[float, float]:
        return self.ellipse.centre

    def to_dict(self) -> dict[str, Any]:
        return {**self.ellipse.to_dict(), "n_rays": self.n_rays, "n_edges": self.n_edges, "guess_px": list(self.guess)}


def fit_ellipse(pts: np.ndarray) -> EllipseFit:
    """Linear least-squares ellipse through points ``(N >= 5, 2)`` (px); :class:`InputError` when the
    points do not determine an ellipse."""
    p = np.asarray(pts, float)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 5:
        raise InputError(f"an ellipse needs at least 5 points (N, 2), got shape {p.shape}", field="points")
    m = p.mean(axis=0)
    s = float(np.sqrt(((p - m) ** 2).sum(axis=1).mean()))
    if not s > 0:
        raise InputError("the points coincide", field="points")
    x, y = ((p - m) / s).T
    if np.linalg.svd(np.stack([x, y], 1), compute_uv=False)[-1] < 1e-6 * math.sqrt(len(p)):
        raise InputError("the points lie on a line", field="points")
    M = np.stack([x * x, x * y, y * y, x, y], axis=1)
    coef, *_ = np.linalg.lstsq(M, np.ones(len(p)), rcond=None)
    A, B, C, D, E = coef
    det = 4 * A * C - B * B
    if not det > 0:
        raise InputError("the points do not lie on an ellipse", field="points")
    # centre: gradient of the conic is zero
    x0 = (B * E - 2 * C * D) / det
    y0 = (B * D - 2 * A * E) / det
    # value of the conic at the centre: A x0^2 + B x0 y0 + C y0^2 + D x0 + E y0 - 1 = -k
    k = 1.0 - (A * x0 * x0 + B * x0 * y0 + C * y0 * y0 + D * x0 + E * y0)
    w, V = np.linalg.eigh(np.array([[A, B / 2], [B / 2, C]]))
    if not (k > 0 and np.all(w > 0)):
        raise InputError("the points do not lie on an ellipse", field="points")
    semi = np.sqrt(k / w) * s            # w ascending: the first is the major axis
    ang = math.atan2(V[1, 0], V[0, 0])
    ang = (ang + math.pi / 2) % math.pi - math.pi / 2
    e = EllipseFit((float(m[0] + x0 * s), float(m[1] + y0 * s)), (float(semi[0]), float(semi[1])), ang, 0.0, len(p))
    d = e.distance(p)
    return EllipseFit(e.centre, e.axes, e.angle_rad, float(np.sqrt(np.mean(d * d))), len(p))


def fit_ellipse_robust(pts: np.ndarray, reject_sigma: float = 3.0, max_rounds: int = 10) -> tuple[EllipseFit, np.ndarray]:
    """:func:`fit_ellipse` refitted without points farther than ``reject_sigma`` robust standard
    deviations (1.4826 median absolute distance) until none is dropped; returns the fit and the mask of the points kept."""
    p = np.asarray(pts, float)
    keep = np.ones(len(p), bool)
    e = fit_ellipse(p)
    for _ in range(max_rounds):
        d = np.abs(e.distance(p))
        sigma = 1.4826 * float(np.median(d[keep]))
        new = d <= max(reject_sigma * sigma, 1e-6)
        if new.sum() < 5 or np.array_equal(new, keep):
            break
        keep = new
        e = fit_ellipse(p[keep])
    return e, keep


def _grey(image: np.ndarray) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim == 3:
        a = a[..., :3].astype(np.float32).mean(axis=-1)
    elif a.ndim != 2:
        raise InputError(f"an image (H, W) or (H, W, C) is needed, got shape {a.shape}", field="image")
    return np.ascontiguousarray(a, np.float32)


def rim_edge_points(image: np.ndarray, guess: tuple[float, float], r_search: tuple[float, float], n_rays: int = 720,
                    step_px: float = 0.25, smooth_px: float = 1.5, k_sigma: float = 8.0,
                    min_fraction: float = 0.3) -> np.ndarray:
    """Edge points ``(N, 2)`` (px) of the rim, at most one per ray (module doc, steps 1-2); rays whose
    profile leaves the image or has no significant edge give none."""
    import cv2

    g = _grey(image)
    r0, r1 = (float(v) for v in r_search)
    if not (0 < r0 < r1):
        raise InputError(f"search radii must satisfy 0 < min < max, got {r0}, {r1}", field="r_search")
    if n_rays < 5:
        raise InputError(f"at least 5 rays are needed, got {n_rays}", field="n_rays")
    H, W = g.shape
    r = np.arange(r0, r1 + 0.5 * step_px, step_px)
    th = np.linspace(0.0, 2 * math.pi, n_rays, endpoint=False)
    X = (guess[0] + np.cos(th)[:, None] * r[None, :]).astype(np.float32)
    Y = (guess[1] + np.sin(th)[:, None] * r[None, :]).astype(np.float32)
    inside = (X.min(1) >= 0) & (Y.min(1) >= 0) & (X.max(1) <= W - 1) & (Y.max(1) <= H - 1)
    prof = cv2.remap(g, X, Y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(float)
    # Gaussian smoothing along each ray, then the derivative (central differences), per px
    sig = smooth_px / step_px
    h = int(math.ceil(3 * sig))
    k = np.exp(-0.5 * (np.arange(-h, h + 1) / sig) ** 2)
    k /= k.sum()
    pad = np.pad(prof, ((0, 0), (h, h)), mode="edge")
    sm = np.stack([np.convolve(row, k, mode="valid") for row in pad])
    der = np.zeros_like(sm)
    der[:, 1:-1] = (sm[:, 2:] - sm[:, :-2]) / (2 * step_px)
    mag = np.abs(der)
    n = len(r)
    border = slice(int(0.75 * n), n - h - 1)                       # outer quarter: the uniform border
    noise = 1.4826 * np.median(np.abs(der[:, border] - np.median(der[:, border], axis=1, keepdims=True)), axis=1)
    out = []
    for i in np.flatnonzero(inside):
        m = mag[i]
        lim = max(k_sigma * noise[i], min_fraction * m[h + 1:n - h - 1].max(), 1e-12)
        peaks = np.flatnonzero((m[1:-1] >= m[:-2]) & (m[1:-1] > m[2:]) & (m[1:-1] > lim)) + 1
        peaks = peaks[(peaks > h) & (peaks < int(0.75 * n))]
        if not peaks.size:
            continue
        j = peaks[-1]
        # the peak's lobe: contiguous samples above half its height; its centroid of |dI/dr| (less
        # sensitive to the noise of single samples than a parabola through three of them)
        lo = j
        while lo > 0 and m[lo - 1] > 0.5 * m[j] and m[lo - 1] <= m[lo] * 1.0001 + 1e-12:
            lo -= 1
        hi = j
        while hi < n - 1 and m[hi + 1] > 0.5 * m[j] and m[hi + 1] <= m[hi] * 1.0001 + 1e-12:
            hi += 1
        w = m[lo:hi + 1] - 0.5 * m[j]
        rr = float((r[lo:hi + 1] * w).sum() / w.sum())
        out.append((guess[0] + rr * math.cos(th[i]), guess[1] + rr * math.sin(th[i])))
    return np.array(out, float).reshape(-1, 2)


def detect_rim(image: np.ndarray, guess: tuple[float, float], r_search: tuple[float, float], n_rays: int = 720,
               step_px: float = 0.25, smooth_px: float = 1.5, k_sigma: float = 8.0, min_fraction: float = 0.3,
               reject_sigma: float = 3.0, min_edges: int = 20) -> RimFit:
    """The rim's ellipse in ``image`` (``(H, W)`` or ``(H, W, C)``, any dtype): edge points along rays from
    ``guess`` over ``r_search`` (px), robust ellipse fit (module doc).  :class:`InputError` when fewer
    than ``min_edges`` rays find an edge."""
    guess = (float(guess[0]), float(guess[1]))
    pts = rim_edge_points(image, guess, r_search, n_rays, step_px, smooth_px, k_sigma, min_fraction)
    if len(pts) < max(5, min_edges):
        raise InputError(f"only {len(pts)} of {n_rays} rays from ({guess[0]:.1f}, {guess[1]:.1f}) found the rim's "
                         f"edge between {r_search[0]:.1f} and {r_search[1]:.1f} px", field="image")
    e, keep = fit_ellipse_robust(pts, reject_sigma)
    return RimFit(e, int(n_rays), int(keep.sum()), guess)


def find_rim(image: np.ndarray, guess: tuple[float, float] | None = None, min_edges: int = 40,
             min_axis_ratio: float = 0.95, rms_px: float = 0.3, rms_frac: float = 1e-3) -> tuple[RimFit | None, str]:
    """The mirror's rim without a radius guess: :func:`detect_rim` over search windows ``(r, 1.35 r)``
    (``r`` from 15 % of the image's smaller side, in steps of 12 %, while the window fits in the image's
    half-diagonal) from ``guess`` (default the image centre).

    A window's fit counts when it is a near circle (axis ratio >= ``min_axis_ratio``: a catadioptric
    camera looks at its mirror nearly along the axis), at least ``min_edges`` rays kept an edge, and the
    edges lie on it (rms <= ``rms_px + rms_frac * radius``): texture inside the mirror gives scattered
    edges, the rim a clean curve.  Of those, the one with the most edges (then the smallest rms) is
    refined with a window of +-15 % about its own radius and centre.  Returns ``(fit, why)``: ``None``
    and the reason when no window gives a rim."""
    g = _grey(image)
    H, W = g.shape
    c0 = ((W - 1) / 2.0, (H - 1) / 2.0) if guess is None else (float(guess[0]), float(guess[1]))

    def good(f: RimFit) -> bool:
        a, b = f.ellipse.axes
        return (b / a >= min_axis_ratio and f.n_edges >= min_edges
                and f.ellipse.rms_px <= rms_px + rms_frac * math.sqrt(a * b))

    best: RimFit | None = None
    r0 = 0.15 * min(W, H)
    tried = 0
    while 1.35 * r0 < 0.5 * math.hypot(W, H):
        tried += 1
        try:
            f = detect_rim(g, c0, (r0, 1.35 * r0), min_edges=min_edges)
        except InputError:
            f = None
        if f is not None and good(f) and (best is None or (f.n_edges, -f.ellipse.rms_px) > (best.n_edges, -best.ellipse.rms_px)):
            best = f
        r0 *= 1.12
    if best is None:
        return None, (f"no rim: none of {tried} search windows from ({c0[0]:.0f}, {c0[1]:.0f}) px gave a near-circular "
                      f"edge of at least {min_edges} rays")
    R = math.sqrt(best.ellipse.axes[0] * best.ellipse.axes[1])
    try:
        f = detect_rim(g, best.centre, (0.85 * R, 1.15 * R), min_edges=min_edges)
        if good(f):
            best = f
    except InputError:
        pass
    return best, "found"
