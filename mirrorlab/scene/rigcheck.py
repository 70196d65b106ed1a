"""The geometric rig check: refuse, in seconds and naming the part, a rig that cannot work.

Run by ``render`` (before anything is rendered), ``design metrics`` and ``sweep``.  It refuses:

* a camera that cannot see the stereo part of its mirror (no ray of its fan meets it, or fewer than
  :data:`MIN_CLEAR_FRACTION` of those that do have both legs clear);
* a view blocked by the other mirror, a camera body or a part (more than :data:`MAX_BLOCKED_FRACTION`
  of the stereo rays blocked by one solid on the camera-mirror leg, or on the outgoing leg by any solid
  but the world's own parts, whose shadowing of the scene is the scene's business);
* overlapping solids (mirror bodies, lens barrels, camera housings, parts; nominal poses, exact mesh
  intersection: more than :data:`MAX_OVERLAP_MM3`), except a part and what it is ``attached_to``;
* a declared ``rig.baseline_mm`` that disagrees with the mirror positions: the stereo baseline is the
  distance between the two mirrors' viewpoints (each design's inner focus ``z = b - c`` on its axis,
  what depth depends on), within :data:`BASELINE_TOL_MM`.

Smaller blockages are warnings, with the fraction per solid.  The result is a typed value
(:class:`RigCheck`, ``to_dict``); :meth:`RigCheck.raise_if_refused` raises :class:`~mirrorlab.errors.RigError`
naming the scene file and the field of the first problem, listing all.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import RigError
from ..frames import apply_T
from .realise import RealRig
from .sight import REGION_STEREO, CameraSight, camera_sight, occluders

__all__ = ["RigProblem", "RigCheck", "check_rig_geometry", "rig_solids", "vertex_distance_mm", "viewpoints_world", "stereo_baseline_mm", "MIN_CLEAR_FRACTION",
           "MAX_BLOCKED_FRACTION", "MAX_OVERLAP_MM3", "BASELINE_TOL_MM"]

MIN_CLEAR_FRACTION = 0.25      # of the stereo part's rays with both legs clear
MAX_BLOCKED_FRACTION = 0.5     # of the stereo part's rays blocked by one rig solid
WARN_BLOCKED_FRACTION = 0.02
MAX_OVERLAP_MM3 = 1.0          # shared volume of two solids: a collision (touching faces share none)
BASELINE_TOL_MM = 0.05


@dataclass(frozen=True)
class RigProblem:
    kind: str       # no-stereo | blocked | collision | baseline
    field: str
    message: str

    def to_dict(self) -> dict[str, str]:
        return {"kind": self.kind, "field": self.field, "message": self.message}


@dataclass(frozen=True)
class RigCheck:
    """Problems (refusals) and warnings; per camera the stereo rays' clear fraction and blockers; the
    solids' overlaps; the baseline (declared, measured viewpoint to viewpoint); the time taken."""

    problems: tuple[RigProblem, ...]
    warnings: tuple[str, ...]
    cameras: dict[str, dict[str, Any]]
    overlaps: tuple[dict[str, Any], ...]
    baseline: dict[str, Any]
    seconds: float
    source: str | None = field(default=None, compare=False)

    @property
    def ok(self) -> bool:
        return not self.problems

    def to_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "problems": [p.to_dict() for p in self.problems], "warnings": list(self.warnings),
                "cameras": self.cameras, "overlaps": list(self.overlaps), "baseline": self.baseline,
                "seconds": round(self.seconds, 3)}

    def raise_if_refused(self) -> None:
        if self.problems:
            p = self.problems[0]
            more = "".join(f"; also {q.field}: {q.message}" for q in self.problems[1:])
            raise RigError(f"rig check: {p.message}{more}", field=p.field, source=self.source)


def viewpoints_world(rr: RealRig, nominal: bool = True) -> dict[str, np.ndarray]:
    """Each mirror's viewpoint (world, mm): its design's inner focus ``(0, 0, b - c)`` in the mirror frame
    (the single viewpoint of a central hyperboloid; for a radially offset profile the axial position of
    its focal ring)."""
    out = {}
    for n, m in rr.mirrors.items():
        p = m.design.profile
        T = m.T_world_mirror_nominal if nominal else m.T_world_mirror
        out[n] = apply_T(T, np.array([0.0, 0.0, p.b - p.c]))
    return out


def stereo_baseline_mm(rr: RealRig, nominal: bool = True) -> float | None:
    """Distance (mm) between the viewpoints of the mirrors the cameras view (the first two); None with fewer."""
    viewed = list(dict.fromkeys(c.mirror for c in rr.cameras.values()))
    if len(viewed) < 2:
        return None
    v = viewpoints_world(rr, nominal)
    return float(np.linalg.norm(v[viewed[0]] - v[viewed[1]]))


