"""Manufacturing classes (cad/deformations/): seeded, reproducible, the commercial form error, relative
amplitudes, per-mirror classes in scenes, and the surfaces and dataset hashes made before the classes existed."""

import dataclasses
import hashlib
import re
from pathlib import Path

import numpy as np
import pytest

from mirrorlab.deform import (AssemblyTolerance, CoatSpec, Deformation, DeformationSpec, FormSpec, SandingSpec,
                              load_deformation_spec, manufacturing_class_path, manufacturing_classes)
from mirrorlab.design import load_design
from mirrorlab.errors import DeformationError, InputError
from mirrorlab.scene import load_scene
from mirrorlab.scene.realise import realise

DATA = Path(__file__).parent / "data"


def _spec(cls: str, seed: int, **over) -> DeformationSpec:
    return load_deformation_spec(str(manufacturing_class_path(cls)), seed, **over)


def _grid(d, n_r=97, n_phi=256):
    p = d.profile
    return np.meshgrid(np.linspace(p.inner_radius, p.outer_radius, n_r), 2 * np.pi * np.arange(n_phi) / n_phi,
                       indexing="ij")


def _size_mm(spec: DeformationSpec, r_out: float) -> float:
    """The size the class asks for: its sanding amplitude or its form error's RMS."""
    return spec.sanding.amplitude_mm(r_out) if spec.sanding is not None else spec.form.rms(r_out)


def test_the_classes_exist_with_their_provenance():
    classes = manufacturing_classes()
    assert {"objet-sanded", "fdm-lightly-sanded", "commercial-moulded", "commercial-diamond-turned"} <= set(classes)
    for c in classes:
        spec = _spec(c, 1)
        assert spec.provenance, f"{c}: no [provenance] table"
        # the provenance is kept with the spec: in its dict and in the TOML it saves
        assert DeformationSpec.from_dict(spec.to_dict()).provenance == spec.provenance
    com = _spec("commercial-moulded", 1)
    assert com.printing is None and com.sanding is None and com.form is not None  # no print steps, no sanding


@pytest.mark.parametrize("cls", ["objet-sanded", "fdm-lightly-sanded", "commercial-moulded", "commercial-diamond-turned"])
@pytest.mark.parametrize("design", ["jud2014-bottom", "vstone-vs-c450mr"])
def test_each_class_is_seeded_and_reproducible(cls, design):
    d = load_design(design)
    R, P = _grid(d)
    a = Deformation(d, _spec(cls, 7)).deviation(R, P)
    b = Deformation(d, _spec(cls, 7)).deviation(R, P)
    c = Deformation(d, _spec(cls, 8)).deviation(R, P)
    np.testing.assert_array_equal(a, b)
    # another seed is another part: it differs by a good part of the class's size (a tenth: two random
    # fields of that size differ by about their own size), not by rounding
    assert np.abs(a - c).max() > 0.1 * _size_mm(_spec(cls, 7), d.profile.outer_radius)


def _area_rms(d: Deformation, n_r=400, n_phi=1440) -> tuple[float, float]:
    """Area-weighted mean and RMS of the form error over the reflective surface, on a midpoint grid other than
    the reference grid the scaling uses."""
    p = d.design.profile
    r = p.inner_radius + (np.arange(n_r) + 0.5) * (p.outer_radius - p.inner_radius) / n_r
    phi = (np.arange(n_phi) + 0.5) * 2 * np.pi / n_phi
    R, P = np.meshgrid(r, phi, indexing="ij")
    f = d.form(R, P)
    w = r / r.sum()
    mean = float(w @ f.mean(axis=1))
    return mean, float(np.sqrt(w @ ((f - mean) ** 2).mean(axis=1)))


