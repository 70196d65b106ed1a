"""The content-addressed cache (mirrorlab/cache.py) and the values kept in it: each one read back is, bit for bit,
the value made afresh; a changed input or a changed line of the code that makes it misses; a damaged file is
made again; a second process reads what the first one stored."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys

import numpy as np
import pytest

from mirrorlab import cache
from mirrorlab.scene import load_scene


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv("MIRRORLAB_CACHE_DIR", str(d))
    return d


def _files(root, kind: str) -> list:
    d = root / "values" / kind
    return sorted(p for p in d.iterdir() if not p.name.startswith(".")) if d.is_dir() else []


def _damage(path) -> None:
    raw = bytearray(path.read_bytes())
    raw[-1] ^= 0xFF
    path.write_bytes(bytes(raw))


def _top(sc):
    """The compact rig's top mirror: its design and deformation (the scene's class and seed)."""
    from mirrorlab.deform.manufacturing import Deformation, load_deformation_spec
    from mirrorlab.design.presets import load_design

    design = load_design(sc.design_ref("top"))
    return Deformation(design, load_deformation_spec(str(sc.deformation_spec_path("top")), sc.deformation.seed))


def test_a_value_is_read_back_exactly_and_missed_on_other_inputs_code_or_damaged_bytes(cache_dir):
    calls = []

    def make():
        calls.append(1)
        return np.array([[0.1, np.nan], [-0.0, 5e-324]])

    code = cache.code_identity("mirrorlab.deform.manufacturing")
    a = cache.cached("test-kind", {"x": 1.5, "a": np.arange(3)}, make, code=code, codec=cache.ARRAY)
    b = cache.cached("test-kind", {"a": np.arange(3), "x": 1.5}, make, code=code, codec=cache.ARRAY)   # same inputs
    assert len(calls) == 1 and a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    cache.cached("test-kind", {"x": 1.5000000000000002, "a": np.arange(3)}, make, code=code, codec=cache.ARRAY)
    cache.cached("test-kind", {"x": 1.5, "a": np.arange(3.0)}, make, code=code, codec=cache.ARRAY)      # float array
    cache.cached("test-kind", {"x": 1.5, "a": np.arange(3)}, make, code="0" * 64, codec=cache.ARRAY)
    assert len(calls) == 4 and len(_files(cache_dir, "test-kind")) == 4
    f = cache.cache_key("test-kind", {"x": 1.5, "a": np.arange(3)}, code)
    _damage(cache_dir / "values" / "test-kind" / f)
    c = cache.cached("test-kind", {"x": 1.5, "a": np.arange(3)}, make, code=code, codec=cache.ARRAY)
    assert len(calls) == 5 and c.tobytes() == a.tobytes()          # made again, and stored again
    assert cache.read_value("test-kind", f) is not None
    assert cache.clear("test-kind") == 4 and not _files(cache_dir, "test-kind")


def test_the_cache_is_trimmed_to_its_size_least_recently_used_first(cache_dir, monkeypatch):
    monkeypatch.setenv("MIRRORLAB_CACHE_MAX_MB", "0.25")
    code = "0" * 64
    for k in range(4):
        cache.cached("test-trim", k, lambda: np.zeros(10_000), code=code, codec=cache.ARRAY)    # 80 kB each
        os.utime(cache_dir / "values" / "test-trim" / cache.cache_key("test-trim", k, code), (k, k))
    cache.cached("test-trim", 0, lambda: np.zeros(10_000), code=code, codec=cache.ARRAY)    # the oldest, made again
    left = {p.name for p in _files(cache_dir, "test-trim")}
    assert left == {cache.cache_key("test-trim", k, code) for k in (0, 2, 3)}


def test_the_code_identity_follows_every_module_a_value_depends_on(tmp_path, monkeypatch):
    """A changed line in a module the maker imports only indirectly (the surfaces' base class, through the height
    field) changes the identity; a change elsewhere (the command line) does not."""
    base = cache.code_identity("mirrorlab.deform.manufacturing")
    real = cache._module_file
    for name, changes in (("mirrorlab.surfaces.base", True), ("mirrorlab.cli", False)):
        copy = tmp_path / f"{name}.py"
        copy.write_text(real(name).read_text() + "\n# one more line\n")
        with monkeypatch.context() as m:
            m.setattr(cache, "_module_file", lambda n, name=name, copy=copy: copy if n == name else real(n))
            cache.code_identity.cache_clear()
            try:
                assert (cache.code_identity("mirrorlab.deform.manufacturing") != base) is changes
            finally:
                cache.code_identity.cache_clear()
    assert cache.code_identity("mirrorlab.deform.manufacturing") == base
    assert cache.code_identity("mirrorlab.deform.manufacturing", libraries=("numpy", "scipy")) != base


def test_a_ground_truth_read_back_is_the_one_sampled_and_another_seed_or_grid_misses(cache_dir, monkeypatch):
    from mirrorlab.deform.manufacturing import Deformation
    from mirrorlab.surfaces.design import DesignSurface
    from mirrorlab.surfaces.heightfield import HeightField

    d = _top(load_scene("jud2014-compact"))
    fresh = HeightField.sample(d.deviation, d.r_in, d.r_out, 48, 128, base=DesignSurface.of(d.design))
    a = d.ground_truth(48, 128)                                     # sampled, stored
    assert len(_files(cache_dir, "ground-truth")) == 1
    with monkeypatch.context() as m:
        m.setattr(Deformation, "deviation", lambda self, r, phi: pytest.fail("sampled again"))
        b = Deformation(d.design, d.spec).ground_truth(48, 128)     # read back (a new object: its own draws unused)
    r, phi = np.meshgrid(np.linspace(d.r_in, d.r_out, 33), np.linspace(0.0, 6.3, 65), indexing="ij")
    for hf in (a, b):
        assert hf.values.dtype == fresh.values.dtype and hf.values.tobytes() == fresh.values.tobytes()
        assert (hf.r_min, hf.r_max, hf.base.to_dict()) == (fresh.r_min, fresh.r_max, fresh.base.to_dict())
        assert np.array_equal(hf.sag(r, phi), fresh.sag(r, phi))
    other = Deformation(d.design, dataclasses.replace(d.spec, seed=d.spec.seed + 1)).ground_truth(48, 128)
    assert not np.array_equal(other.values, a.values)
    assert d.ground_truth(48, 64).shape == (48, 64) and len(_files(cache_dir, "ground-truth")) == 3


def test_a_second_process_reads_the_ground_truth_the_first_stored(cache_dir, monkeypatch):
    from mirrorlab.deform.manufacturing import Deformation
    from mirrorlab.surfaces.heightfield import HeightField

    code = ("import sys; sys.path.insert(0, sys.argv[1]); from test_cache import _top; "
            "from mirrorlab.scene import load_scene; _top(load_scene('jud2014-compact')).ground_truth(40, 96)")
    here = os.path.dirname(__file__)
    out = subprocess.run([sys.executable, "-c", code, here], env=dict(os.environ), capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    d = _top(load_scene("jud2014-compact"))
    with monkeypatch.context() as m:
        m.setattr(Deformation, "deviation", lambda self, r, phi: pytest.fail("sampled again"))
        got = d.ground_truth(40, 96)
    assert got.values.tobytes() == HeightField.sample(d.deviation, d.r_in, d.r_out, 40, 96).values.tobytes()


def test_a_texture_copied_from_the_cache_is_the_one_generated_and_a_damaged_one_is_made_again(cache_dir, tmp_path,
                                                                                             monkeypatch):
    from mirrorlab.render import assets

    args = ((40, 60), 3.0, 123, 0.1, 0.9)
    assets.write_texture(tmp_path / "fresh.png", assets.noise_texture(*args))
    fresh = (tmp_path / "fresh.png").read_bytes()
    assets._texture_file(tmp_path / "a.png", *args)                 # made, stored
    with monkeypatch.context() as m:
        m.setattr(assets, "noise_texture", lambda *a: pytest.fail("made again"))
        assets._texture_file(tmp_path / "b.png", *args)             # copied from the cache
    assert (tmp_path / "a.png").read_bytes() == fresh and (tmp_path / "b.png").read_bytes() == fresh
    (stored,) = _files(cache_dir, "texture")
    _damage(stored)
    assets._texture_file(tmp_path / "c.png", *args)                 # the damaged value is not copied: made again
    assert (tmp_path / "c.png").read_bytes() == fresh
    assets._texture_file(tmp_path / "d.png", (40, 60), 3.0, 124, 0.1, 0.9)
    assert (tmp_path / "d.png").read_bytes() != fresh and len(_files(cache_dir, "texture")) == 2


def test_a_mirror_mesh_copied_from_the_cache_is_the_one_written_and_another_surface_misses(cache_dir, tmp_path,
                                                                                          monkeypatch):
    from mirrorlab.deform.manufacturing import Deformation
    from mirrorlab.render import assets

    d = _top(load_scene("jud2014-compact"))
    hf = d.ground_truth(48, 128)
    r0, r1, grid = d.design.profile.inner_radius, d.design.profile.outer_radius, (16, 64)
    assets.mirror_mesh_file(tmp_path / "fresh.ply", hf, r0, r1, grid)
    fresh = (tmp_path / "fresh.ply").read_bytes()
    assets._mirror_mesh(tmp_path / "a.ply", hf, r0, r1, grid)
    with monkeypatch.context() as m:
        m.setattr(assets, "mirror_mesh_file", lambda *a: pytest.fail("made again"))
        assets._mirror_mesh(tmp_path / "b.ply", d.ground_truth(48, 128), r0, r1, grid)   # an equal surface: copied
    assert (tmp_path / "a.ply").read_bytes() == (tmp_path / "b.ply").read_bytes() == fresh
    other = Deformation(d.design, dataclasses.replace(d.spec, seed=d.spec.seed + 1)).ground_truth(48, 128)
    assets._mirror_mesh(tmp_path / "c.ply", other, r0, r1, grid)
    assert (tmp_path / "c.ply").read_bytes() != fresh and len(_files(cache_dir, "mirror-mesh")) == 2


def test_a_focus_choice_read_back_is_the_one_searched(cache_dir, tmp_path, monkeypatch):
    from mirrorlab.geometry import lens
    from mirrorlab.scene.realise import focus_choice, quick_focus_mm, realise

    sc = load_scene("jud2014-compact")
    a = focus_choice(sc, "top")                                     # searched, stored
    realise(sc, scale=0.25, deform=False)                           # the top camera's read back, the bottom's stored
    with monkeypatch.context() as m:
        m.setattr(lens, "default_focus", lambda *a, **k: pytest.fail("searched again"))
        b = focus_choice(sc, "top")
        lens_cached = realise(sc, scale=0.25, deform=False).cameras["top"].lens
    monkeypatch.setenv("MIRRORLAB_CACHE_DIR", str(tmp_path / "empty"))
    fresh = focus_choice(sc, "top")
    assert a == b == fresh and all(type(v) is float for v in (*b[:3], *b[3]))
    assert lens_cached == realise(sc, scale=0.25, deform=False).cameras["top"].lens
    monkeypatch.setenv("MIRRORLAB_CACHE_DIR", str(cache_dir))
    assert focus_choice(sc, "top", f_number=4.0) != a                # another aperture: searched
    quick_focus_mm(sc, realise(sc.with_pinhole_cameras(), deform=False, assembly=False), "top")   # another grid
    assert len(_files(cache_dir, "focus-choice")) == 4             # top, at f/4, on 60 points; the bottom camera


@pytest.mark.cad
def test_a_body_mesh_copied_from_the_cache_is_the_one_tessellated(cache_dir, tmp_path, monkeypatch):
    from mirrorlab.design.presets import load_design
    from mirrorlab.render import assets

    design = load_design("jud2014-bottom")
    assets.body_mesh_file(tmp_path / "fresh.ply", design, 0.05)
    assets._body_mesh(tmp_path / "a.ply", design, 0.05)
    with monkeypatch.context() as m:
        m.setattr(assets, "body_mesh_file", lambda *a: pytest.fail("tessellated again"))
        assets._body_mesh(tmp_path / "b.ply", design, 0.05)
    fresh = (tmp_path / "fresh.ply").read_bytes()
    assert (tmp_path / "a.ply").read_bytes() == (tmp_path / "b.ply").read_bytes() == fresh
    assets._body_mesh(tmp_path / "c.ply", design, 0.1)                # another tolerance: tessellated
    assert len(_files(cache_dir, "body-mesh")) == 2
