"""A calibration (CALIB.json) as one typed value, :class:`Calibration`: the only reader and writer of the file.

Two kinds are written: ``mirrorlab.calibration/1`` by ``mirrorlab calibrate`` (a rendered rig dataset: its rig,
scale and scene are known) and ``mirrorlab.calibration-single/1`` by ``mirrorlab calibrate-single`` (one real
catadioptric camera from its images).  Any other schema is refused, naming the file and the field.  A failed
calibration is a value too: :attr:`Calibration.rig` is None and :attr:`Calibration.reason` says why.

What every consumer needs of a calibration goes through its methods, so that each rule exists once:

* :meth:`Calibration.require_scale`: the one scale check (its intrinsics hold at the resolution it was made at), and
  :meth:`Calibration.require_fits`: with it, the rig's cameras, mirrors and image sizes;
* :meth:`Calibration.placed`: the one placement rule (as calibrated when it knows its world pose; otherwise its
  first camera at that camera's nominal pose -- never a mirror: a mirror's turn about its own axis is a gauge
  freedom of the calibration, a camera's is fixed by its pixels; placing by the first mirror gave the LED
  experiment a bearing bias of 0.048 rad);
* :meth:`Calibration.corners` and :meth:`Calibration.support`: the image region its corners covered;
* :meth:`Calibration.covariance`: the parameter covariance kept beside it (``<stem>.cov.npz``, checksum checked).

Units mm, rad, px.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..errors import InputError
from ..geometry.rig import RigModel
from ..serialize import DocumentResult, read_json, write_json_atomic

__all__ = ["Calibration", "CALIB_SCHEMA", "SINGLE_SCHEMA", "READABLE_SCHEMAS", "covariance_path"]

CALIB_SCHEMA = "mirrorlab.calibration/1"
SINGLE_SCHEMA = "mirrorlab.calibration-single/1"
READABLE_SCHEMAS = (CALIB_SCHEMA, SINGLE_SCHEMA)

#: a calibration's scale and an experiment's agree when they differ by less than this (both are typed factors)
_SCALE_TOLERANCE = 1e-9


def covariance_path(calib: str | Path) -> Path:
    """Where the parameter covariance of ``calib`` (a CALIB.json) is kept: ``<stem>.cov.npz`` beside it."""
    calib = Path(calib)
    return calib.with_name(calib.stem + ".cov.npz")


@dataclass(frozen=True, eq=False)
class Calibration(DocumentResult):
    """A calibration: its typed fields and the whole document (the observations, start state and options
    that redo the solve, per-image results, verdict, history: :meth:`to_dict` gives it back unchanged).

    ``rig``: the calibrated model (poses in its reference frame, the first mirror's; None when the
    calibration failed); ``path``: the file it was read from or written to (None for one made in memory)."""

    schema: str
    model: str
    converged: bool
    reason: str
    rig: RigModel | None = field(repr=False, default=None)
    path: Path | None = None
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    # -- reading and writing: the one place ------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path) -> "Calibration":
        """The CALIB.json at ``path``; an :class:`InputError` naming the file and field for anything else."""
        p = Path(path)
        if not p.is_file():
            raise InputError("no such calibration file", source=str(p))
        return replace(cls.from_dict(read_json(p), source=str(p)), path=p)

    @classmethod
    def from_dict(cls, d: Any, source: str | None = None) -> "Calibration":
        if not isinstance(d, Mapping):
            raise InputError(f"a calibration is a JSON object, not a {type(d).__name__}", source=source)
        schema = d.get("schema")
        if schema not in READABLE_SCHEMAS:
            raise InputError(f"unsupported schema {schema!r} (this mirrorlab reads {', '.join(READABLE_SCHEMAS)})",
                             field="schema", source=source)
        rig = None
        if d.get("state") is not None:
            try:
                rig = RigModel.from_dict(d["state"])
            except (KeyError, TypeError, ValueError, InputError) as e:
                raise InputError(f"the calibrated model cannot be read ({e})", field="state", source=source) from e
        model = d.get("model")
        return cls(str(schema), "" if model is None else str(model), bool(d.get("converged", False)),
                   str(d.get("reason", "")), rig, Path(source) if source else None, dict(d))

    @classmethod
    def of_rig(cls, rig: RigModel, *, scale: float, scene: str, model: str = "truth",
               reason: str = "a known rig taken as the calibration") -> "Calibration":
        """A rig known exactly (the truth, a nominal design) as a calibration of ``scene`` at ``scale``: what an
        experiment measures through it is what a perfect calibration would give."""
        doc = {"schema": CALIB_SCHEMA, "model": model, "converged": True, "solver_converged": True, "reason": reason,
               "data": {"scene": scene, "scale": float(scale)}, "state": rig.to_dict()}
        return cls.from_dict(doc)

    def save(self, path: str | Path) -> "Calibration":
        """Write the document to ``path`` (atomically); the same calibration with its ``path``."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(p, self.to_dict())
        return replace(self, path=p)

    # -- what it is ---------------------------------------------------------------------------------------
    @property
    def where(self) -> str:
        return str(self.path) if self.path is not None else f"calibration {self.model!r}"

    @property
    def kind(self) -> str:
        """``"rig"`` (``mirrorlab calibrate``) or ``"single"`` (``mirrorlab calibrate-single``)."""
        return "single" if self.schema == SINGLE_SCHEMA else "rig"

    @property
    def ok(self) -> bool:
        """Whether there is a calibrated model (a failed calibration has none)."""
        return self.rig is not None

    @property
    def state(self) -> RigModel | None:
        """:attr:`rig` under the solver's name for it (``RigState``)."""
        return self.rig

    @property
    def data(self) -> Mapping[str, Any]:
        return self.document.get("data") or {}

    @property
    def scale(self) -> float | None:
        """The resolution factor of the images it was made from (rig calibrations); None when unknown."""
        v = self.data.get("scale")
        return None if v is None else float(v)

    @property
    def scene(self) -> str | None:
        v = self.data.get("scene")
        return None if v is None else str(v)

    @property
    def dataset(self) -> Path | None:
        v = self.data.get("dataset")
        return None if not v else Path(v)

    @property
    def train_reprojection_rms_px(self) -> float | None:
        return self.document.get("train_reprojection_rms_px", self.document.get("rms_px"))

    @property
    def train_reprojection_rms_all_px(self) -> float | None:
        return self.document.get("train_reprojection_rms_all_px", self.document.get("rms_all_px"))

    @property
    def n_points(self) -> int | None:
        return self.document.get("n_points")

    @property
    def n_points_all(self) -> int | None:
        return self.document.get("n_points_all")

    @property
    def n_rejected(self) -> int:
        return len(self.document.get("rejected") or [])

    @property
    def solve_s(self) -> float | None:
        return (self.document.get("timing_s") or {}).get("solve_s")

    @property
    def detection_s(self) -> float | None:
        return (self.document.get("timing_s") or {}).get("detection_s")

    @property
    def plausibility(self) -> Mapping[str, Any] | None:
        return self.document.get("plausibility")

    # single-mirror calibrations
    @property
    def rms_px(self) -> float | None:
        return self.document.get("rms_px", self.document.get("train_reprojection_rms_px"))

    @property
    def rms_all_px(self) -> float | None:
        return self.document.get("rms_all_px", self.document.get("train_reprojection_rms_all_px"))

    @property
    def images_used(self) -> tuple[str, ...]:
        return tuple(self.document.get("images_used", ()))

    @property
    def corner_accounting(self) -> Mapping[str, Any]:
        return dict(self.document.get("corner_accounting", {}))

    @property
    def rim(self) -> Mapping[str, Any] | None:
        """The mirror's rim in the images (``centre_px``, ``radius_px``, ...) where the calibration found one."""
        return self.document.get("rim")

    @property
    def solver_converged(self) -> bool:
        """The solver's own convergence (``converged`` is the solver's and the verdict's together)."""
        return bool(self.document.get("solver_converged"))

    def summary_lines(self) -> list[str]:
        """What ``mirrorlab calibrate`` (a rig calibration: the fit, then the verdict) or ``mirrorlab
        calibrate-single`` (one line) prints; a failed calibration: why.  Each first line ends with where the
        calibration was written (when it was)."""
        from .verdict import verdict_line

        wrote = "" if self.path is None else f"; wrote {self.path}"
        if not self.ok:
            return [f"calibration failed: {self.reason}{wrote}"]
        solved = "solver converged" if self.solver_converged else "solver NOT converged"
        verdict = verdict_line(self.plausibility)
        if self.kind == "single":
            acc = self.corner_accounting
            extra = (f"; of {acc['detected']} detected, {sum(acc['rejected'].values())} rejected and "
                     f"{sum(acc['dropped_at_start'].values())} dropped at the start" if acc else "")
            return [f"{self.model}: rms {self.rms_all_px:.4f} px over all {self.n_points_all} corners "
                    f"({self.rms_px:.4f} px over {self.n_points} kept{extra}), {len(self.images_used)} images; "
                    f"{solved}; {verdict}{wrote}"]
        return [f"{self.model}: train reprojection rms {self.train_reprojection_rms_px:.4f} px over {self.n_points} "
                f"corners, {self.n_rejected} rejected; {solved} ({self.reason}); solve {self.solve_s:.1f} s, "
                f"detection {self.detection_s:.1f} s{wrote}", "verdict: " + verdict]

    # -- the rules every consumer shares -----------------------------------------------------------------
    def require_ok(self) -> RigModel:
        """The calibrated model; an :class:`InputError` when the calibration failed."""
        if self.rig is None:
            raise InputError(f"no calibrated model ({self.reason or 'the calibration failed'})", field="state",
                             source=self.where)
        return self.rig

    def require_scale(self, scale: float, option: str | None = "--scale") -> "Calibration":
        """Itself, when made at resolution ``scale``; else an :class:`InputError`: its intrinsics are for another
        resolution.  ``option``: the command-line option that asked for ``scale`` (None: it is a dataset's).  (A
        calibration of real images, which records no scale, is taken at its images' own.)"""
        mine = self.scale
        if mine is None:
            if self.kind == "single":
                return self
            raise InputError("the calibration does not say at which scale it was made", field="data.scale",
                             source=self.where)
        if not abs(mine - float(scale)) < _SCALE_TOLERANCE:
            asked = (f"the experiment is asked for {option} {float(scale):g}" if option else
                     f"the dataset was rendered at scale {float(scale):g}")
            fix = f"pass {option} {mine:g}" if option else f"use a dataset rendered at {mine:g}"
            raise InputError(f"the calibration was made at scale {mine:g}, {asked}: its intrinsics are for the other "
                             f"resolution (calibrate images rendered at {float(scale):g}, or {fix})", field="data.scale",
                             source=self.where)
        return self

    def require_rig(self, cameras, mirrors=None, name: str = "") -> "Calibration":
        """Itself, when it has exactly these cameras (and mirrors); else an :class:`InputError` naming both."""
        rig = self.require_ok()
        ok = set(rig.camera_names) == set(cameras) and (mirrors is None or set(rig.mirror_names) == set(mirrors))
        if not ok:
            raise InputError(f"a calibration of cameras {sorted(rig.camera_names)} / mirrors {sorted(rig.mirror_names)}, "
                             f"not of rig {name!r} ({sorted(cameras)}" + ("" if mirrors is None else f" / {sorted(mirrors)}")
                             + ")", field="state", source=self.where)
        return self

    def require_fits(self, rig: RigModel, scale: float, *, option: str | None = "--scale", name: str = "") -> "Calibration":
        """Itself, when it is a calibration of ``rig`` (its cameras and mirrors by name, and the cameras' image sizes)
        at resolution ``scale``; else an :class:`InputError` naming the file and field: what an experiment checks of
        a calibration before it renders or measures anything (``option``: as for :meth:`require_scale`)."""
        self.require_scale(scale, option).require_rig(rig.camera_names, rig.mirror_names, name)
        mine = self.require_ok()
        for c in rig.camera_names:
            K, Km = rig.intrinsics[rig.camera_index(c)], mine.intrinsics[mine.camera_index(c)]
            if (K.width, K.height) != (Km.width, Km.height):
                raise InputError(f"camera {c!r} is {Km.width}x{Km.height} px in the calibration but {K.width}x{K.height} "
                                 f"px in rig {name!r} at scale {float(scale):g}: a calibration of another sensor",
                                 field="state.cameras.intrinsics", source=self.where)
        return self

    def placed(self, nominal: RigModel) -> tuple[RigModel, str]:
        """``(model, how)``: the calibrated model placed in the world of ``nominal`` (the rig as designed, world
        frame): as calibrated when it knows its world pose; otherwise by its first camera at that camera's nominal
        pose (see the module)."""
        rig = self.require_ok()
        if rig.T_world_ref is not None:
            return rig, "as calibrated"
        c0 = rig.camera_names[0]
        T_world_c0 = nominal.T_world_cam(c0)
        return (replace(rig, T_world_ref=T_world_c0 @ np.linalg.inv(rig.T_ref_cam[0])),
                f"by camera {c0!r} at its nominal (CAD) pose")

    def observations(self):
        """The corner :class:`~.problem.Observations` it was solved from (``solver_inputs``); None when it keeps none."""
        o = (self.document.get("solver_inputs") or {}).get("observations")
        if not o:
            return None
        from .problem import Observations

        try:
            return Observations.from_dict(o)
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(f"the corners cannot be read ({e})", field="solver_inputs.observations",
                             source=self.where) from e

    def corners(self, camera: int | str) -> np.ndarray | None:
        """The pixels ``(N, 2)`` of the corners it was solved from in ``camera``; None when it keeps none."""
        obs = self.observations()
        if obs is None or self.rig is None:
            return None
        return obs.px[obs.camera == self.rig.camera_index(camera)]

    def support(self, camera: int | str, px: np.ndarray, max_gap_deg: float | None = None) -> np.ndarray | None:
        """Booleans ``(N,)``: pixels ``px`` ``(N, 2)`` of ``camera`` within its corners' support
        (:func:`mirrorlab.calibrate.support.corner_support`); None when it keeps no corners there."""
        from .support import DEFAULT_MAX_GAP_DEG, corner_support

        return corner_support(self.corners(camera), self.require_ok(), camera, px,
                              max_gap_deg=DEFAULT_MAX_GAP_DEG if max_gap_deg is None else max_gap_deg)

    def covariance(self):
        """``(ParameterCovariance, None)``, or ``(None, reason)`` when there is none (written before the
        uncertainty existed, missing, or not the one the calibration recorded)."""
        unc = self.document.get("uncertainty") or {}
        if self.path is None:
            return None, "a calibration made in memory has no covariance file"
        p = covariance_path(self.path)
        if "covariance_file" not in unc or not p.is_file():
            return None, unc.get("reason") or (f"the calibration has no covariance (written before the uncertainty "
                                               f"existed, or {p.name} is missing)")
        if hashlib.sha256(p.read_bytes()).hexdigest() != unc.get("covariance_sha256"):
            return None, f"{p.name} does not match the calibration's covariance_sha256"
        from .uncertainty import ParameterCovariance

        return ParameterCovariance.load(p), None
