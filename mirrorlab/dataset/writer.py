"""Writing a rendered dataset: :class:`DatasetWriter`, the one writer of ``manifest.json`` and ``*.gt.json``.

Every file is written to a temporary name and renamed; the manifest is rewritten after each view, so
an interrupted run leaves only complete views behind, and the same run again checks (SHA-256) and
keeps them.  A folder made with other settings (another ``config_hash``) is refused, never
overwritten; frames of an earlier, longer run stay listed.
"""

from __future__ import annotations

import hashlib
from dataclasses import replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..atomic import atomic_path
from ..errors import InputError
from ..serialize import json_text, read_json, write_json_atomic
from .format import (TRUTH_SCHEMA, Frame, Layer, Manifest, View, ViewTruth, matches_height_field, sha256, write_manifest,
                     write_view_truth)

__all__ = ["DatasetWriter", "merge_shards", "SHARD_STATUS"]

#: the status of a folder holding some of a dataset's frames (``render_dataset(frames=...)``)
SHARD_STATUS = "shard"


class DatasetWriter:
    """Owns one dataset folder while it is written.

    ``manifest``: the run's manifest without frames (status ``running``); an existing folder must
    hold the same ``config_hash``.  Its finished frames are available through :meth:`previous_frame`.
    """

    def __init__(self, folder: str | Path, manifest: Manifest):
        self.folder = Path(folder)
        mp = self.folder / "manifest.json"
        self._old: dict[int, Frame] = {}
        self._old_manifest: Manifest | None = None
        if mp.exists():
            try:
                old = Manifest.from_dict(read_json(mp), source=str(mp))
            except InputError as e:
                raise InputError(f"existing manifest is unreadable ({e.message}); use another --out", source=str(mp)) from e
            if old.config_hash != manifest.config_hash:
                raise InputError("this folder holds a dataset made with other settings; it is left untouched "
                                 "(choose another --out)", field="config_hash", source=str(mp))
            self._old = {f.index: f for f in old.frames}
            self._old_manifest = old
        self.folder.mkdir(parents=True, exist_ok=True)
        self.manifest = manifest
        self._frames: list[Frame] = []

    # -- inputs and truth --------------------------------------------------------------------------
    def write_inputs(self, scene, rr) -> None:
        """``scene.json`` with the designs and the deformation specs copied beside it (a self-contained redo):
        the scene's ``[deformation] spec`` as ``deformation.toml``, a mirror's own manufacturing class as
        ``deformations/<class>.toml``."""
        d = scene.to_dict()
        (self.folder / "designs").mkdir(exist_ok=True)
        for m in d["rig"]["mirrors"]:
            rm = rr.mirrors[m["name"]]
            p = self.folder / "designs" / f"{rm.design.name}.toml"
            if not p.exists():
                rm.design.save(p)
            m["design"] = f"designs/{rm.design.name}.toml"
            if rm.deformation is not None and rm.manufacturing is not None:
                (self.folder / "deformations").mkdir(exist_ok=True)
                rel = f"deformations/{rm.manufacturing}.toml"
                rm.deformation.spec.save(self.folder / rel)
                m["manufacturing"] = rel
        deformed = [m for m in rr.mirrors.values() if m.deformation is not None]
        if deformed:
            spec = next((m.deformation.spec for m in deformed if m.manufacturing is None), None)
            if spec is None:  # every mirror names its class: the scene's default spec is still copied (self-contained)
                from ..deform.manufacturing import load_deformation_spec

                spec = load_deformation_spec(str(scene.deformation_spec_path()), deformed[0].deformation.spec.seed)
            spec.save(self.folder / "deformation.toml")
            d["deformation"]["spec"] = "deformation.toml"
            d["deformation"]["seed"] = spec.seed  # one seed for every mirror (realise)
        write_json_atomic(self.folder / "scene.json", d)

    def write_truth(self, rr) -> None:
        """The ground-truth surface of every mirror, float64 (``assets/truth.<m>.json``, exactly the surface
        the render meshes are made from), and deformed ones also as a float32 EXR height field for viewers."""
        from ..io.exr import write_heightfield_exr

        a = self.folder / "assets"
        truth: dict[str, dict[str, str]] = {}
        exr: dict[str, str] = {}
        for name, m in rr.mirrors.items():
            p = a / f"truth.{name}.json"
            doc = {"schema": TRUTH_SCHEMA, "mirror": name, "design": m.design.name,
                   "deformation_seed": None if m.deformation is None else m.deformation.spec.seed,
                   "units": "mm, mirror frame", "surface": m.surface.to_dict()}
            text = json_text(doc)
            digest = hashlib.sha256(text.encode()).hexdigest()
            self._check_resumed_truth(name, m, digest)
            with atomic_path(p) as tmp:
                tmp.write_text(text)
            truth[name] = {"file": p.relative_to(self.folder).as_posix(), "sha256": digest}
            if m.deformation is not None:
                s = a / f"surface.{name}.exr"
                if not s.exists():
                    write_heightfield_exr(s, m.surface, meta={"design": m.design.name, "mirror": name,
                                                              "deformation_seed": str(m.deformation.spec.seed)})
                exr[name] = s.relative_to(self.folder).as_posix()
        self.manifest = replace(self.manifest, truth_surfaces=truth, ground_truth_surfaces=exr)

    def _check_resumed_truth(self, name: str, m, digest: str) -> None:
        """A folder being resumed keeps its images: the truth about to be stored must be the one they were
        rendered with (schema /2: its recorded checksum; /1: its float32 height field, to rounding)."""
        old = self._old_manifest
        if old is None:
            return
        where = str(self.folder / "manifest.json")
        rec = old.truth_surfaces.get(name)
        if rec is not None:
            if rec.get("sha256") != digest:
                raise InputError(f"the truth surface of mirror {name!r} this code derives differs from the one this "
                                 "folder was rendered with; it is left untouched (render into another --out)",
                                 field=f"truth_surfaces.{name}", source=where)
            return
        exr = old.ground_truth_surfaces.get(name)
        if (exr is not None) != (m.deformation is not None):
            raise InputError(f"mirror {name!r}: this folder was rendered {'with' if exr else 'without'} a deformation; "
                             "it is left untouched (render into another --out)", field=f"ground_truth_surfaces.{name}",
                             source=where)
        if exr is not None and not matches_height_field(m.surface, self.folder / exr):
            raise InputError(f"the surface of mirror {name!r} this code derives differs from the height field this "
                                 "folder was rendered with; it is left untouched (render into another --out)",
                                 field=f"ground_truth_surfaces.{name}", source=where)

    # -- frames and views --------------------------------------------------------------------------
    def previous_frame(self, index: int) -> Frame | None:
        return self._old.get(index)

    def frame_complete(self, frame: Frame | None, cameras) -> bool:
        return frame is not None and all((v := frame.view(c)) is not None and v.complete(self.folder) for c in cameras)

    def keep_frame(self, frame: Frame) -> None:
        """An earlier run's frame whose views are all complete."""
        self._frames.append(frame)
        self.flush()

    def begin_frame(self, index: int, T_world_board: np.ndarray | None, tries: int | None) -> None:
        self._frames.append(Frame(index, None if T_world_board is None else np.asarray(T_world_board, float), (), tries))
        (self.folder / "frames" / f"{index:04d}").mkdir(parents=True, exist_ok=True)

    def keep_view(self, view: View) -> None:
        self._frames[-1] = replace(self._frames[-1], views=self._frames[-1].views + (view,))
        self.flush()

    def write_view(self, camera: str, image: np.ndarray, linear: np.ndarray, maps: Mapping[str, np.ndarray],
                   truth: ViewTruth, render_info: Mapping[str, Any] | None, seconds: Mapping[str, float]) -> View:
        """PNG (sensor output), EXR (linear radiance and maps), GT JSON of the current frame's view."""
        from ..io.images import write_png, write_view_exr

        k = self._frames[-1].index
        rel = f"frames/{k:04d}/{camera}"
        write_png(self.folder / f"{rel}.png", image)
        write_view_exr(self.folder / f"{rel}.exr", linear, maps or None, meta={"camera": camera, "frame": str(k)})
        write_view_truth(self.folder / f"{rel}.gt.json", truth)
        v = View(camera, f"{rel}.png", f"{rel}.exr", f"{rel}.gt.json", int(truth.visible.sum()),
                 {x: sha256(self.folder / f"{rel}{ext}") for x, ext in (("image", ".png"), ("exr", ".exr"), ("gt", ".gt.json"))},
                 dict(render_info) if render_info is not None else None, dict(seconds))
        self.keep_view(v)
        return v

    def write_layer(self, camera: str, label: str, rgb: np.ndarray, window, spp: int, seed: int,
                    frame: int | None = None) -> Layer:
        """A layer of radiance (float32 EXR) of ``camera`` over ``window`` in the current frame's folder (or that of
        ``frame``, for a layer later frames share)."""
        from ..io.images import write_layer_exr

        k = self._frames[-1].index if frame is None else int(frame)
        rel = f"frames/{k:04d}/{camera}.{label}.exr"
        (self.folder / rel).parent.mkdir(parents=True, exist_ok=True)
        write_layer_exr(self.folder / rel, rgb, meta={"camera": camera, "frame": str(k), "label": label})
        return Layer(label, rel, tuple(int(v) for v in window), int(spp), int(seed), sha256(self.folder / rel))

    def write_layered_view(self, camera: str, layers, exposures, truth: ViewTruth,
                           render_info: Mapping[str, Any] | None, seconds: Mapping[str, float]) -> View:
        """A view of an experiment's sequence: its ``layers`` (written with :meth:`write_layer`), the ``exposures``
        synthesised from them on reading, and its truth."""
        k = self._frames[-1].index
        rel = f"frames/{k:04d}/{camera}"
        write_view_truth(self.folder / f"{rel}.gt.json", truth)
        v = View(camera, None, None, f"{rel}.gt.json", int(truth.visible.sum()), {"gt": sha256(self.folder / f"{rel}.gt.json")},
                 dict(render_info) if render_info is not None else None, dict(seconds), tuple(layers), tuple(exposures))
        self.keep_view(v)
        return v

    # -- the manifest ---------------------------------------------------------------------------------
    def flush(self) -> None:
        self.manifest = self.manifest.with_frames(self._frames)
        write_manifest(self.folder, self.manifest)

    def fail(self, frame: int, reason: str) -> None:
        self.manifest = replace(self.manifest, status="failed", failure={"frame": frame, "reason": reason})
        self.flush()

    def complete(self, n_frames: int, timing_s: Mapping[str, Any], status: str = "complete") -> Manifest:
        """Status ``complete`` (or ``shard``: some of the frames, for :func:`merge_shards`); frames of an earlier,
        longer run stay listed (their files are untouched)."""
        done = {f.index for f in self._frames}
        self._frames += [f for i, f in sorted(self._old.items()) if i >= n_frames and i not in done]
        self.manifest = replace(self.manifest, status=status, timing_s=dict(timing_s))
        self.flush()
        return self.manifest


