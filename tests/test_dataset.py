"""The dataset format and the one truth: what every consumer reads is exactly what was rendered.

Tiny renders (the 800x600 vertical test rig at half resolution, 1 spp) with ``--no-deform
--no-assembly`` and with ``--deform-seed 5``; the checks compare the truth that the score, the
stereo stage and the dense-depth quality read (``Dataset.as_built_rig`` and
``stereo.geometry.from_dataset``) with what the renderer was given, bit for bit.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from mirrorlab.errors import InputError
from mirrorlab.serialize import read_json

DATA = Path(__file__).parent / "data"
TINY = DATA / "tiny-vertical.toml"

pytestmark = pytest.mark.render


def _render(out: Path, *args: str) -> Path:
    """Through the command line, as a user would (``render dataset``)."""
    from click.testing import CliRunner

    from mirrorlab.cli import main

    r = CliRunner().invoke(main, ["render", "dataset", "--scene", str(TINY), "--out", str(out), "--scale", "0.5",
                                  "--spp", "1", *args])
    assert r.exit_code == 0, r.output
    return out


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    return _render(tmp_path_factory.mktemp("plain") / "ds", "--no-deform", "--no-assembly")


@pytest.fixture(scope="module")
def seeded(tmp_path_factory):
    return _render(tmp_path_factory.mktemp("seeded") / "ds", "--deform-seed", "5")


@pytest.fixture(scope="module")
def one_switch(tmp_path_factory):
    """Each switch alone: ``--no-deform`` (assembly errors on) and ``--no-assembly`` (deformation on)."""
    return [_render(tmp_path_factory.mktemp(n) / "ds", f"--{n}") for n in ("no-deform", "no-assembly")]


def _renderer_input(folder: Path):
    """The as-built rig the renderer was given for this folder: its own request, resolved the way
    ``render_dataset`` resolves it (the reference of these tests, not a route any consumer takes)."""
    from mirrorlab.dataset import open as open_dataset
    from mirrorlab.render.dataset import RenderRequest
    from mirrorlab.scene.realise import realise

    s = open_dataset(folder).settings
    req = RenderRequest.resolve(folder / "scene.json", folder, pairs=s.pairs, scale=s.scale, spp=s.spp, seed=s.seed,
                                deform_seed=s.deform_seed, deform=s.deform, assembly=s.assembly)
    return realise(req.scene, scale=req.scale, deform=req.deform, assembly=req.assembly, deform_seed=req.deform_seed)


def _grid(surface, r0: float, r1: float):
    r, phi = np.meshgrid(np.linspace(r0, r1, 37), np.linspace(0, 2 * np.pi, 91, endpoint=False), indexing="ij")
    return surface.sag(r, phi)


def test_manifest_and_view_truth_round_trip(seeded):
    """The typed values write exactly the JSON they read (schema /2)."""
    from mirrorlab.dataset import Manifest, ViewTruth, open as open_dataset

    raw = read_json(seeded / "manifest.json")
    assert raw["schema"] == "mirrorlab.dataset/3"
    assert Manifest.from_dict(raw).to_dict() == raw
    ds = open_dataset(seeded)
    assert len(ds.frames) == 1 and {v.camera for _f, v in ds.views()} == {"upper", "lower"}
    for _f, v in ds.views():
        g = read_json(seeded / v.gt)
        assert ViewTruth.from_dict(g).to_dict() == g
        assert v.complete(seeded)


def test_truth_every_consumer_sees_is_what_was_rendered(plain, seeded, one_switch):
    """Surfaces bit-identical to the renderer's (the stored float64 surface, and the render mesh made
    from it), poses equal to 1e-12 mm (exact where no frame change is involved)."""
    from mirrorlab.dataset import open as open_dataset
    from mirrorlab.io.ply import read_ply
    from mirrorlab.stereo.geometry import from_dataset
    from mirrorlab.surfaces.mesh import surface_mesh

    nodef, noasm = one_switch
    assert open_dataset(nodef).as_built_rig().surfaces[0].kind == "design"
    assert open_dataset(noasm).as_built_rig().surfaces[0].kind == "heightfield"
    for folder in (plain, seeded, nodef, noasm):
        rr = _renderer_input(folder)
        ds = open_dataset(folder)
        truth = ds.as_built_rig()                      # what the score reads
        stereo = from_dataset(ds, "truth").model       # what the stereo stage and the dense-depth quality read
        grid = ds.scene().render.mesh_grid
        for n, m in rr.mirrors.items():
            i = truth.mirror_index(n)
            p = m.design.profile
            assert truth.surfaces[i].to_dict() == m.surface.to_dict()
            for s in (truth.surfaces[i], stereo.surfaces[stereo.mirror_index(n)]):
                assert np.array_equal(_grid(s, p.inner_radius, p.outer_radius), _grid(m.surface, p.inner_radius, p.outer_radius))
            # the render mesh in assets/ is the stored truth, sampled (float32 file)
            v, _ = read_ply(folder / "assets" / f"mirror__{n}.ply")
            mesh = surface_mesh(truth.surfaces[i], p.inner_radius, p.outer_radius, grid[0], grid[1])
            assert np.array_equal(v, mesh.vertices.astype(np.float32).astype(float))
            assert np.array_equal(truth.T_world_mirror(n), m.T_world_mirror)
            assert np.allclose(stereo.T_world_mirror(n), m.T_world_mirror, rtol=0, atol=1e-12)
        for n, c in rr.cameras.items():
            assert np.array_equal(truth.T_world_cam(n), c.T_world_cam)
            assert truth.intrinsics[truth.camera_index(n)] == c.intrinsics
            assert np.allclose(truth.T_mirror_cam(n), rr.T_mirror_cam(n), rtol=0, atol=1e-12)


def test_without_errors_the_truth_is_the_nominal_rig(plain):
    """``--no-deform --no-assembly``: truth == nominal, although the folder's scene.json still says
    deformation and assembly errors are enabled (the switches live in the settings: a consumer that
    rebuilt the truth from the scene file got a deformed, mis-assembled rig)."""
    from mirrorlab.dataset import open as open_dataset
    from mirrorlab.stereo.geometry import from_dataset

    sc = read_json(plain / "scene.json")
    assert sc["deformation"]["enabled"] and sc["assembly"]["enabled"]
    ds = open_dataset(plain)
    t, n = ds.as_built_rig(), ds.nominal_rig()
    for m in t.mirror_names:
        p = ds.designs[m].profile
        assert np.array_equal(_grid(t.surfaces[t.mirror_index(m)], p.inner_radius, p.outer_radius),
                              _grid(n.surfaces[n.mirror_index(m)], p.inner_radius, p.outer_radius))
        assert np.array_equal(t.T_world_mirror(m), n.T_world_mirror(m))
    for c in t.camera_names:
        assert np.array_equal(t.T_world_cam(c), n.T_world_cam(c))
    gt, gn = from_dataset(ds, "truth"), from_dataset(ds, "nominal")
    for c in gt.sensors:
        assert np.array_equal(gt.sensor(c).T_mirror_cam, gn.sensor(c).T_mirror_cam)
        assert np.array_equal(gt.sensor(c).T_rig_pano, gn.sensor(c).T_rig_pano)


def test_depth_quality_of_truth_equals_nominal_without_errors(plain, tmp_path):
    """The issue's measurement in small: on a frame rendered without errors, depth against the truth
    with the nominal and the true geometry (same model-based expansion) gives the same quality."""
    from mirrorlab.dataset import open as open_dataset
    from mirrorlab.stereo.geometry import from_dataset
    from mirrorlab.stereo.run import default_spec, depth_frame

    ds = open_dataset(plain)
    q = {}
    for name in ("nominal", "truth"):
        g = from_dataset(ds, name)
        d = depth_frame([str(plain / "frames" / "0000")], tmp_path / name, g, default_spec(g, 512), method="model")
        assert d.quality is not None and d.quality.pixels_with_truth > 1000
        q[name] = d.quality
    assert q["truth"] == q["nominal"]


def test_deform_seed_reaches_the_stored_truth(seeded):
    """``--deform-seed 5``: the stored truth is the seed-5 print of each design (exactly), not the scene's seed."""
    from mirrorlab.deform.manufacturing import Deformation, load_deformation_spec
    from mirrorlab.dataset import open as open_dataset

    ds = open_dataset(seeded)
    assert ds.settings.deform_seed == 5
    sc = ds.scene()
    spec = load_deformation_spec(str(sc.deformation_spec_path()), 5)
    t = ds.as_built_rig()
    for n, d in ds.designs.items():
        doc = read_json(seeded / ds.manifest.truth_surfaces[n]["file"])
        assert doc["deformation_seed"] == 5
        assert np.array_equal(t.surfaces[t.mirror_index(n)].values, Deformation(d, spec).ground_truth().values)


