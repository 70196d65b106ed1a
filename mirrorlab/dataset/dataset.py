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
from .format import (TRUTH_SCHEMA, Frame, Manifest, View, ViewTruth, matches_height_field, read_manifest,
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

    def require_board_frames(self) -> "Dataset":
        """Itself, when its views are rendered images (of boards); an experiment's dataset, whose views are windows of
        layers, is refused naming what it is."""
        if any(v.layered for _f, v in self.views()):
            seq = self.scene().world.sequence
            raise InputError(f"an experiment's dataset ({seq.experiment if seq else 'layered views'}): its views are "
                             "windows of radiance, not board images; calibrate, score and render check need a board "
                             "dataset (render dataset of a scene without [world.sequence])", field="frames.views",
                             source=str(self.manifest_path))
        return self

    def views(self) -> Iterator[tuple[Frame, View]]:
        for f in self.frames:
            for v in f.views:
                yield f, v

    def truth(self, view: View) -> ViewTruth:
        return read_view_truth(self.folder / view.gt)

    def scene(self):
        """The scene as rendered (``scene.json``, self-contained)."""
        return self._scene

    @cached_property
    def _scene(self):
        from ..scene.scene import load_scene

        return load_scene(self.scene_path)

    # -- images ------------------------------------------------------------------------------------
    def image(self, view: View) -> np.ndarray:
        """The digital image of ``view`` at its camera's full size: the PNG it was rendered to, or its one exposure
        synthesised from its layers (:meth:`exposure`; zero outside the exposure's region)."""
        if not view.layered:
            from ..io.images import read_png

            return read_png(self.folder / view.image)
        img, (x0, y0, w, h) = self.exposure(view)
        K = self._intrinsics(view.camera)
        full = np.zeros((K.height, K.width) + img.shape[2:], img.dtype)
        full[y0:y0 + h, x0:x0 + w] = img
        return full

    def exposure(self, view: View, label: str | None = None) -> tuple[np.ndarray, tuple[int, int, int, int]]:
        """``(image, region)``: the digital image of exposure ``label`` of a layered view (None: its only one) over its
        region ``(x0, y0, w, h)``: its layers pasted in order, through the scene's sensor model and the camera's colour
        filter, the noise drawn from the exposure's seed (:class:`~.format.Exposure`)."""
        from ..scene.sensor import apply_sensor

        try:
            e = view.exposure(label)
        except KeyError as err:
            raise InputError(str(err.args[0]), field="frames.views.exposures", source=str(self.manifest_path)) from None
        x0, y0, w, h = e.region
        lin = np.zeros((h, w, 3), np.float32)
        for name in e.layers:
            try:
                layer = view.layer(name)
            except KeyError as err:
                raise InputError(str(err.args[0]), field="frames.views.layers", source=str(self.manifest_path)) from None
            lx, ly, lw, lh = layer.window
            a = self._layer(layer.file, layer.sha256)
            if a.shape[:2] != (lh, lw):
                raise InputError(f"layer {name!r} is {a.shape[1]}x{a.shape[0]} px, its window {lw}x{lh}",
                                 field=f"frames.views.layers.{name}", source=str(self.manifest_path))
            xa, ya, xb, yb = max(lx, x0), max(ly, y0), min(lx + lw, x0 + w), min(ly + lh, y0 + h)
            if xa < xb and ya < yb:
                lin[ya - y0:yb - y0, xa - x0:xb - x0] = a[ya - ly:yb - ly, xa - lx:xb - lx]
        sc = self.scene()
        return apply_sensor(lin, sc.sensor, e.sensor_seed, sc.rig.camera(view.camera).bayer), e.region

    def _layer(self, rel: str, digest: str) -> np.ndarray:
        """A layer's radiance, read once per dataset value (a shared background is read once for its frames)."""
        cache = self._layers
        if rel not in cache:
            from ..io.images import read_layer_exr

            p = self.folder / rel
            if not p.is_file() or sha256(p) != digest:
                raise InputError(f"layer {rel} is missing or differs from the one rendered (checksum); redo the dataset: "
                                 f"{self.manifest.redo}", field="frames.views.layers", source=str(self.manifest_path))
            while len(cache) >= 4:          # a few backgrounds of 20 Mpx at most
                cache.pop(next(iter(cache)))
            cache[rel] = read_layer_exr(p)
        return cache[rel]

    @cached_property
    def _layers(self) -> dict[str, np.ndarray]:
        return {}

    def _intrinsics(self, camera: str) -> PinholeCamera:
        return PinholeCamera.from_dict(self.manifest.rig["cameras"][camera]["intrinsics"])

    # -- what consumers found in it ------------------------------------------------------------------
    def detections(self, name: str, key: str):
        """The records a detector stored in this dataset under ``name`` (:func:`mirrorlab.dataset.writer.write_detections`)
        when they were made with ``key`` (the detector's settings and the images' checksums); None otherwise."""
        from .format import read_detections

        return read_detections(self.folder, name, key)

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
        if man.schema != "mirrorlab.dataset/1":         # /2 on: the float64 truth is stored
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

    def real_rig(self):
        """The rig exactly as rendered as a :class:`~mirrorlab.scene.realise.RealRig` (for what needs the scene's solids
        beside the geometry, e.g. the analytic occluders): the stored truth surfaces, poses, intrinsics and lenses, and
        the scene's camera housings; never re-realised from seeds."""
        from ..scene.realise import RealRig

        return RealRig.from_stored(self.scene(), self.manifest.rig, self._truth_surfaces)

    def as_built_rig(self) -> RigModel:
        """The rig exactly as rendered (world frame): the ground-truth surfaces the folder stores (float64)
        and the as-built poses and intrinsics of the manifest.  Never re-realised from seeds (schema
        ``/1`` folders excepted, see :meth:`_v1_truth_surfaces`)."""
        return self._model(self._truth_surfaces, nominal=False)

    def camera_names(self) -> tuple[str, ...]:
        return self.manifest.camera_names