def merge_shards(out: str | Path, shards: list[str | Path]) -> Manifest:
    """One dataset folder ``out`` from shard folders that each rendered some of its frames with the same settings
    (same ``config_hash``; ``render_dataset(..., frames=...)``): the first shard's inputs, truth and assets, every
    shard's frames (their files moved, their SHA-256 checked), one manifest with the frames in order, status
    ``complete``.  The shards are removed once ``out`` is written.  ``out`` must not exist yet."""
    import shutil

    out = Path(out)
    dirs = [Path(p) for p in shards]
    if not dirs:
        raise InputError("no shards to merge", source=str(out))
    if out.exists():
        raise InputError("the merged dataset's folder exists already; it is left untouched", source=str(out))
    mans = []
    for d in dirs:
        mp = d / "manifest.json"
        m = Manifest.from_dict(read_json(mp), source=str(mp))
        if m.status not in (SHARD_STATUS, "complete"):
            raise InputError(f"shard not finished (status {m.status!r})", field="status", source=str(mp))
        if mans and m.config_hash != mans[0].config_hash:
            raise InputError("shard made with other settings than the first", field="config_hash", source=str(mp))
        mans.append(m)
    seen: dict[int, Path] = {}
    for d, m in zip(dirs, mans):
        for f in m.frames:
            if f.index in seen:
                raise InputError(f"frame {f.index} is in two shards ({seen[f.index]} and {d})", source=str(d))
            seen[f.index] = d
    tmp = out.with_name(out.name + ".merging")
    if tmp.exists():
        shutil.rmtree(tmp)
    shutil.copytree(dirs[0], tmp)
    frames = list(mans[0].frames)
    for d, m in zip(dirs[1:], mans[1:]):
        for f in m.frames:
            src = d / "frames" / f"{f.index:04d}"
            shutil.copytree(src, tmp / "frames" / f"{f.index:04d}")
            frames.append(f)
    frames.sort(key=lambda f: f.index)
    for f in frames:
        for v in f.views:
            if not v.complete(tmp):
                raise InputError(f"frame {f.index} view {v.camera}: its files do not match their SHA-256 after the merge",
                                 source=str(tmp))
    redo = mans[0].redo.replace(str(dirs[0]), str(out)) if mans[0].redo else None
    timing = {"shards": [dict(m.timing_s) for m in mans],
              "total": max(float(m.timing_s.get("total") or 0.0) for m in mans),
              "rendered_views": sum(int(m.timing_s.get("rendered_views") or 0) for m in mans)}
    merged = replace(mans[0], frames=tuple(frames), status="complete", redo=redo, timing_s=timing)
    write_manifest(tmp, merged)
    tmp.rename(out)
    for d in dirs:
        shutil.rmtree(d, ignore_errors=True)
    return merged