def test_schema_1_folders_are_read_and_checked(seeded, tmp_path):
    """A folder written before the truth surfaces were stored (schema /1) reads through its own scene
    and settings, checked against its float32 height fields; a disagreement is refused, naming the redo."""
    from mirrorlab.dataset import open as open_dataset

    old = tmp_path / "v1"
    shutil.copytree(seeded, old)
    raw = read_json(old / "manifest.json")
    raw["schema"] = "mirrorlab.dataset/1"
    del raw["truth_surfaces"]
    (old / "manifest.json").write_text(json.dumps(raw))
    t1, t2 = open_dataset(old).as_built_rig(), open_dataset(seeded).as_built_rig()
    for a, b in zip(t1.surfaces, t2.surfaces):
        assert a.to_dict() == b.to_dict()
    # the stored height field no longer matches what the settings re-derive: refused
    raw["settings"]["deform_seed"] = 6
    (old / "manifest.json").write_text(json.dumps(raw))
    with pytest.raises(InputError, match="differs from the stored height field.*redo"):
        open_dataset(old).as_built_rig()
    # a /2 truth file that changed after rendering: refused by its checksum
    bad = tmp_path / "v2"
    shutil.copytree(seeded, bad)
    f = next((bad / "assets").glob("truth.*.json"))
    f.write_text(f.read_text().replace('"units"', '"units "'))
    with pytest.raises(InputError, match="checksum"):
        open_dataset(bad).as_built_rig()


