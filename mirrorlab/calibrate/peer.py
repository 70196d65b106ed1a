"""A peer calibration on the same corners: OpenCV's omnidir (Mei's unified model, ``cv2.omnidir.calibrate``).

Given the corners a mirrorlab calibration used (its CALIB.json's ``solver_inputs.observations``: the
board numbering fixed, so each corner has its board point), OpenCV calibrates its central model
from a default start (``K``, ``xi``, ``D`` initialised by the library itself, no flags) and reports
which images it kept; the RMS here is per point (Euclidean) over the kept images' corners,
recomputed with ``cv2.omnidir.projectPoints`` (OpenCV's own return value is the same figure, kept
beside it).  A failure of the library is a value with its reason, never an exception.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from .problem import Observations

__all__ = ["PeerResult", "omnidir_peer"]


@dataclass(frozen=True)
class PeerResult:
    """``ok``: calibrated; ``rms_px`` per point over ``n_points`` corners of ``n_images`` of ``n_images_given``."""

    method: str
    ok: bool
    reason: str
    rms_px: float | None
    n_points: int
    n_points_given: int
    n_images: int
    n_images_given: int
    seconds: float
    params: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def omnidir_peer(obs: Observations, size: tuple[int, int], camera: int = 0, max_iter: int = 300) -> PeerResult:
    """``cv2.omnidir.calibrate`` on camera ``camera``'s corners of ``obs`` (image ``size = (W, H)``)."""
    import cv2

    sel = obs.camera == camera
    frames = sorted(set(obs.frame[sel].tolist()))
    obj = [obs.board_points[obs.corner[sel & (obs.frame == f)]].reshape(1, -1, 3).astype(np.float64) for f in frames]
    img = [obs.px[sel & (obs.frame == f)].reshape(1, -1, 2).astype(np.float64) for f in frames]
    n_given = int(sel.sum())
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, max_iter, 1e-10)
    t0 = time.perf_counter()
    try:
        rms, K, xi, D, rvecs, tvecs, idx = cv2.omnidir.calibrate(obj, img, tuple(int(v) for v in size), None, None,
                                                                 None, 0, crit)
    except (cv2.error, ValueError, TypeError) as e:
        return PeerResult("cv2.omnidir.calibrate", False, f"OpenCV: {str(e).strip().splitlines()[-1]}", None, 0, n_given,
                          0, len(frames), time.perf_counter() - t0, {})
    dt = time.perf_counter() - t0
    idx = np.asarray(idx, int).ravel() if idx is not None else np.arange(len(frames))
    xi_v = float(np.ravel(xi)[0])
    errs = []
    for k, i in enumerate(idx):
        p, _ = cv2.omnidir.projectPoints(obj[i], rvecs[k], tvecs[k], K, xi_v, D)
        errs.append(np.linalg.norm(p.reshape(-1, 2) - img[i].reshape(-1, 2), axis=1))
    e = np.concatenate(errs) if errs else np.zeros(0)
    if not e.size or not np.all(np.isfinite(e)):
        return PeerResult("cv2.omnidir.calibrate", False, "no finite reprojection", None, int(e.size), n_given, len(idx),
                          len(frames), dt, {})
    return PeerResult("cv2.omnidir.calibrate", True, "calibrated", float(np.sqrt(np.mean(e ** 2))), int(e.size), n_given,
                      len(idx), len(frames), dt,
                      {"K": np.asarray(K).tolist(), "xi": xi_v, "D": np.asarray(D).ravel().tolist(),
                       "opencv_rms": float(rms), "images_used": [int(i) for i in idx]})