@pytest.mark.parametrize("design", ["vstone-vs-c450mr", "jud2014-bottom"])  # a full disc and an annulus
def test_commercial_form_error_hits_its_rms_and_is_smooth(design):
    d = load_design(design)
    df = Deformation(d, _spec("commercial-moulded", 3))
    target = df.spec.form.rms_mm
    assert target == 0.002
    # the RMS over the reflective surface is the target: the scaling is exact on its 257 x 720 trapezoid grid, and
    # this midpoint grid integrates the same smooth polynomial field to ~1e-4 relative (measured 6e-5)
    mean, rms = _area_rms(df)
    assert rms == pytest.approx(target, rel=1e-3)
    assert abs(mean) < 1e-3 * target  # piston removed
    # the whole deviation is the form error plus the uniform coat: no print steps, no sanding
    R, P = _grid(d)
    np.testing.assert_array_equal(df.steps(R, P), 0.0)
    np.testing.assert_array_equal(df.removal(R, P), 0.0)
    np.testing.assert_allclose(df.deviation(R, P), df.form(R, P) + df.coat(R, P), rtol=0, atol=1e-15)
    # smooth: no azimuthal harmonic above max_harmonic (round-off only) ...
    f = df.form(R, P)
    spec = np.abs(np.fft.rfft(f, axis=1))
    M = df.spec.form.max_harmonic
    assert spec[:, M + 1:].max() < 1e-9 * spec[:, :M + 1].max()
    # ... and along the radius a polynomial of degree M + 2 (J - 1) in r (Zernike-like terms): a fit of that degree
    # leaves round-off, where print steps or sanding spots would leave a residual of their size
    J = df.spec.form.radial_modes
    r = R[:, 0]
    coef = np.polynomial.polynomial.polyfit(r / d.profile.outer_radius, f, M + 2 * (J - 1))
    resid = f - np.polynomial.polynomial.polyval(r / d.profile.outer_radius, coef).T
    assert np.abs(resid).max() < 1e-6 * target
    # the class's coarse grid represents it: far below the 1 um limit of the resolution warning (measured 0.01 um)
    hf = df.ground_truth()
    assert df.interpolation_error(hf)["max_mm"] < 1e-4 and not df.resolution_warnings(hf)


def test_form_error_rms_relative_scales_with_the_mirror_size():
    spec = DeformationSpec(seed=2, printing=None, sanding=None, form=FormSpec(rms_relative=1e-4))
    for design in ("vstone-vs-c450mr", "jud2014-bottom"):   # outer radius 22.5 and 35 mm
        d = load_design(design)
        _, rms = _area_rms(Deformation(d, spec))
        assert rms == pytest.approx(1e-4 * d.profile.outer_radius, rel=1e-3)  # tolerance as in the test above
    with pytest.raises(DeformationError, match="form.rms_mm"):
        DeformationSpec(seed=1, form=FormSpec(rms_mm=0.001, rms_relative=1e-4))
    with pytest.raises(DeformationError, match="form.rms_mm"):
        DeformationSpec(seed=1, form=FormSpec())


def _asym_peak(d: Deformation) -> float:
    p = d.design.profile
    R, P = np.meshgrid(np.linspace(p.inner_radius, p.outer_radius, 257), 2 * np.pi * np.arange(720) / 720, indexing="ij")
    rem = d.removal(R, P)
    return float(np.abs(rem - rem.mean(axis=1, keepdims=True)).max())