def _view_problems(rr: RealRig, sights: dict[str, CameraSight], problems: list, warnings: list) -> dict[str, dict[str, Any]]:
    sc = rr.scene
    out: dict[str, dict[str, Any]] = {}
    world_parts = {f"part:{p.name}" for p in sc.rig.parts if p.frame == "world"}
    for i, cm in enumerate(sc.rig.cameras):
        s = sights[cm.name]
        st = s.region == REGION_STEREO
        n = int(st.sum())
        where = f"rig.cameras[{i}]"
        info: dict[str, Any] = {"stereo_rays": n, "rays": int(s.in_image.sum())}
        if n == 0:
            problems.append(RigProblem("no-stereo", where, f"camera {cm.name!r} cannot see the stereo part of mirror "
                                                            f"{cm.mirror!r}: none of its {int(s.in_image.sum())} rays meets it"))
            out[cm.name] = info
            continue
        clear = s.clear()
        info["clear_fraction"] = round(float(clear.sum() / n), 4)
        world = np.array([oc.owner in world_parts for oc in s.occluders] + [False])
        # the refusal below counts the rig's own solids only: the world's parts shadowing the scene is the scene's business
        clear_rig = st & (s.blocked_in < 0) & ((s.blocked_out < 0) | world[s.blocked_out])
        refused_here = False
        for leg, arr in (("camera-mirror", s.blocked_in), ("outgoing", s.blocked_out)):
            b = arr[st]
            idx, cnt = np.unique(b[b >= 0], return_counts=True)
            by = {s.occluders[j].name: round(float(c / n), 4) for j, c in zip(idx, cnt)}
            info[f"blocked_{leg.replace('-', '_')}"] = by
            for j, c in zip(idx, cnt):
                oc, frac = s.occluders[j], float(c / n)
                refuse = frac > MAX_BLOCKED_FRACTION and not (leg == "outgoing" and oc.owner in world_parts)
                msg = (f"camera {cm.name!r}: {oc.name} blocks {100 * frac:.0f} % of the stereo part's rays "
                       f"({leg} leg)")
                if refuse:
                    problems.append(RigProblem("blocked", oc.field, msg))
                    refused_here = True
                elif frac >= WARN_BLOCKED_FRACTION:
                    warnings.append(msg)
        if clear_rig.sum() / n < MIN_CLEAR_FRACTION and not refused_here:
            problems.append(RigProblem("blocked", where, f"camera {cm.name!r} sees only {100 * clear_rig.sum() / n:.0f} % of "
                                                         f"the stereo part of mirror {cm.mirror!r} past the rig's own solids "
                                                         f"(need {100 * MIN_CLEAR_FRACTION:.0f} %)"))
        out[cm.name] = info
    return out


def rig_solids(rr: RealRig) -> list[tuple[str, str, str, Any]]:
    """``(name, owner, field, manifold)`` of every solid at its nominal pose (world)."""
    from ..geometry import solids as S

    sc = rr.scene
    out = []
    for i, mm in enumerate(sc.rig.mirrors):
        m = rr.mirrors[mm.name]
        out.append((f"mirror {mm.name!r} body", f"mirror:{mm.name}", f"rig.mirrors[{i}]",
                    S.transformed(S.mirror_body(m.design, n_phi=96), m.T_world_mirror_nominal)))
    for i, cm in enumerate(sc.rig.cameras):
        c = rr.cameras[cm.name]
        T = c.T_world_cam_nominal
        z0, z1 = -c.lens_front_mm, -c.lens_front_mm - c.lens_length_mm
        out.append((f"camera {cm.name!r} lens", f"camera:{cm.name}", f"rig.cameras[{i}].lens_radius_mm",
                    S.cylinder(apply_T(T, np.array([0, 0, z1])), apply_T(T, np.array([0, 0, z0])), c.lens_radius_mm)))
        bx, by, bz = c.body_size_mm
        out.append((f"camera {cm.name!r} body", f"camera:{cm.name}", f"rig.cameras[{i}].body_size_mm",
                    S.box([-bx / 2, -by / 2, z1 - bz], [bx / 2, by / 2, z1], T)))
    for i, part in enumerate(sc.rig.parts):
        T = rr.T_world_rig if part.frame == "rig" else np.eye(4)
        if part.kind == "cylinder":
            solid = S.cylinder(apply_T(T, np.array(part.p0_mm)), apply_T(T, np.array(part.p1_mm)), part.radius_mm)
        else:
            c = np.array(part.centre_mm)
            h = np.array(part.size_mm) / 2
            solid = S.box(c - h, c + h, T)
        out.append((f"part {part.name!r}", f"part:{part.name}", f"rig.parts[{i}]", solid))
    return out


