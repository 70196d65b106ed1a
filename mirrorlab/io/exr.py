"""Height fields as OpenEXR files.

Layout: one float32 channel ``dz`` (mm), image rows = radii ``r_min .. r_max``
(``n_r`` rows), columns = angles ``2 pi j / n_phi``.  Header attributes carry
the grid (``mirrorlab_r_min_mm``, ``mirrorlab_r_max_mm``), the analytic base
surface as JSON (``mirrorlab_base``) and any extra string metadata, so the
file alone rebuilds the :class:`~mirrorlab.surfaces.HeightField`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..atomic import atomic_path
from ..errors import InputError
from ..surfaces.base import surface_from_dict
from ..surfaces.heightfield import HeightField

__all__ = ["write_heightfield_exr", "read_heightfield_exr"]

SCHEMA = "mirrorlab.heightfield/1"


def write_heightfield_exr(path: str | os.PathLike, hf: HeightField, meta: Mapping[str, Any] | None = None) -> Path:
    """Write ``hf`` to ``path`` (written to a temporary name, then renamed)."""
    import OpenEXR

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    header: dict[str, Any] = {
        "compression": OpenEXR.ZIP_COMPRESSION,
        "type": OpenEXR.scanlineimage,
        "mirrorlab_schema": SCHEMA,
        "mirrorlab_r_min_mm": float(hf.r_min),
        "mirrorlab_r_max_mm": float(hf.r_max),
        "mirrorlab_base": json.dumps(None if hf.base is None else hf.base.to_dict()),
        "mirrorlab_units": "dz in mm; rows = radius r_min..r_max, columns = phi 2*pi*j/n_phi",
    }
    for k, v in (meta or {}).items():
        header[f"mirrorlab_{k}"] = v if isinstance(v, (str, float)) else json.dumps(v)
    with atomic_path(path) as tmp, OpenEXR.File(header, {"dz": np.ascontiguousarray(hf.values, dtype=np.float32)}) as f:
        f.write(str(tmp))
    return path


def read_heightfield_exr(path: str | os.PathLike) -> HeightField:
    """Read a height field written by :func:`write_heightfield_exr`."""
    import OpenEXR

    path = Path(path)
    try:
        with OpenEXR.File(str(path)) as f:
            header = dict(f.header())  # a copy: the file object clears its header on close
            ch = f.channels()
            if "dz" not in ch:
                raise InputError(f"no 'dz' channel (channels: {', '.join(ch)})", field="dz", source=str(path))
            dz = np.array(ch["dz"].pixels, dtype=float)
    except InputError:
        raise
    except Exception as e:  # noqa: BLE001 - OpenEXR raises plain exceptions for unreadable files
        raise InputError(f"cannot read EXR: {e}", source=str(path)) from e
    for key in ("mirrorlab_r_min_mm", "mirrorlab_r_max_mm", "mirrorlab_base"):
        if key not in header:
            raise InputError("missing header attribute (not a mirrorlab height field?)", field=key, source=str(path))
    base_d = json.loads(header["mirrorlab_base"])
    base = None if base_d is None else surface_from_dict(base_d)
    return HeightField(dz, float(header["mirrorlab_r_min_mm"]), float(header["mirrorlab_r_max_mm"]), base)
