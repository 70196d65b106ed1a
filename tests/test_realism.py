"""Physically based realism: rough chrome, the lit world, Bayer colour sensors.

Renders are small (the tiny test rig at 1/10 to 1/4 resolution, a few seconds each on the llvm
variant); the statistical comparisons take their tolerances from the measured Monte Carlo variance.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from mirrorlab.errors import InputError
from mirrorlab.scene import load_scene
from mirrorlab.scene.realise import realise

DATA = Path(__file__).parent / "data"
TINY = DATA / "tiny-vertical.toml"


def _with_render(sc, **kw):
    return dataclasses.replace(sc, render=dataclasses.replace(sc.render, **kw))


def _fake_assets(rr):
    return {k: f"/nonexistent/{k}" for k in [f"mirror__{m}" for m in rr.mirrors] + [f"room__{w}" for w in
            ("floor", "ceiling", "wall_xmin", "wall_xmax", "wall_ymin", "wall_ymax")]}


# -- rough chrome ---------------------------------------------------------------------------------

def test_mirror_bsdf_follows_the_coat_roughness():
    """Deformed mirrors are GGX rough conductors with the coat's alpha; without deformation, or with
    roughness 0 (the tiny scene's objet-sanded-smooth spec), smooth conductors."""
    from mirrorlab.render.scene_dict import build_scene_dict, mirror_bsdf

    rough = realise(load_scene("jud2014-compact"))
    for n, m in rough.mirrors.items():
        b = mirror_bsdf(rough, n)
        assert b == {"type": "roughconductor", "material": "Cr", "distribution": "ggx",
                     "alpha": m.deformation.spec.coat.roughness} and b["alpha"] == 0.005
    for rr in (realise(load_scene("jud2014-compact"), deform=False), realise(load_scene(TINY))):
        for n in rr.mirrors:
            assert mirror_bsdf(rr, n) == {"type": "conductor", "material": "Cr"}
    d = build_scene_dict(rough, _fake_assets(rough), rough.scene.render, rough.scene.world.board, np.eye(4))
    assert {d[f"mirror__{n}"]["bsdf"]["type"] for n in rough.mirrors} == {"roughconductor"}


@pytest.fixture(scope="module")
def rough_windows(tmp_path_factory):
    """The tiny rig's board window (upper camera, full resolution) rendered self-lit with smooth
    (alpha 0) and rough (alpha 0.02) mirrors, 8 seeds each at 64 spp, and with Mitsuba's own
    ``path`` integrator at alpha 0.02 (same seeds and spp)."""
    from mirrorlab.io.ply import read_ply
    from mirrorlab.render.assets import prepare_assets
    from mirrorlab.render.dataset import _draw_board, _feature_window
    from mirrorlab.render.mitsuba_adapter import Renderer
    from mirrorlab.render.scene_dict import build_scene_dict
    from mirrorlab.render.truth import board_outline_px

    sc = load_scene(TINY)
    rr = realise(sc)
    assets = prepare_assets(tmp_path_factory.mktemp("rough"), rr, lambda m: None)
    bodies = {n: read_ply(Path(assets[f"mirror_body.{n}"])) for n in rr.mirrors}
    base = build_scene_dict(rr, assets, sc.render, sc.world.board, np.eye(4), bodies=bodies)
    out = {"rr": rr}
    for key, alpha, integ in (("smooth", 0.0, None), ("rough", 0.02, None), ("rough_path", 0.02, "path")):
        d = dict(base)
        for n in rr.mirrors:
            d[f"mirror__{n}"] = {**d[f"mirror__{n}"], "bsdf": {"type": "conductor", "material": "Cr"} if alpha == 0 else
                                 {"type": "roughconductor", "material": "Cr", "distribution": "ggx", "alpha": alpha}}
        if integ:
            d["integrator"] = {"type": "path", "max_depth": sc.render.max_depth, "hide_emitters": False}
        r = Renderer(d)
        if "T" not in out:
            out["T"], out["truths"], _, _ = _draw_board(rr, r, 0, sc.seed)
        r.set_board(out["T"])
        K = rr.cameras["upper"].intrinsics
        win = _feature_window(K, K, out["truths"]["upper"], board_outline_px(rr, "upper", sc.world.board, out["T"]), sc.world.board)
        out["win"] = win
        out[key] = np.stack([r.render("upper", spp=64, seed=100 + s, crop=win) for s in range(8)])
        out[f"renderer_{key}"] = r
    return out


def _z_agreement(a: np.ndarray, b: np.ndarray) -> tuple[float, float, int]:
    """Two stacks of independent renders ``(M, ...)`` of the same expectation: per-pixel
    ``z = (mean_a - mean_b) / sqrt(var_a / M + var_b / M)`` over the pixels with any variance;
    returns (mean z, fraction |z| > 4, pixels)."""
    ma, mb = a.mean(0), b.mean(0)
    va, vb = a.var(0, ddof=1) / len(a), b.var(0, ddof=1) / len(b)
    s = np.sqrt(va + vb)
    use = s > 1e-7
    z = (ma - mb)[use] / s[use]
    return float(z.mean()), float(np.mean(np.abs(z) > 4.0)), int(use.sum())


def test_self_lit_integrator_follows_glossy_mirrors_like_mitsubas_path(rough_windows):
    """Self-lit, Mitsuba's ``path`` integrator has the same expectation as ``mirrorlab_selflit``
    (every surface an emitter with a black BSDF; ``path`` also samples the emitters through the
    rough mirror, with MIS).  The integrator that stopped at non-delta lobes rendered rough mirrors
    black.  Per pixel z of the two 8-seed means: for independent renders the mean z has a standard
    error of about sqrt(1.4 / N) (z of 7 + 7 degrees of freedom has variance about 1.4), bound
    5 / sqrt(N); |z| > 4 has probability about 0.3 % for those t-like z, bound 2 %."""
    a, b = rough_windows["rough"], rough_windows["rough_path"]
    assert a.mean() > 0.5 * rough_windows["smooth"].mean()           # the rough mirror reflects
    mz, tail, n = _z_agreement(a, b)
    assert n > 1000
    assert abs(mz) < 5.0 / np.sqrt(n) and tail < 0.02, (mz, tail, n)


def test_rough_chrome_blurs_the_board_edges_but_not_the_ground_truth(rough_windows):
    """The 10-90 % rise of the square edges grows with roughness (alpha 0.02: measured 3.8 px against
    1.5 px smooth on the tiny rig's 4x3 board, and more than 1 px wider on its 5x4 board; bound:
    at least 1 px wider); the corner truth is geometric, the same whatever the mirrors' BSDF."""
    from mirrorlab.render.edges import edge_profiles, rise_10_90
    from mirrorlab.render.truth import corner_truth

    rr, T, win = rough_windows["rr"], rough_windows["T"], rough_windows["win"]
    K = rr.cameras["upper"].intrinsics
    x0, y0, w, h = win
    widths = {}
    for key in ("smooth", "rough"):
        grey = np.zeros((K.height, K.width), np.float32)
        grey[y0:y0 + h, x0:x0 + w] = rough_windows[key].mean(0).mean(-1)
        prof = edge_profiles(rr, "upper", rr.scene.world.board, T, grey, rough_windows["truths"]["upper"]["visible"])
        assert len(prof) >= 10
        widths[key] = float(np.nanmedian([rise_10_90(x, v) for x, v in prof]))
    assert widths["rough"] > widths["smooth"] + 1.0, widths
    assert widths["smooth"] < 2.5, widths  # box-filtered sharp edge: about 1.4 px
    # the truth is geometric: recomputed on the smooth and on the rough renderer, the same
    spec = rr.scene.world.board
    a = corner_truth(rr, rough_windows["renderer_smooth"], "upper", spec, T)
    b = corner_truth(rr, rough_windows["renderer_rough"], "upper", spec, T)
    assert np.array_equal(a["px"], b["px"], equal_nan=True) and a["visible"].sum() >= 10
    assert np.array_equal(a["px"], rough_windows["truths"]["upper"]["px"], equal_nan=True)


# -- the lit world ----------------------------------------------------------------------------------

def test_lit_scene_dict_turns_radiances_into_albedos():
    """Lit: the same textures and shades as diffuse albedos, no emitters except the LEDs and the
    lamps (defaults: four ceiling panels), Mitsuba's path integrator at lit_max_depth."""
    from mirrorlab.render.scene_dict import build_scene_dict

    sc = load_scene(TINY)
    rr = realise(sc, deform=False)
    self_lit = build_scene_dict(rr, _fake_assets(rr), sc.render, sc.world.board, np.eye(4))
    lit_settings = dataclasses.replace(sc.render, lighting="lit", lit_max_depth=7)
    lit = build_scene_dict(rr, _fake_assets(rr), lit_settings, sc.world.board, np.eye(4))
    assert lit["integrator"] == {"type": "path", "max_depth": 7, "hide_emitters": False}
    assert self_lit["integrator"]["type"] == "mirrorlab_selflit"
    for k, v in self_lit.items():
        if isinstance(v, dict) and k.split("__")[0] in ("room", "board", "target"):
            assert "emitter" not in lit[k] and lit[k]["bsdf"] == {"type": "diffuse", "reflectance": v["emitter"]["radiance"]}
    assert "emitter" not in lit["static__solids"]
    assert np.array_equal(lit["static__solids"]["colors"][:len(lit["static__solids"]["colors"])],
                          self_lit["static__solids"]["colors"][:len(lit["static__solids"]["colors"])])
    led = lit["static__led__red"]
    assert led["emitter"]["radiance"] == {"type": "rgb", "value": [sc.world.leds[0].intensity * c for c in sc.world.leds[0].colour]}
    lamps = [k for k in lit if k.startswith("light__")]
    assert len(lamps) == 4 and not any(k.startswith("light__") for k in self_lit)
    for k in lamps:
        T = np.array(lit[k]["to_world"]["transform"])
        assert T[2, 2] == pytest.approx(-1.0) and T[2, 3] == pytest.approx(sc.world.room.hi[2] - 20.0)  # facing down


def test_lit_fields_leave_the_self_lit_configuration_unchanged(tmp_path):
    """A self-lit scene's configuration (and so its dataset hash) does not see the lit world's fields,
    at their defaults or not; ``lighting = "lit"`` changes it, and so does a lamp then.  The hash of
    the compact rig without deformation is the one it had before these fields existed."""
    from mirrorlab.render.dataset import RenderRequest, _config, _config_hash

    def h(sc, deform=False):
        rr = realise(sc, deform=deform)
        return _config_hash(_config(sc, rr, 1.0, 1, 0, None, deform, True))

    sc = load_scene("jud2014-compact")
    assert h(sc) == "5d8efdff26c3c0af"     # measured before the lit world existed (commit 6d6e574)
    from mirrorlab.scene.world import AreaLight

    lamp = AreaLight("one", (0.0, 0.0, 2500.0))
    other = _with_render(sc, lit_spp=4, lit_max_depth=9)
    other = dataclasses.replace(other, world=dataclasses.replace(other.world, lights=(lamp,)))
    assert h(other) == h(sc)
    lit = _with_render(sc, lighting="lit")
    assert h(lit) != h(sc)
    assert h(dataclasses.replace(lit, world=dataclasses.replace(lit.world, lights=(lamp,)))) != h(lit)
    # the request takes the lit spp
    req = RenderRequest.resolve(lit, tmp_path)
    assert (req.spp, req.feature_spp) == (lit.render.lit_spp, lit.render.lit_feature_spp)


def test_lit_scene_fields_are_checked(tmp_path):
    """Bad lit-world fields end with an InputError naming the file and the dotted field."""
    text = TINY.read_text()
    lamp = '[[world.lights]]\nname = "l"\nposition_mm = [0.0, 0.0, 2500.0]\nsize_mm = [0.0, 10.0]\n\n[[world.leds]]'
    for old, new, field in (("[render]\nspp = 4", '[render]\nlighting = "sunny"\nspp = 4', "render.lighting"),
                            ("[render]\nspp = 4", "[render]\nlit_max_depth = 2\nspp = 4", "render.lit_max_depth"),
                            ("[[world.leds]]", lamp, "world.lights[0].size_mm")):
        assert old in text
        p = tmp_path / "bad.toml"
        p.write_text(text.replace(old, new))
        with pytest.raises(InputError) as e:
            load_scene(p)
        assert e.value.source == str(p) and e.value.field == field, (e.value.field, e.value.message)