def _overlaps(rr: RealRig, problems: list) -> list[dict[str, Any]]:
    from ..geometry.solids import overlap_mm3

    sol = rig_solids(rr)
    attached = {(f"part:{p.name}", p.attached_to) for p in rr.scene.rig.parts if p.attached_to}
    attached |= {(b, a) for a, b in attached}
    boxes = [np.array(s[3].bounding_box()).reshape(2, 3) for s in sol]
    out = []
    for i in range(len(sol)):
        for j in range(i + 1, len(sol)):
            if sol[i][1] == sol[j][1] or (sol[i][1], sol[j][1]) in attached:   # one part, or fixed together
                continue
            if np.any(boxes[i][1] < boxes[j][0]) or np.any(boxes[j][1] < boxes[i][0]):
                continue
            v = overlap_mm3(sol[i][3], sol[j][3])
            if v > 1e-6:
                out.append({"a": sol[i][0], "b": sol[j][0], "volume_mm3": round(v, 3)})
            if v > MAX_OVERLAP_MM3:
                problems.append(RigProblem("collision", sol[i][2] if sol[i][1].startswith("camera") else sol[j][2],
                                           f"{sol[i][0]} and {sol[j][0]} overlap by {v:.1f} mm^3"))
    return out


def vertex_distance_mm(rr: RealRig) -> float | None:
    """Distance (mm) between the nominal vertices of the first two mirrors (what the seed scenes' ``baseline_mm``
    held before the stereo baseline was defined viewpoint to viewpoint)."""
    ms = list(rr.mirrors.values())
    if len(ms) < 2:
        return None
    return float(np.linalg.norm(ms[0].T_world_mirror_nominal[:3, 3] - ms[1].T_world_mirror_nominal[:3, 3]))


def check_rig_geometry(rr: RealRig, sights: dict[str, CameraSight] | None = None, *, n_az: int = 72,
                       n_r: int = 160, legacy_baseline: bool = False) -> RigCheck:
    """The geometric check of ``rr`` (its poses as given for the rays, nominal poses for the solids).
    ``legacy_baseline``: a declared baseline equal to the vertex-to-vertex distance (a scene written before the
    baseline was defined viewpoint to viewpoint, e.g. an old dataset's scene.json) is a warning, not a problem."""
    t0 = time.perf_counter()
    problems: list[RigProblem] = []
    warnings: list[str] = []
    occ = occluders(rr)
    sights = sights or {c: camera_sight(rr, c, n_az=n_az, n_r=n_r, occ=occ) for c in rr.cameras}
    cams = _view_problems(rr, sights, problems, warnings)
    overlaps = _overlaps(rr, problems)
    declared = rr.scene.rig.baseline_mm
    measured = stereo_baseline_mm(rr)
    base = {"declared_mm": declared, "viewpoint_to_viewpoint_mm": None if measured is None else round(measured, 4),
            "viewpoints_world_mm": {n: np.round(v, 4).tolist() for n, v in viewpoints_world(rr).items()},
            "definition": "distance between the viewed mirrors' viewpoints (each design's inner focus z = b - c on its axis)"}
    if declared is not None:
        if measured is None:
            problems.append(RigProblem("baseline", "rig.baseline_mm", "a baseline is declared, but the cameras view fewer "
                                                                      "than two mirrors"))
        elif abs(declared - measured) > BASELINE_TOL_MM and legacy_baseline and \
                abs(declared - (vertex_distance_mm(rr) or -1.0)) <= BASELINE_TOL_MM:
            warnings.append(f"baseline_mm = {declared:g} is the mirrors' vertex-to-vertex distance (as scene files said "
                            f"before the stereo baseline was defined viewpoint to viewpoint); the stereo baseline is "
                            f"{measured:.2f} mm")
        elif abs(declared - measured) > BASELINE_TOL_MM:
            problems.append(RigProblem("baseline", "rig.baseline_mm",
                                       f"baseline_mm = {declared:g} disagrees with the mirror positions: their viewpoints "
                                       f"are {measured:.2f} mm apart (the stereo baseline is viewpoint to viewpoint)"))
    return RigCheck(tuple(problems), tuple(warnings), cams, tuple(overlaps), base, time.perf_counter() - t0,
                    source=rr.scene.source)
