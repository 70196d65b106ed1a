"""A calibration in the formats other tools read: OCamCalib, OpenCV omnidir, Kalibr, and a per-pixel ray table.

The calibrated model is non-central (each pixel's ray leaves the mirror at its own point).  The
central formats (OCamCalib's Taylor model, Mei's unified model of OpenCV omnidir and Kalibr's
``omni-radtan``) give every ray one origin, so each export is a *fit* to the model, and its file
comes with the fit's residual in px against the non-central model over the mirror region:

* samples: pixels on a grid over the part of the image where the camera's rays meet the modelled
  mirror (inside the rim where a single-mirror calibration found one) and, where the CALIB.json has
  its corners (``solver_inputs.observations``), within their radii about the mirror axis's image
  (5 % margin): the fit and its residual are over where the calibration has data; the residual over
  the whole mirror region (where the central model extrapolates) is reported beside it
  (``whole_mirror_region``); each pixel's reflected ray (origin on the mirror, direction) in the
  camera frame (mm);
* the central model's viewpoint: the point nearest to all those rays (least squares);
  ``noncentrality_mm``: how far the rays pass from it (rms, max);
* residual: the central model's pixel of a point on each ray, against the pixel the ray belongs
  to -- at infinity (the direction alone) and at 1000 and 300 mm from the viewpoint, where the
  rays' spread shows.

Frames.  A mirror reverses handedness: seen through it, directions to the right of the image
centre point right and directions below it point down, while the centre looks back at the camera
(``-z`` of the camera frame, x right, y down, z forward).  So the central models' frames are
mirror images of the camera frame, and each file records its ``T_cam_model`` (a 4x4 whose
rotation part has determinant -1; origin the viewpoint):

* omnidir / Kalibr (Mei: ``m = (x, y) / (z + xi)``, the centre at ``+z``): ``model = R (x, y, -z)_cam``;
* OCamCalib (cam2world ``(u, v, ss(rho))`` with ``u`` along rows, ``v`` along columns, ``ss(0) < 0``
  looking back along the axis): ``model = R (y, x, z)_cam``;

``R`` a small fitted rotation (the camera is never exactly on the mirror's axis).  For planar
boards the handedness is invisible (a board pose absorbs it), which is why these tools calibrate
catadioptric cameras at all.

Pure array code (numpy/scipy) apart from :func:`write_export` and the readers; OpenCV only to write
and read omnidir's YAML.  Units: mm, rad, px (OpenCV convention: the top-left pixel's centre is (0, 0)).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple

import numpy as np

from ..errors import InputError
from ..geometry.projection import backproject
from ..geometry.rig import RigModel
from ..serialize import write_json_atomic
from .calibration import Calibration

__all__ = ["FORMATS", "camera_rays", "CameraRays", "fit_ocamcalib", "fit_mei", "OcamModel",
           "MeiModel", "read_ocamcalib", "read_omnidir", "read_kalibr", "export_calibration", "ExportReport", "PixelErrors",
           "mei_project", "ocam_world2cam", "ocam_cam2world"]

FORMATS = ("ocamcalib", "omnidir", "kalibr", "rays")
EVAL_DISTANCES_MM = (1000.0, 300.0)

#: the fixed part of each central model's frame (camera -> model, before the fitted rotation)
FLIP_MEI = np.diag([1.0, 1.0, -1.0])
PERM_OCAM = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True, eq=False)
class CameraRays:
    """Reflected rays of pixels, camera frame: ``px`` ``(N, 2)``, ``origin_mm`` / ``direction`` ``(N, 3)``."""

    px: np.ndarray
    origin_mm: np.ndarray
    direction: np.ndarray


def _in_rim(px: np.ndarray, rim: Mapping[str, Any] | None) -> np.ndarray:
    if not rim:
        return np.ones(len(px), bool)
    c = np.asarray(rim["centre_px"], float)
    return np.hypot(px[:, 0] - c[0], px[:, 1] - c[1]) <= rim["radius_px"]


def camera_rays(rig: RigModel, camera: int | str, px: np.ndarray, rim: Mapping[str, Any] | None = None
                ) -> tuple[CameraRays, np.ndarray]:
    """Rays of pixels ``px`` ``(N, 2)`` through camera ``camera``'s mirror, and which pixels have one
    (the camera ray meets the modelled mirror within its radii, and lies inside ``rim`` when given: a
    single-mirror calibration's image rim, ``centre_px`` and ``radius_px``)."""
    c = rig.camera_index(camera)
    m = rig.mirror_of(c)
    surf, (r_lo, r_hi) = rig.surfaces[m], rig.r_ranges[m]
    T_mc = rig.T_mirror_cam(c)
    bp = backproject(surf, rig.intrinsics[c], T_mc, np.asarray(px, float))
    r = np.hypot(bp.origin[..., 0], bp.origin[..., 1])
    ok = bp.hit & (r >= r_lo) & (r <= r_hi) & np.all(np.isfinite(bp.direction), axis=-1)
    ok &= _in_rim(px, rim)
    T_cm = np.linalg.inv(T_mc)
    o = bp.origin @ T_cm[:3, :3].T + T_cm[:3, 3]
    d = bp.direction @ T_cm[:3, :3].T
    return CameraRays(np.asarray(px, float)[ok], o[ok], d[ok] / np.linalg.norm(d[ok], axis=1, keepdims=True)), ok


def _grid(W: int, H: int, step: float) -> np.ndarray:
    u, v = np.meshgrid(np.arange(0.0, W, step), np.arange(0.0, H, step))
    return np.stack([u.ravel(), v.ravel()], 1)


def viewpoint(rays: CameraRays) -> tuple[np.ndarray, dict[str, float]]:
    """The point nearest to all rays (least squares) and how far they pass from it (mm)."""
    d = rays.direction
    P = np.eye(3)[None] - d[:, :, None] * d[:, None, :]          # projectors onto each ray's normal plane
    A = P.sum(0)
    b = np.einsum("nij,nj->i", P, rays.origin_mm)
    v = np.linalg.solve(A, b)
    w = rays.origin_mm - v
    dist = np.linalg.norm(w - (w * d).sum(1, keepdims=True) * d, axis=1)
    return v, {"rms_mm": float(np.sqrt(np.mean(dist ** 2))), "max_mm": float(dist.max())}


def _rot(w: np.ndarray) -> np.ndarray:
    from ..frames import rotation_from_rotvec

    return rotation_from_rotvec(np.asarray(w, float))


# -- Mei's unified model (OpenCV omnidir, Kalibr omni-radtan) ---------------------------------------

@dataclass(frozen=True)
class MeiModel:
    """``fx, fy, cx, cy`` (px), skew ``s``, ``xi``, ``D = (k1, k2, p1, p2)``, image ``width``, ``height``."""

    fx: float
    fy: float
    cx: float
    cy: float
    s: float
    xi: float
    D: tuple[float, float, float, float]
    width: int
    height: int

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, self.s, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


def mei_project(X: np.ndarray, fx, fy, cx, cy, s, xi, D) -> np.ndarray:
    """Pixels ``(N, 2)`` of points or directions ``X`` ``(N, 3)`` in the model frame (Mei's unified model with
    radial-tangential distortion, as OpenCV omnidir and Kalibr define it)."""
    Xs = X / np.linalg.norm(X, axis=1, keepdims=True)
    z = Xs[:, 2] + xi
    mx, my = Xs[:, 0] / z, Xs[:, 1] / z
    k1, k2, p1, p2 = D
    r2 = mx * mx + my * my
    rad = 1 + k1 * r2 + k2 * r2 * r2
    xd = mx * rad + 2 * p1 * mx * my + p2 * (r2 + 2 * mx * mx)
    yd = my * rad + p1 * (r2 + 2 * my * my) + 2 * p2 * mx * my
    return np.stack([fx * xd + s * yd + cx, fy * yd + cy], 1)


def fit_mei(rays: CameraRays, width: int, height: int, centre_px: tuple[float, float] | None = None
            ) -> tuple[MeiModel, np.ndarray, np.ndarray]:
    """Mei's model fitted to the rays' directions (pixel residuals, least squares): the model, the rotation
    ``R`` (camera -> model is ``R @ FLIP_MEI``) and the viewpoint (camera frame, mm).  ``centre_px``: where
    the mirror's axis is seen (the start's centre; default the sample looking nearest the axis)."""
    from scipy.optimize import least_squares

    v, _ = viewpoint(rays)
    d0 = rays.direction @ FLIP_MEI.T
    # start: the pixel looking nearest the axis for the centre, xi = 1, f from the median radius
    i0 = int(np.argmax(d0[:, 2]))
    cx0, cy0 = rays.px[i0] if centre_px is None else centre_px
    rho = np.hypot(rays.px[:, 0] - cx0, rays.px[:, 1] - cy0)
    th = np.arccos(np.clip(d0[:, 2], -1, 1))
    g = np.sin(th) / (np.cos(th) + 1.0)
    sel = (g > 1e-3) & (rho > 1.0)
    f0 = float(np.median(rho[sel] / g[sel])) if sel.any() else float(width)

    def unpack(p):
        return p[:3], p[3], p[4], p[5], p[6], p[7], p[8:12]

    def res(p):
        w, fx, fy, cx, cy, xi, D = unpack(p)
        X = d0 @ _rot(w).T
        return (mei_project(X, fx, fy, cx, cy, 0.0, xi, D) - rays.px).ravel()

    p0 = np.array([0, 0, 0, f0, f0, cx0, cy0, 1.0, 0, 0, 0, 0], float)
    sol = least_squares(res, p0, x_scale="jac", max_nfev=400)
    w, fx, fy, cx, cy, xi, D = unpack(sol.x)
    return (MeiModel(float(fx), float(fy), float(cx), float(cy), 0.0, float(xi), tuple(float(x) for x in D), width, height),
            _rot(w), v)


# -- OCamCalib's Taylor model -----------------------------------------------------------------------

@dataclass(frozen=True)
class OcamModel:
    """OCamCalib's model: ``ss`` (cam2world polynomial, ``ss[0] + ss[1] rho + ...``, ``ss[1] = 0``),
    ``invpol`` (world2cam: rho as a polynomial of the elevation angle), centre ``(row, col)`` px,
    affine ``c, d, e``, image ``height, width``."""

    ss: tuple[float, ...]
    invpol: tuple[float, ...]
    xc_row: float
    yc_col: float
    c: float
    d: float
    e: float
    height: int
    width: int


def ocam_cam2world(m: OcamModel, px: np.ndarray) -> np.ndarray:
    """Unit directions ``(N, 3)`` (OCamCalib's frame) of pixels ``px`` ``(N, 2)`` (x = column, y = row)."""
    row, col = px[:, 1] - m.xc_row, px[:, 0] - m.yc_col
    inv = 1.0 / (m.c - m.d * m.e)
    xp = inv * (row - m.d * col)
    yp = inv * (-m.e * row + m.c * col)
    r = np.hypot(xp, yp)
    zp = np.polynomial.polynomial.polyval(r, m.ss)
    v = np.stack([xp, yp, zp], 1)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def ocam_world2cam(m: OcamModel, X: np.ndarray) -> np.ndarray:
    """Pixels ``(N, 2)`` (x = column, y = row) of directions ``X`` ``(N, 3)`` in OCamCalib's frame."""
    n = np.hypot(X[:, 0], X[:, 1])
    theta = np.arctan2(X[:, 2], n)
    rho = np.polynomial.polynomial.polyval(theta, m.invpol)
    with np.errstate(invalid="ignore", divide="ignore"):
        x = np.where(n > 0, X[:, 0] / n * rho, 0.0)
        y = np.where(n > 0, X[:, 1] / n * rho, 0.0)
    row = x * m.c + y * m.d + m.xc_row
    col = x * m.e + y + m.yc_col
    return np.stack([col, row], 1)


def fit_ocamcalib(rays: CameraRays, width: int, height: int, *, order: int = 4, inv_order: int | None = None,
                  centre_px: tuple[float, float] | None = None) -> tuple[OcamModel, np.ndarray, np.ndarray]:
    """OCamCalib's model fitted to the rays' directions: centre, affine and rotation by least squares on the
    directions (the Taylor polynomial linear for each), then the inverse polynomial fitted to pixels (orders
    4 to 16: a higher order replaces a lower one only when it cuts the pixel error by 10 %).  Returns the model, ``R`` (camera -> model is
    ``R @ PERM_OCAM``) and the viewpoint."""
    from scipy.optimize import least_squares

    v, _ = viewpoint(rays)
    d0 = rays.direction @ PERM_OCAM.T
    i0 = int(np.argmin(d0[:, 2]))              # the pixel looking nearest the axis (ss(0) < 0)
    col0, row0 = rays.px[i0] if centre_px is None else centre_px
    cols = [0] + list(range(2, order + 1))     # OCamCalib's ss has no linear term

    r_norm = float(np.max(np.hypot(rays.px[:, 0] - col0, rays.px[:, 1] - row0)))

    def poly_for(p):
        # the model is symmetric about its axis: the rotation's roll is the affine's, so only the tilt is fitted
        w, xc, yc, c, d, e = np.array([p[0], p[1], 0.0]), p[2], p[3], p[4], p[5], p[6]
        X = d0 @ _rot(w).T
        row, col = rays.px[:, 1] - xc, rays.px[:, 0] - yc
        inv = 1.0 / (c - d * e)
        xp, yp = inv * (row - d * col), inv * (-e * row + c * col)
        r = np.hypot(xp, yp)
        n = np.hypot(X[:, 0], X[:, 1])
        # direction (xp, yp, ss(r)) parallel to X: ss(r) |X_xy| = r X_z, linear in ss (r scaled for conditioning)
        A = np.stack([(r / r_norm) ** k for k in cols], 1) * n[:, None]
        coef, *_ = np.linalg.lstsq(A, r * X[:, 2], rcond=None)
        ss = np.zeros(order + 1)
        ss[cols] = coef / r_norm ** np.array(cols, float)
        return ss, X, xp, yp, r, w

    def res(p):
        ss, X, xp, yp, r, _ = poly_for(p)
        V = np.stack([xp, yp, np.polynomial.polynomial.polyval(r, ss)], 1)
        V /= np.linalg.norm(V, axis=1, keepdims=True)
        return np.cross(V, X).ravel()

    p0 = np.array([0, 0, row0, col0, 1.0, 0.0, 0.0])
    sol = least_squares(res, p0, x_scale="jac", max_nfev=300)
    ss, X, _, _, _, w = poly_for(sol.x)
    xc, yc, c, d, e = sol.x[2:]
    base = OcamModel(tuple(float(x) for x in ss), (0.0,), float(xc), float(yc), float(c), float(d), float(e), height, width)
    # inverse polynomial: rho(theta) from the model's own cam2world of the samples
    Xm = ocam_cam2world(base, rays.px)
    theta = np.arctan2(Xm[:, 2], np.hypot(Xm[:, 0], Xm[:, 1]))
    row, col = rays.px[:, 1] - xc, rays.px[:, 0] - yc
    inv = 1.0 / (c - d * e)
    rho = np.hypot(inv * (row - d * col), inv * (-e * row + c * col))
    best = None
    for k in ([inv_order] if inv_order else range(4, 17)):
        ip = np.polynomial.Polynomial.fit(theta, rho, k).convert().coef
        m = OcamModel(base.ss, tuple(float(x) for x in ip), *(getattr(base, f) for f in ("xc_row", "yc_col", "c", "d", "e",
                                                                                        "height", "width")))
        err = float(np.sqrt(np.mean(np.sum((ocam_world2cam(m, Xm) - rays.px) ** 2, 1))))
        if best is None or err < 0.9 * best[0]:
            best = (err, m)
    return best[1], _rot(w), v


# -- residuals against the non-central model --------------------------------------------------------

class PixelErrors(NamedTuple):
    """Distances (px) between the central model's image of points on the calibrated rays and the rays' pixels:
    RMS, 95th percentile and maximum."""

    rms_px: float
    p95_px: float
    max_px: float

    def to_dict(self) -> dict[str, float]:
        return {"rms_px": self.rms_px, "p95_px": self.p95_px, "max_px": self.max_px}


def _residuals(project, rays: CameraRays, R_full: np.ndarray, v: np.ndarray, distances=EVAL_DISTANCES_MM
               ) -> dict[str, PixelErrors]:
    """Pixel distances of the central model's image of each ray's points, at infinity (``"infinity"``) and at
    ``distances`` (``"1000_mm"``, ...)."""
    out: dict[str, PixelErrors] = {}
    for name, dist in [("infinity", None)] + [(f"{int(D)}_mm", D) for D in distances]:
        if dist is None:
            Xc = rays.direction
        else:
            # the point of each ray at `dist` from the viewpoint (the ray passes within mm of it)
            w = rays.origin_mm - v
            bq = (w * rays.direction).sum(1)
            t = -bq + np.sqrt(np.maximum(bq * bq - (w * w).sum(1) + dist * dist, 0.0))
            Xc = rays.origin_mm + t[:, None] * rays.direction - v
        e = np.linalg.norm(project(Xc @ R_full.T) - rays.px, axis=1)
        out[name] = PixelErrors(float(np.sqrt(np.mean(e ** 2))), float(np.percentile(e, 95)), float(e.max()))
    return out


@dataclass(frozen=True)
class ExportReport:
    """What an export wrote and how far the central model is from the calibrated one."""

    format: str
    camera: str
    files: tuple[str, ...]
    n_pixels: int
    residual: Mapping[str, PixelErrors]
    noncentrality_mm: Mapping[str, float]
    document: Mapping[str, Any] = field(default_factory=dict, repr=False)

    def to_dict(self) -> dict[str, Any]:
        return {"format": self.format, "camera": self.camera, "files": list(self.files), "n_pixels": self.n_pixels,
                "residual": {k: v.to_dict() for k, v in self.residual.items()},
                "noncentrality_mm": dict(self.noncentrality_mm), **self.document}

    def line(self) -> str:
        """What ``mirrorlab export`` prints for this camera."""
        if not self.residual:
            return f"{self.format} {self.camera}: exact per-pixel rays ({self.n_pixels} pixels) -> {', '.join(self.files)}"
        r = self.residual
        return (f"{self.format} {self.camera}: central fit against the non-central model over {self.n_pixels} pixels: "
                f"rms {r['infinity'].rms_px:.3f} px (max {r['infinity'].max_px:.3f}) at infinity, "
                + ", ".join(f"{r[k].rms_px:.3f} px at {k.replace('_mm', ' mm')}" for k in r if k != "infinity")
                + f"; rays pass {self.noncentrality_mm['rms_mm']:.3f} mm rms from one viewpoint"
                + (f"; over the whole mirror region (extrapolated beyond the corners) "
                   f"{self.document['whole_mirror_region']['rms_px']:.3f} px rms, max "
                   f"{self.document['whole_mirror_region']['max_px']:.3f} at infinity"
                   if "whole_mirror_region" in self.document else "") + f" -> {', '.join(self.files)}")


def _T_cam_model(R_cam_to_model: np.ndarray, v: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R_cam_to_model.T          # model -> camera (determinant -1: a mirror image)
    T[:3, 3] = v
    return T


def _write_ocam(path: Path, m: OcamModel) -> None:
    def nums(xs):
        return " ".join(f"{x:.12e}" for x in xs)
    txt = ("#polynomial coefficients for the DIRECT mapping function (ocam_model.ss in MATLAB). These are used by cam2world\n\n"
           f"{len(m.ss)} {nums(m.ss)} \n\n"
           "#polynomial coefficients for the inverse mapping function (ocam_model.invpol in MATLAB). These are used by world2cam\n\n"
           f"{len(m.invpol)} {nums(m.invpol)} \n\n"
           "#center: \"row\" and \"column\" coordinates (x,y) of the center of the image in pixels  \n\n"
           f"{m.xc_row:.12f} {m.yc_col:.12f} \n\n"
           "#affine parameters \"c\", \"d\", \"e\"\n\n"
           f"{m.c:.12f} {m.d:.12f} {m.e:.12f} \n\n"
           "#image size: \"height\" and \"width\"\n\n"
           f"{m.height} {m.width}\n\n"
           "#written by mirrorlab export: the centre is 0-based (the centre of the top-left pixel is (0, 0), as in "
           "OpenCV); OCamCalib's MATLAB toolbox counts from 1: add 1 to compare with its files\n")
    path.write_text(txt)


def read_ocamcalib(path: str | Path) -> OcamModel:
    """A ``calib_results.txt`` in OCamCalib's published layout (comment lines start with ``#``; a polynomial
    line starts with its length).  Centre and pixels in the file's own convention, which is the 0-based one
    this module writes (OCamCalib's MATLAB files are 1-based: subtract 1 from their centre)."""
    path = Path(path)
    rows = [ln.split() for ln in path.read_text().splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    try:
        n = int(rows[0][0])
        ss = tuple(float(x) for x in rows[0][1:1 + n])
        k = int(rows[1][0])
        inv = tuple(float(x) for x in rows[1][1:1 + k])
        xc, yc = (float(x) for x in rows[2][:2])
        c, d, e = (float(x) for x in rows[3][:3])
        h, w = (int(x) for x in rows[4][:2])
    except (IndexError, ValueError) as e:
        raise InputError(f"not an OCamCalib calib_results file ({e})", source=str(path)) from e
    if len(ss) != n or len(inv) != k:
        raise InputError("a polynomial line is shorter than its length", source=str(path))
    return OcamModel(ss, inv, xc, yc, c, d, e, h, w)


def _write_omnidir(path: Path, m: MeiModel, T_cam_model: np.ndarray, residual: Mapping[str, PixelErrors]) -> None:
    import cv2

    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.writeComment("OpenCV omnidir (Mei) model fitted to mirrorlab's non-central calibration; see ExportReport")
    fs.write("image_width", int(m.width))
    fs.write("image_height", int(m.height))
    fs.write("camera_matrix", m.K)
    fs.write("xi", float(m.xi))
    fs.write("distortion_coefficients", np.array([m.D], float))
    fs.writeComment("T_cam_model: model frame -> camera frame (mm); rotation determinant -1 (a mirror image)")
    fs.write("T_cam_model", T_cam_model)
    fs.write("fit_rms_px_at_infinity", float(residual["infinity"].rms_px))
    fs.release()


def read_omnidir(path: str | Path) -> tuple[np.ndarray, float, np.ndarray, tuple[int, int], np.ndarray]:
    """``K, xi, D, (width, height), T_cam_model`` of an omnidir YAML, read with ``cv2.FileStorage``."""
    import cv2

    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    if not fs.isOpened():
        raise InputError("cannot open with cv2.FileStorage", source=str(path))
    try:
        K = fs.getNode("camera_matrix").mat()
        xi = float(fs.getNode("xi").real())
        D = fs.getNode("distortion_coefficients").mat()
        size = (int(fs.getNode("image_width").real()), int(fs.getNode("image_height").real()))
        T = fs.getNode("T_cam_model").mat()
    finally:
        fs.release()
    if K is None or D is None:
        raise InputError("camera_matrix or distortion_coefficients missing", source=str(path))
    return K, xi, D, size, T


def _yaml_matrix(T: np.ndarray, indent: int) -> str:
    pad = " " * indent
    return "\n".join(f"{pad}- [{', '.join(f'{x:.12g}' for x in row)}]" for row in np.asarray(T, float))


def _write_kalibr(path: Path, cams: list[tuple[str, MeiModel, np.ndarray, np.ndarray]]) -> None:
    """``cams``: (name, model, T_cam_model, T_ref_cam) per camera.  ``T_cn_cnm1`` (Kalibr: camera n-1's
    model frame to camera n's, metres) between the model frames."""
    lines = ["# Kalibr camchain (omni-radtan) fitted to mirrorlab's non-central calibration.",
             "# Model frames are mirror images of the camera frames (T_cam_model_mm); T_cn_cnm1 between them is proper."]
    prev = None
    for i, (name, m, T_cm, T_rc) in enumerate(cams):
        nums = ", ".join(f"{x:.12g}" for x in (m.xi, m.fx, m.fy, m.cx, m.cy))
        lines += [f"cam{i}:", "  camera_model: omni", f"  intrinsics: [{nums}]", "  distortion_model: radtan",
                  f"  distortion_coeffs: [{', '.join(f'{x:.12g}' for x in m.D)}]", f"  resolution: [{m.width}, {m.height}]",
                  f"  rostopic: /{name}/image_raw", "  T_cam_model_mm:", _yaml_matrix(T_cm, 4)]
        T_ref_model = T_rc @ T_cm
        if prev is not None:
            T = np.linalg.inv(T_ref_model) @ prev
            T[:3, 3] /= 1000.0                       # Kalibr's unit: metres
            lines += [f"  cam_overlaps: [{i - 1}]", "  T_cn_cnm1:", _yaml_matrix(T, 4)]
        prev = T_ref_model
    path.write_text("\n".join(lines) + "\n")


def read_kalibr(path: str | Path) -> dict[str, dict[str, Any]]:
    """The cameras of a Kalibr camchain YAML (``cam0``, ...), as YAML gives them."""
    import yaml

    try:
        doc = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as e:
        raise InputError(f"cannot read the camchain ({e})", source=str(path)) from e
    if not isinstance(doc, dict) or "cam0" not in doc:
        raise InputError("no cam0 in the camchain", field="cam0", source=str(path))
    return doc


def _corner_band(cal: Calibration, camera: int, axis_px: tuple[float, float]) -> tuple[float, float] | None:
    """The radii (px, about the mirror axis's image) of the calibration's corners seen by ``camera`` (5 %
    margin); None without them."""
    px = cal.corners(camera)
    if px is None or len(px) < 10:
        return None
    rho = np.hypot(px[:, 0] - axis_px[0], px[:, 1] - axis_px[1])
    return 0.95 * float(rho.min()), 1.05 * float(rho.max())


def _camera_file(out: Path, name: str, several: bool) -> Path:
    return out.with_name(f"{out.stem}.{name}{out.suffix}") if several else out


def _exportable(calib: str | Path, accept_unconverged: bool) -> Calibration:
    """The calibration at ``calib``; refused when it failed, or is not converged (or implausible) unless
    ``accept_unconverged``."""
    cal = Calibration.load(calib)
    cal.require_ok()
    if not cal.converged and not accept_unconverged:
        pl = cal.plausibility or {}
        raise InputError("the calibration is not converged or implausible (" + ("; ".join(pl.get("problems", []))
                         or cal.reason) + "); --accept-unconverged exports it anyway",
                         field="converged", source=str(calib))
    return cal


def _export_rays(rig: RigModel, c: int, name: str, f: Path, rim) -> ExportReport:
    """``rays``: every pixel's exact ray (origin on the mirror, direction; camera frame, mm) to ``f`` (NPZ)."""
    K = rig.intrinsics[c]
    W, H = int(K.width), int(K.height)
    px = _grid(W, H, 1.0)
    rays, ok = camera_rays(rig, c, px, rim)
    o = np.full((H * W, 3), np.nan, np.float32)
    dd = np.full((H * W, 3), np.nan, np.float32)
    o[ok], dd[ok] = rays.origin_mm, rays.direction
    np.savez_compressed(f, origin_mm=o.reshape(H, W, 3), direction=dd.reshape(H, W, 3), valid=ok.reshape(H, W),
                        T_ref_cam=rig.T_ref_cam[c], camera=name,
                        frame="camera frame (x right, y down, z forward), mm; pixel (row v, column u) centre at "
                              "(u, v) in OpenCV's convention; origin: the reflection point on the mirror")
    return ExportReport("rays", name, (str(f),), int(ok.sum()), {}, viewpoint(rays)[1])


class _Samples(NamedTuple):
    """The pixels a central fit is made over: every sampled pixel with a ray (``every``), those within the
    calibration corners' radii (``rays``; all when it keeps no corners), that band (px), the mirror axis's pixel
    and the sample step (px)."""

    every: CameraRays
    rays: CameraRays
    band: tuple[float, float] | None
    axis_px: tuple[float, float]
    step: float


def _samples(cal: Calibration, rig: RigModel, c: int, rim, step_px: float | None) -> _Samples:
    K = rig.intrinsics[c]
    W, H = int(K.width), int(K.height)
    step = step_px or max(1.0, round(min(W, H) / 120.0))
    T_cm = np.linalg.inv(rig.T_mirror_cam(c))
    axis_px = tuple(float(x) for x in K.project(T_cm[:3, 3][None])[0])     # the mirror's vertex, seen directly
    every, _ = camera_rays(rig, c, _grid(W, H, step), rim)
    band = _corner_band(cal, c, axis_px)
    rho = np.hypot(every.px[:, 0] - axis_px[0], every.px[:, 1] - axis_px[1])
    sel = np.ones(len(rho), bool) if band is None else (rho >= band[0]) & (rho <= band[1])
    return _Samples(every, CameraRays(every.px[sel], every.origin_mm[sel], every.direction[sel]), band, axis_px, step)


class _CentralFit(NamedTuple):
    """A central model fitted to a camera's rays: the model, its projection of model-frame directions, the
    camera -> model rotation (``R_full``), the viewpoint (camera frame, mm) and the model's fields for the report."""

    model: Any
    project: Callable[[np.ndarray], np.ndarray]
    R_full: np.ndarray
    viewpoint: np.ndarray
    extra: dict[str, Any]


def _fit_central(fmt: str, rays: CameraRays, W: int, H: int, axis_px: tuple[float, float]) -> _CentralFit:
    if fmt == "ocamcalib":
        m, R, v = fit_ocamcalib(rays, W, H, centre_px=axis_px)
        Rf = R @ PERM_OCAM
        return _CentralFit(m, lambda X: ocam_world2cam(m, X), Rf, v,
                           {"T_cam_model": _T_cam_model(Rf, v).tolist(), "ss": list(m.ss),
                            "centre_row_col_px": [m.xc_row, m.yc_col]})
    m, R, v = fit_mei(rays, W, H, centre_px=axis_px)
    Rf = R @ FLIP_MEI
    return _CentralFit(m, lambda X: mei_project(X, m.fx, m.fy, m.cx, m.cy, m.s, m.xi, m.D), Rf, v,
                       {"T_cam_model": _T_cam_model(Rf, v).tolist(), "K": m.K.tolist(), "xi": m.xi, "D": list(m.D)})


def _export_central(cal: Calibration, fmt: str, name: str, f: Path, rim, step_px: float | None, kalibr: list,
                    where: str) -> ExportReport:
    """A central model of camera ``name`` fitted to its rays, written to ``f`` (``kalibr``: kept in ``kalibr`` for
    the one camchain), with its residual against the calibrated model; ``where``: the calibration's file."""
    rig = cal.rig
    c = rig.camera_index(name)
    K = rig.intrinsics[c]
    W, H = int(K.width), int(K.height)
    smp = _samples(cal, rig, c, rim, step_px)
    rays = smp.rays
    if len(rays.px) < 50:
        raise InputError(f"camera {name!r}: only {len(rays.px)} sampled pixels see the modelled mirror",
                         source=where)
    _, nc = viewpoint(rays)
    fit = _fit_central(fmt, rays, W, H, smp.axis_px)
    resid = _residuals(fit.project, rays, fit.R_full, fit.viewpoint)
    if fmt == "ocamcalib":
        _write_ocam(f, fit.model)
    elif fmt == "omnidir":
        _write_omnidir(f, fit.model, _T_cam_model(fit.R_full, fit.viewpoint), resid)
    else:
        kalibr.append((name, fit.model, _T_cam_model(fit.R_full, fit.viewpoint), rig.T_ref_cam[c]))
    band = smp.band
    region = {"fitted_over": ("pixels whose rays meet the modelled mirror" + (" inside the rim" if rim else "")
                              + ("" if band is None else f", {band[0]:.0f}-{band[1]:.0f} px from the mirror axis's "
                                                         f"image (the calibration corners' radii)")),
              "whole_mirror_region": {"n_pixels": len(smp.every.px),
                                      **_residuals(fit.project, smp.every, fit.R_full, fit.viewpoint, ())["infinity"].to_dict()}}
    return ExportReport(fmt, name, (str(f),), len(rays.px), resid, nc,
                        {"sample_step_px": smp.step, "viewpoint_cam_mm": fit.viewpoint.tolist(), "axis_px": list(smp.axis_px),
                         **region, **fit.extra})


def export_calibration(calib: str | Path, fmt: str, out: str | Path, *, camera: str | None = None,
                       step_px: float | None = None, accept_unconverged: bool = False) -> list[ExportReport]:
    """Export ``calib`` (CALIB.json) as ``fmt`` to ``out``: one file per camera (``OUT.CAMERA.EXT`` when there
    are several), one camchain for ``kalibr``; each with ``OUT.fit.json`` beside it (the reports).  ``camera``:
    only that camera; ``step_px``: the central fits' sample step (default about 1/120 of the image's smaller
    side).  A calibration that is not converged (or is implausible) is refused unless ``accept_unconverged``."""
    if fmt not in FORMATS:
        raise InputError(f"unknown format {fmt!r}; known: {', '.join(FORMATS)}", field="--format")
    cal = _exportable(calib, accept_unconverged)
    rig = cal.rig
    rim = cal.rim
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    names = list(rig.camera_names)
    if camera is not None:
        if camera not in names:
            raise InputError(f"no camera {camera!r}; the calibration has {', '.join(names)}", field="--camera",
                             source=str(calib))
        names = [camera]
    several = len(names) > 1
    reports: list[ExportReport] = []
    kalibr: list = []
    for name in names:
        if fmt == "rays":
            reports.append(_export_rays(rig, rig.camera_index(name), name, _camera_file(out.with_suffix(".npz"), name, several), rim))
        else:
            f = out if fmt == "kalibr" else _camera_file(out, name, several)
            reports.append(_export_central(cal, fmt, name, f, rim, step_px, kalibr, str(calib)))
    if fmt == "kalibr":
        _write_kalibr(out, kalibr)
    fit = out.with_name(out.stem + ".fit.json") if fmt != "rays" else out.with_suffix(".fit.json")
    write_json_atomic(fit, {"schema": "mirrorlab.export/1", "calibration": str(calib), "format": fmt,
                            "calibration_converged": cal.converged,
                            "calibration_plausibility": cal.plausibility,
                            "definition": "residual: px between the central model's image of points on each calibrated "
                                          "(non-central) ray and that ray's pixel, at infinity and at distances from "
                                          "the viewpoint; noncentrality_mm: how far the rays pass from the viewpoint",
                            "cameras": [r.to_dict() for r in reports]})
    return reports