def test_relative_sanding_amplitude_scales_with_the_mirror_size(tmp_path):
    rel = 0.005
    spec = DeformationSpec(seed=4, sanding=SandingSpec(amplitude=None, amplitude_relative=rel))
    peaks = {}
    for design in ("vstone-vs-c450mr", "jud2014-bottom"):
        d = load_design(design)
        peaks[design] = _asym_peak(Deformation(d, spec))
        # exact on the reference grid the scaling uses (as for the absolute amplitude in test_deform.py)
        assert peaks[design] == pytest.approx(rel * d.profile.outer_radius, rel=1e-9)
    assert peaks["jud2014-bottom"] / peaks["vstone-vs-c450mr"] == pytest.approx(35.0 / 22.5, rel=1e-9)
    # the absolute amplitude does not scale: +-0.25 mm on both unless asked
    for design in ("vstone-vs-c450mr", "jud2014-bottom"):
        assert _asym_peak(Deformation(load_design(design), DeformationSpec(seed=4))) == pytest.approx(0.25, rel=1e-9)
    # in a file: amplitude_relative alone; with amplitude too it is refused, naming the file and field
    f = tmp_path / "rel.toml"
    f.write_text(f"[sanding]\namplitude_relative = {rel}\n")
    s = load_deformation_spec(f, seed=4)
    assert s == spec and s.sanding.amplitude is None
    assert load_deformation_spec(s.save(tmp_path / "back.toml"), seed=4) == spec
    assert DeformationSpec.from_dict(s.to_dict()) == spec
    # an absolute override (--amplitude) replaces the relative amplitude
    assert load_deformation_spec(f, seed=4, **{"sanding.amplitude": 0.1}).sanding.amplitude_mm(35.0) == 0.1
    f.write_text(f"[sanding]\namplitude = 0.2\namplitude_relative = {rel}\n")
    with pytest.raises(DeformationError) as e:
        load_deformation_spec(f, seed=4)
    assert str(e.value).startswith(f"{f}: sanding.amplitude_relative: give exactly one")


def _scene(tmp_path, text: str) -> Path:
    p = tmp_path / "scene.toml"
    p.write_text(text)
    return p


def _tiny() -> str:
    return (DATA / "tiny-vertical.toml").read_text()


def _with_class(text: str, mirror_index: int, cls: str) -> str:
    """The tiny scene with ``manufacturing = cls`` on its mirror ``mirror_index``."""
    parts = text.split("[[rig.mirrors]]\n")
    parts[mirror_index + 1] = f'manufacturing = "{cls}"\n' + parts[mirror_index + 1]
    return "[[rig.mirrors]]\n".join(parts)


def test_bad_class_name_names_the_scene_file_and_field(tmp_path):
    p = _scene(tmp_path, _with_class(_tiny(), 1, "comercial-moulded"))
    with pytest.raises(InputError) as e:
        realise(load_scene(p), scale=0.1)
    msg = str(e.value)
    assert msg.startswith(f"{p}: rig.mirrors[1].manufacturing: ")
    for c in manufacturing_classes():  # the available classes are listed
        assert c in msg
    p = _scene(tmp_path, re.sub(r'\nspec = "[^"]*"', '\nspec = "nope"', _tiny(), count=1))
    with pytest.raises(InputError, match=r"deformation\.spec: no manufacturing class .*commercial-moulded"):
        realise(load_scene(p), scale=0.1)


def test_each_mirror_is_made_by_its_own_class(tmp_path):
    sc = load_scene(_scene(tmp_path, _with_class(_tiny(), 0, "commercial-moulded")))
    rr = realise(sc, scale=0.1)
    up, lo = rr.mirrors["upper"], rr.mirrors["lower"]
    assert up.manufacturing == "commercial-moulded" and up.deformation.spec.sanding is None
    # the scene's default spec (objet-sanded-smooth: the defaults' print and sanding with a smooth coat)
    assert lo.manufacturing is None
    assert dataclasses.replace(lo.deformation.spec, coat=CoatSpec(), provenance={}) == DeformationSpec(seed=2)
    # the same design and seed through another class is another surface; the fallback one is the old default's
    R, P = _grid(up.design, 33, 64)
    assert np.abs(up.surface.sag(R, P) - lo.surface.sag(R, P)).max() > 0.05
    ref = Deformation(lo.design, DeformationSpec(seed=2)).ground_truth()
    np.testing.assert_array_equal(lo.surface.values, ref.values)