def test_render_subcommands_and_the_old_form(plain, tmp_path):
    """``render check DIR`` == ``render --check DIR``; ``render --scene ...`` (every redo command written
    before the subcommands) still renders; the manifest's redo command redoes the folder (all views kept)."""
    import shlex

    from click.testing import CliRunner

    from mirrorlab.cli import main

    a = CliRunner().invoke(main, ["render", "check", str(plain)])
    b = CliRunner().invoke(main, ["render", "--check", str(plain)])
    assert a.exit_code == b.exit_code and a.output == b.output and "overall (cornerSubPix)" in a.output
    redo = read_json(plain / "manifest.json")["redo"]
    assert redo.startswith("mirrorlab render dataset ") and "--no-deform" in redo and "--no-assembly" in redo
    r = CliRunner().invoke(main, shlex.split(redo)[1:])
    assert r.exit_code == 0 and "0 views rendered, 2 already done" in r.output, r.output
    old_form = [x for x in shlex.split(redo)[1:] if x != "dataset"]
    r = CliRunner().invoke(main, old_form)
    assert r.exit_code == 0 and "2 already done" in r.output, r.output


def test_a_resumed_folder_keeps_the_truth_it_was_rendered_with(seeded, tmp_path):
    """Re-running into a folder whose stored truth differs from what this code derives (here: its truth
    file altered and re-recorded, as after a change of the deformation model) is refused, files untouched."""
    import hashlib

    from mirrorlab.render.dataset import render_dataset

    d = tmp_path / "ds"
    shutil.copytree(seeded, d)
    raw = read_json(d / "manifest.json")
    f = d / raw["truth_surfaces"]["upper"]["file"]
    f.write_text(f.read_text().replace('"units": "mm, mirror frame"', '"units": "mm"'))
    raw["truth_surfaces"]["upper"]["sha256"] = hashlib.sha256(f.read_bytes()).hexdigest()
    (d / "manifest.json").write_text(json.dumps(raw, indent=2) + "\n")
    before = {p: p.read_bytes() for p in d.rglob("*") if p.is_file()}
    with pytest.raises(InputError, match="truth surface of mirror 'upper'.*left untouched"):
        render_dataset(d / "scene.json", d, pairs=1, scale=0.5, spp=1, deform_seed=5, progress=False)
    assert {p: p.read_bytes() for p in d.rglob("*") if p.is_file()} == before


def test_redo_values_are_exact_and_old_option_forms_parse(seeded):
    from click.testing import CliRunner

    from mirrorlab.cli import main
    from mirrorlab.provenance import redo_command

    r = redo_command("x", ("a b",), {"scale": 0.1, "square-mm": 12.345678, "n": 1234567.0, "deform": False,
                                     "seed": None, "intrinsics": ["p", "q"]})
    assert r == "mirrorlab x 'a b' --scale 0.1 --square-mm 12.345678 --n 1234567 --no-deform --intrinsics p --intrinsics q"
    a = CliRunner().invoke(main, ["render", f"--check={seeded}"])
    b = CliRunner().invoke(main, ["render", "check", str(seeded)])
    # the same check ran (its verdict on this 1-spp half-size render is its own business: exit 0 or 1)
    assert a.exit_code == b.exit_code in (0, 1) and a.output == b.output and "overall (cornerSubPix)" in a.output
