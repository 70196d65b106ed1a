"""Pre-calibrated intrinsics: OpenCV's calibrateCamera on a pinhole dataset (``mirrorlab render pinhole CAMERA``).

Jud et al. calibrated each camera's intrinsics before mounting it in the mirror.  The rig file's
intrinsics are the default; ``mirrorlab calibrate --intrinsics PINHOLE_DIR`` replaces one
camera's with these (detected corners only, never the renderer's).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..geometry.camera import PinholeCamera
from .synthetic import board_grid

__all__ = ["calibrate_pinhole_dataset"]


def calibrate_pinhole_dataset(path: str | Path, fix_k3: bool = True) -> tuple[str, PinholeCamera, dict[str, Any]]:
    """``(camera name, intrinsics, report)`` from a pinhole dataset folder."""
    import cv2

    from ..detect.chessboard import detect_board
    from ..io.images import read_png

    from ..dataset import open as open_dataset

    ds = open_dataset(path, kind="pinhole")
    d, mp, man = ds.folder, ds.manifest_path, ds.manifest
    cols, rows = man.board.pattern
    obj = board_grid(cols, rows, man.board.square_mm).astype(np.float32)
    K0 = man.intrinsics
    objs, pts, used = [], [], []
    for _fr, v in ds.views():
        det = detect_board(read_png(d / v.image), (cols, rows), unwrap=False)
        if det.found:
            objs.append(obj)
            pts.append(det.corners_px.astype(np.float32))
            used.append(v.image)
    if len(objs) < 3:
        raise InputError(f"boards found in {len(objs)} pinhole image(s); at least 3 are needed", field="frames",
                         source=str(mp))
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    rms, K, dist, _, _, sd, _, _ = cv2.calibrateCameraExtended(objs, pts, (K0.width, K0.height), None, None,
                                                               flags=flags)
    dist = np.ravel(dist)[:5]
    sd = np.ravel(sd)
    cam = PinholeCamera(int(K0.width), int(K0.height), float(K[0, 0]), float(K[1, 1]), float(K[0, 2]),
                        float(K[1, 2]), tuple(float(x) for x in dist))
    # standard deviations from the calibration's own Jacobian, the residual RMS taken as independent
    # corner noise (OpenCV's stdDeviationsIntrinsics): how well these views determine each value
    sd_names = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
    return man.camera, cam, {"dataset": str(d), "rms_px": float(rms), "images_used": used, "fix_k3": fix_k3,
                                "intrinsics": cam.to_dict(),
                                "sd": {n: float(v) for n, v in zip(sd_names, sd) if not (fix_k3 and n == "k3")}}