def test_ozawa_rig_uses_the_commercial_class_and_its_assembly_tolerances():
    sc = load_scene("ozawa2023-vertical")
    rr = realise(sc)
    com = _spec("commercial-moulded", sc.deformation.seed)
    for i, m in enumerate(rr.mirrors.values()):
        assert sc.rig.mirrors[i].manufacturing == "commercial-moulded" and m.manufacturing == "commercial-moulded"
        assert m.deformation.spec == com
        _, rms = _area_rms(m.deformation)
        assert rms == pytest.approx(0.002, rel=1e-3)
    tol = rr.assembly.tolerance
    assert tol == AssemblyTolerance(mirror_tilt=0.001, mirror_clocking=0.005, mirror_decentre=0.05, mirror_axial=0.05,
                                    camera_offset=0.1, camera_rotation=0.001)
    assert tol != AssemblyTolerance()
    assert "assembly.tolerance" in sc.provenance and "rig.mirrors.manufacturing" in sc.provenance
    # the drawn errors follow the scene's tolerances: the mirror tilts are a third of the hand-assembly default's draws
    from mirrorlab.deform import AssemblyErrors

    a = rr.assembly.parts["mirror:upper"]
    b = AssemblyErrors.sample(AssemblyTolerance(), sc.assembly.seed, mirrors=["upper"]).parts["mirror:upper"]
    assert a.rotvec[0] == pytest.approx(b.rotvec[0] / 3.0, rel=1e-12)
    # the Jud rig keeps objet-sanded and the hand-assembly tolerances
    jud = realise(load_scene("jud2014-compact"))
    for m in jud.mirrors.values():
        assert m.manufacturing is None and m.deformation.spec == _spec("objet-sanded", 1)
    assert jud.assembly.tolerance == AssemblyTolerance()


# Reference values computed with the code before the manufacturing classes (commit 6d6e574, unchanged
# manufacturing.py and cad/deformations/) by this very sampling: deviation on a 9 x 7 grid (radii from inner to
# outer, angles 0.1 + k 2 pi / 7), rounded to 1e-9 mm (so the last-bit differences between CPUs' vector paths,
# README "Determinism", cannot change the hash), int64 bytes, SHA-256; and one value (row 4, column 3).
# objet-sanded.toml was DeformationSpec() written out then; its sanding has since been fitted to Jud et al.
# Table 1 on purpose, so those rows check DeformationSpec() (cls None), which keeps the old values.
REFERENCE = [
    ("jud2014-bottom", None, 1, "c81a8aefa8d4f98d", -0.15324835761909997),
    ("jud2014-top", None, 5, "23ea948aec602c7f", -0.2877356879053447),
    ("jud2014-bottom", "fdm-lightly-sanded", 2, "4257ef97faf278c3", -0.2200069434786329),
    ("vstone-vs-c450mr", None, 1, "1bdae408bc461f96", -0.256135473021976),
    # the smooth-coat copy of the pre-fit values: the coat's roughness does not enter the surface
    ("jud2014-bottom", "objet-sanded-smooth", 1, "c81a8aefa8d4f98d", -0.15324835761909997),
    # objet-sanded after its Table 1 fit (values from the merge of that fit, f055c99): guards the default class
    ("jud2014-bottom", "objet-sanded", 1, "2a418e1fcaa5af29", -0.19535808832088006),
    ("jud2014-top", "objet-sanded", 5, "b1c41dde5f88e9af", -0.243786213314642),
]


@pytest.mark.parametrize("design,cls,seed,digest,value", REFERENCE)
def test_existing_specs_give_the_surfaces_they_gave_before(design, cls, seed, digest, value):
    d = load_design(design)
    df = Deformation(d, DeformationSpec(seed=seed) if cls is None else _spec(cls, seed))
    p = d.profile
    R, P = np.meshgrid(np.linspace(p.inner_radius, p.outer_radius, 9), np.linspace(0.0, 2 * np.pi, 7, endpoint=False) + 0.1,
                       indexing="ij")
    dev = df.deviation(R, P)
    assert dev[4, 3] == pytest.approx(value, rel=1e-12, abs=0)  # last-bit differences only (~1e-16 relative)
    assert hashlib.sha256(np.round(dev * 1e9).astype(np.int64).tobytes()).hexdigest()[:16] == digest


