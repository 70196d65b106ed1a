"""Reading a rendered dataset: :func:`open` and :class:`Dataset`."""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path
from typing import Iterator

import numpy as np

from ..errors import InputError
from ..geometry.camera import PinholeCamera
from ..geometry.rig import RigModel
from ..serialize import read_json
from ..surfaces.base import Surface, surface_from_dict
from .format import (DATASET_SCHEMA, TRUTH_SCHEMA, Frame, Manifest, View, ViewTruth, matches_height_field, read_manifest,
                     read_view_truth, sha256)

__all__ = ["Dataset", "open"]

def open(folder: str | Path, kind: str | None = None) -> "Dataset":  # noqa: A001 - mirrorlab.dataset.open(DIR)
    """The dataset in ``folder``; ``kind`` (``"rig"`` or ``"pinhole"``) refuses the other kind with a reason."""
    mp, man = read_manifest(folder)
    ds = Dataset(mp.parent, man)
    if kind is not None and man.kind != kind:
        what = {"rig": "a rig dataset (mirrorlab render dataset)", "pinhole": "a pinhole dataset (mirrorlab render pinhole)"}
        raise InputError(f"this is a {man.kind} dataset, not {what.get(kind, kind)}", field="kind", source=str(mp))
    return ds


@dataclass(frozen=True, eq=False)
class Dataset:
    """A dataset folder and its :class:`~.format.Manifest`."""

    folder: Path
    manifest: Manifest

    @property
    def manifest_path(self) -> Path:
        return self.folder / "manifest.json"

    @property
    def settings(self):
        return self.manifest.settings

    @property
    def scale(self) -> float:
        return self.manifest.settings.scale

    @property
    def frames(self) -> tuple[Frame, ...]:
        return self.manifest.frames

    @property
    def scene_name(self) -> str | None:
        return self.manifest.scene_name

    @property
    def scene_path(self) -> Path:
        return self.folder / self.manifest.scene_file

    def head(self, max_frames: int | None) -> "Dataset":
        """The same dataset limited to its first ``max_frames`` frames (all with None)."""
        if max_frames is None:
            return self
        return replace(self, manifest=self.manifest.with_frames(self.manifest.frames[:max_frames]))

    def require_frames(self) -> "Dataset":
        if not self.frames:
            raise InputError("the dataset has no frames", field="frames", source=str(self.manifest_path))
        return self

    def views(self) -> Iterator[tuple[Frame, View]]:
        for f in self.frames:
            for v in f.views:
                yield f, v

    def truth(self, view: View) -> ViewTruth:
        return read_view_truth(self.folder / view.gt)

    def scene(self):
        """The scene as rendered (``scene.json``, self-contained)."""
        from ..scene.scene import load_scene

        return load_scene(self.scene_path)

    # -- the rig -----------------------------------------------------------------------------------
    @property
    def T_world_rig(self) -> np.ndarray:
        return np.array(self.manifest.rig["T_world_rig"], float)

    @cached_property
    def designs(self) -> dict:
        """Per mirror name its :class:`~mirrorlab.design.mirror.MirrorDesign`, as stored in the manifest."""
        from ..design.mirror import MirrorDesign

        return {n: MirrorDesign.from_dict(m["design"], source=f"{self.manifest_path}: rig.mirrors.{n}.design")
                for n, m in self.manifest.rig.get("mirrors", {}).items()}

    def _model(self, surfaces: dict[str, Surface], nominal: bool) -> RigModel:
        rig = self.manifest.rig
        if not rig.get("mirrors"):
            raise InputError("the dataset has no mirrors (a pinhole dataset has no rig)", field="rig.mirrors",
                             source=str(self.manifest_path))
        names = tuple(rig["mirrors"])
        cams = tuple(rig["cameras"])
        sfx = "_nominal" if nominal else ""
        profiles = {n: d.profile for n, d in self.designs.items()}
        return RigModel(
            mirror_names=names, surfaces=tuple(surfaces[n] for n in names),
            r_ranges=tuple((profiles[n].stereo_inner_radius, profiles[n].outer_radius) for n in names),
            T_ref_mirror=tuple(np.array(rig["mirrors"][n][f"T_world_mirror{sfx}"], float) for n in names),
            camera_names=cams, camera_mirror=tuple(names.index(rig["cameras"][c]["mirror"]) for c in cams),
            intrinsics=tuple(PinholeCamera.from_dict(rig["cameras"][c]["intrinsics"]) for c in cams),
            T_ref_cam=tuple(np.array(rig["cameras"][c][f"T_world_cam{sfx}"], float) for c in cams),
            T_world_ref=np.eye(4), hyperbolas=tuple((profiles[n].a, profiles[n].b, profiles[n].r0) for n in names),
            source="nominal" if nominal else "truth", name=self.manifest.scene_name or "", frame="world")

    def nominal_rig(self) -> RigModel:
        """The rig as designed: the design surfaces and the poses without assembly errors (world frame)."""
        from ..surfaces.design import DesignSurface

        return self._model({n: DesignSurface.of(d) for n, d in self.designs.items()}, nominal=True)

    @cached_property
    def _truth_surfaces(self) -> dict[str, Surface]:
        man = self.manifest
        if man.schema == DATASET_SCHEMA:
            out = {}
            for n in man.mirror_names:
                rec = man.truth_surfaces.get(n)
                if rec is None:
                    raise InputError(f"no truth surface for mirror {n!r}", field=f"truth_surfaces.{n}",
                                     source=str(self.manifest_path))
                p = self.folder / rec["file"]
                if not p.is_file() or sha256(p) != rec.get("sha256"):
                    raise InputError(f"the truth surface {p} is missing or differs from the one rendered (checksum); "
                                     f"redo the dataset: {man.redo}", field=f"truth_surfaces.{n}", source=str(self.manifest_path))
                doc = read_json(p)
                if doc.get("schema") != TRUTH_SCHEMA:
                    raise InputError(f"unsupported schema {doc.get('schema')!r}", field="schema", source=str(p))
                out[n] = surface_from_dict(doc["surface"])
            return out
        return self._v1_truth_surfaces()

    def _v1_truth_surfaces(self) -> dict[str, Surface]:
        """Schema ``/1`` stored no float64 truth: re-derive it from the folder's own scene and settings
        (the route that rendered it) and check it against what the folder does store (the as-built poses
        and the float32 height fields); refuse on any disagreement."""
        from ..scene.realise import realise

        s = self.manifest.settings
        rr = realise(self.scene(), scale=s.scale, deform=s.deform, assembly=s.assembly, deform_seed=s.deform_seed)
        redo = f"redo it with its redo command ({self.manifest.redo}), which keeps its images and adds the truth"
        rig = self.manifest.rig
        for n, c in rr.cameras.items():
            stored = rig["cameras"][n]
            if (not np.array_equal(c.T_world_cam, np.array(stored["T_world_cam"], float))
                    or c.intrinsics != PinholeCamera.from_dict(stored["intrinsics"])):
                raise InputError(f"schema /1 dataset: the re-derived pose or intrinsics of camera {n!r} differ from the "
                                 f"ones rendered; {redo}", field=f"rig.cameras.{n}", source=str(self.manifest_path))
        for n, m in rr.mirrors.items():
            if not np.array_equal(m.T_world_mirror, np.array(rig["mirrors"][n]["T_world_mirror"], float)):
                raise InputError(f"schema /1 dataset: the re-derived pose of mirror {n!r} differs from the one rendered; {redo}",
                                 field=f"rig.mirrors.{n}.T_world_mirror", source=str(self.manifest_path))
            exr = self.manifest.ground_truth_surfaces.get(n)
            if m.deformation is not None:
                if exr is None:
                    raise InputError(f"schema /1 dataset without the height field of mirror {n!r}; {redo}",
                                     field=f"ground_truth_surfaces.{n}", source=str(self.manifest_path))
                if not matches_height_field(m.surface, self.folder / exr):
                    raise InputError(f"schema /1 dataset: the re-derived surface of mirror {n!r} differs from the stored "
                                     f"height field; {redo}", field=f"ground_truth_surfaces.{n}", source=str(self.manifest_path))
            elif exr is not None:
                raise InputError(f"schema /1 dataset: mirror {n!r} has a stored height field but its settings say no "
                                 f"deformation; {redo}", field="settings.deform", source=str(self.manifest_path))
        return {n: m.surface for n, m in rr.mirrors.items()}

    def as_built_rig(self) -> RigModel:
        """The rig exactly as rendered (world frame): the ground-truth surfaces the folder stores (float64)
        and the as-built poses and intrinsics of the manifest.  Never re-realised from seeds (schema
        ``/1`` folders excepted, see :meth:`_v1_truth_surfaces`)."""
        return self._model(self._truth_surfaces, nominal=False)

    def camera_names(self) -> tuple[str, ...]:
        return self.manifest.camera_names