def test_dataset_config_hash_of_the_jud_rig_is_unchanged(tmp_path):
    """The Jud scene's render config, with the settings of `mirrorlab report render` (scale 1, spp 1, seed 0),
    hashes to the value stored in that dataset's manifest before the manufacturing classes existed
    (runs/render-report/jud2014-compact/manifest.json: config_hash e883bbfefeb7e44e), so the dataset resumes.
    The class file now carries a [provenance] table; _config drops it (it does not change the images)."""
    from mirrorlab.render.dataset import _config, _config_hash

    import dataclasses

    sc = load_scene("jud2014-compact").with_reference_placement()   # Jud's protocol, the default then
    # that dataset predates the thin lens and the named placements, which change the render on purpose:
    # the scene as it was then (pinholes, the same placement as the file's own)
    cams = tuple(dataclasses.replace(c, f_number=None, focus_distance_mm=None) for c in sc.rig.cameras)
    sc = dataclasses.replace(sc, rig=dataclasses.replace(sc.rig, cameras=cams),
                             world=dataclasses.replace(sc.world, placements={}, placement_name="", reference_placement=""))
    # and objet-sanded as it was then (DeformationSpec() written out), before its sanding was fitted to
    # Jud et al. Table 1 on purpose; objet-sanded-smooth keeps those values with a smooth coat
    from mirrorlab.deform.manufacturing import manufacturing_class_path

    old = manufacturing_class_path("objet-sanded-smooth").read_text()
    assert "roughness = 0.0\n" in old
    old = old.replace("roughness = 0.0\n", "roughness = 0.005\n")
    (tmp_path / "objet-sanded-before-fit.toml").write_text(old)
    sc = dataclasses.replace(sc, deformation=dataclasses.replace(sc.deformation, spec=str(tmp_path / "objet-sanded-before-fit.toml")))
    rr = realise(sc)
    assert "provenance" in rr.to_dict()["mirrors"]["top"]["deformation"]
    cfg = _config(sc, rr, 1.0, 1, 0, None, True, True)
    # rough chrome (the coat's roughness, rendered since) changes the images on purpose and is marked
    assert cfg.pop("mirror_bsdf")["top"]["type"] == "roughconductor"
    assert _config_hash(cfg) == "e883bbfefeb7e44e"


@pytest.mark.parametrize("which", ["one mirror names its class", "ozawa: both do"])
def test_dataset_inputs_with_per_mirror_classes_redo_the_same_rig(tmp_path, which):
    """A dataset's scene.json is self-contained: a mirror's own class is copied beside it (and the scene's
    default spec as deformation.toml even when no mirror uses it), and a redo from it realises the same
    surfaces and the same config hash."""
    from mirrorlab.dataset.writer import DatasetWriter
    from mirrorlab.render.dataset import RenderRequest, _config, _config_hash, _manifest

    sc = (load_scene(_scene(tmp_path, _with_class(_tiny(), 0, "commercial-moulded"))) if which.startswith("one")
          else load_scene("ozawa2023-vertical"))
    out = tmp_path / "ds"
    req = RenderRequest.resolve(sc, out, pairs=1, scale=0.1)
    rr = realise(sc, scale=0.1)
    h = _config_hash(_config(sc, rr, req.scale, req.spp, req.seed, None, True, True))
    DatasetWriter(out, _manifest(req, rr, h, {})).write_inputs(sc, rr)
    assert (out / "deformations" / "commercial-moulded.toml").is_file() and (out / "deformation.toml").is_file()
    sc2 = load_scene(out / "scene.json")
    rr2 = realise(sc2, scale=0.1)
    for n in rr.mirrors:
        np.testing.assert_array_equal(rr2.mirrors[n].surface.values, rr.mirrors[n].surface.values)
    assert _config_hash(_config(sc2, rr2, req.scale, req.spp, req.seed, None, True, True)) == h
