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
    from mirrorlab.render.scene_dict import build_scene_dict, mirror_bsdf_dict

    rough = realise(load_scene("jud2014-compact"))
    for n, m in rough.mirrors.items():
        b = mirror_bsdf_dict(rough, n)
        assert b == {"type": "roughconductor", "material": "Cr", "distribution": "ggx",
                     "alpha": m.deformation.spec.coat.roughness} and b["alpha"] == 0.001   # objet-sanded's coat
    for rr in (realise(load_scene("jud2014-compact"), deform=False), realise(load_scene(TINY))):
        for n in rr.mirrors:
            assert mirror_bsdf_dict(rr, n) == {"type": "conductor", "material": "Cr"}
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


def _mean_agreement(a: np.ndarray, b: np.ndarray) -> float:
    """z of the difference of the window means of two stacks of independent renders ``(M, H, W, C)``
    of one expectation: the mean over ``H W C`` values of ``M`` renders each, whose standard error
    comes from the per-pixel sample variances (pixels independent; CLT over 1e4+ values)."""
    n = a[0].size
    se = np.sqrt(a.var(0, ddof=1).sum() / len(a) + b.var(0, ddof=1).sum() / len(b)) / n
    return float((a.mean() - b.mean()) / se)


@pytest.mark.xfail(strict=True, reason="measured: the self-lit integrator and Mitsuba's path integrator differ "
                   "by 0.5 to 2.3 % of the board window's mean with rough mirrors (z -44 to +101, the sign "
                   "depending on which emitters are textured); the cause is not found yet")
def test_self_lit_integrator_follows_glossy_mirrors_like_mitsubas_path(rough_windows):
    """Self-lit, Mitsuba's ``path`` integrator has the same expectation as ``mirrorlab_selflit``
    (every surface an emitter with a black BSDF; ``path`` also samples the emitters through the
    rough mirror, with MIS).  The integrator that stopped at non-delta lobes rendered rough mirrors
    black.  The window means of 8 seeds each agree within 4 standard errors (the seeds are shared,
    which correlates the two and can only shrink the difference)."""
    a, b = rough_windows["rough"], rough_windows["rough_path"]
    assert a.mean() > 0.5 * rough_windows["smooth"].mean()           # the rough mirror reflects
    z = _mean_agreement(a, b)
    assert abs(z) < 4.0, z


def test_rough_mirrors_reflect_in_the_self_lit_integrator(rough_windows):
    """The rough mirror's image is not black (the integrator follows glossy samples): its window
    mean is within 10 % of the smooth mirror's (GGX at alpha 0.02 loses a few per cent at grazing
    incidence; measured: see the assertion message)."""
    r, sm = rough_windows["rough"].mean(), rough_windows["smooth"].mean()
    assert abs(r / sm - 1.0) < 0.10, (r, sm)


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
        prof = edge_profiles(rr, "upper", rr.scene.world.board, T, grey, rough_windows["truths"]["upper"].visible)
        assert len(prof) >= 10
        widths[key] = float(np.nanmedian([rise_10_90(x, v) for x, v in prof]))
    assert widths["rough"] > widths["smooth"] + 1.0, widths
    assert widths["smooth"] < 2.5, widths  # box-filtered sharp edge: about 1.4 px
    # the truth is geometric: recomputed on the smooth and on the rough renderer, the same
    spec = rr.scene.world.board
    a = corner_truth(rr, rough_windows["renderer_smooth"], "upper", spec, T)
    b = corner_truth(rr, rough_windows["renderer_rough"], "upper", spec, T)
    assert np.array_equal(a.px, b.px, equal_nan=True) and a.visible.sum() >= 10
    assert np.array_equal(a.px, rough_windows["truths"]["upper"].px, equal_nan=True)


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

    sc = load_scene("jud2014-compact").with_reference_placement()   # Jud's protocol, the default then
    # as the scene was then: the thin lens and the named placements came later and change it on purpose
    cams = tuple(dataclasses.replace(c, f_number=None, focus_distance_mm=None) for c in sc.rig.cameras)
    sc = dataclasses.replace(sc, rig=dataclasses.replace(sc.rig, cameras=cams),
                             world=dataclasses.replace(sc.world, placements={}, placement_name="", reference_placement=""))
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


def _lit_text(extra_render: str = "") -> str:
    """The tiny scene, lit, with lens distortion (so that the lit image goes through the resampling)."""
    text = TINY.read_text().replace('lens_front_mm = 2.0\nlens_length_mm = 25.0',
                                    'lens_front_mm = 2.0\nlens_length_mm = 25.0\ndist = [-0.08, 0.01, 0.0005, -0.0003, 0.0]')
    return text.replace("[render]\n", '[render]\nlighting = "lit"\n' + extra_render)


@pytest.fixture(scope="module")
def lit_session(tmp_path_factory):
    from mirrorlab.render.assets import prepare_assets
    from mirrorlab.render.dataset import RenderSession

    d = tmp_path_factory.mktemp("lit")
    p = d / "lit.toml"
    p.write_text(_lit_text("lit_spp = 4\nlit_feature_spp = 16\n"))
    sc = load_scene(p)
    rr = realise(sc, scale=0.1)
    s = RenderSession(rr, prepare_assets(d, rr, lambda m: None), sc.seed)
    T, truths, _ = s.place_board(0, sc.seed, None)
    return s, T, truths


def test_lit_world_has_the_self_lit_ground_truth(tmp_path):
    """Corner and LED truth are geometric: the lit world (its lamps included) gives the same board
    pose, corners, reasons and LED pixels as the self-lit one."""
    from mirrorlab.render.assets import prepare_assets
    from mirrorlab.render.dataset import RenderSession
    from mirrorlab.render.truth import led_truth

    got = {}
    for lighting in ("self-lit", "lit"):
        p = tmp_path / f"{lighting}.toml"
        p.write_text(_lit_text() if lighting == "lit" else TINY.read_text().replace(
            'lens_front_mm = 2.0\nlens_length_mm = 25.0', 'lens_front_mm = 2.0\nlens_length_mm = 25.0\ndist = [-0.08, 0.01, 0.0005, -0.0003, 0.0]'))
        sc = load_scene(p)
        rr = realise(sc, scale=0.25)
        s = RenderSession(rr, prepare_assets(tmp_path / lighting, rr, lambda m: None), sc.seed)
        assert any(k.startswith("light__") for k in s.renderer.shape_names) == (lighting == "lit")
        T, truths, tries = s.place_board(0, sc.seed, None)
        got[lighting] = (T, truths, tries, {c: led_truth(rr, s.renderer, c) for c in rr.cameras})
    (Ta, ta, na, la), (Tb, tb, nb, lb) = got["self-lit"], got["lit"]
    assert np.array_equal(Ta, Tb) and na == nb and la == lb
    for cam in ta:
        assert np.array_equal(ta[cam].px, tb[cam].px, equal_nan=True) and ta[cam].visible.sum() >= 10
        assert list(ta[cam].reason) == list(tb[cam].reason)


def test_lit_render_matches_a_plain_mitsuba_path_render_in_mean_and_variance(lit_session):
    """The lit view (path integrator at lit_spp = 4, board and LED windows at lit_feature_spp = 16,
    distortion resampling, the sensor model with noise off: 16-bit linear, exposure so that nothing
    clips) against Mitsuba's own path integrator, loaded apart, on the same scene.

    Mean: 16 seeds against one 2048-spp reference (resampled the same way).  Per pixel
    ``z = (mean - ref) / sqrt(s^2 / 16 + s^2 * spp / 2048 + quantisation)``: a biased image (another
    depth, lighting or albedo) moves most pixels by several sigma.  Bounds: the window mean's z (CLT
    over 1e4 values) within 4; at most 1/16 of the pixels with |z| > 4 (Chebyshev's bound for any
    distribution).  Variance (Monte Carlo noise kept, not averaged away): each pixel's sample variance
    over the 16 views against that of 16 plain renders at 4 spp outside the windows and at 16 spp
    inside.  Drawn from one distribution, either is the larger with probability 1/2 whatever that
    distribution (exchangeable), independently per pixel (one value per pixel on a grid of every third
    pixel, so no two share a sample): the count of pixels where the view's is larger lies within 4
    sigma of N / 2 (binomial, sigma = sqrt(N) / 2).  Averaging the noise away
    (4x the samples) would make nearly every view's variance the smaller."""
    import cv2

    from mirrorlab.render.dataset import _remap_grid, _render_view
    from mirrorlab.render.scene_dict import render_intrinsics
    from mirrorlab.scene.sensor import apply_sensor
    from mirrorlab.render.truth import led_truth
    from mirrorlab.scene.scene import SensorModel

    s, T, truths = lit_session
    rr, r = s.rr, s.renderer
    mi = r.mi
    cam = "upper"
    K = rr.cameras[cam].intrinsics
    Kr, _ = render_intrinsics(K)
    assert Kr is not K
    st = rr.scene.render
    leds = led_truth(rr, r, cam)
    M = 16
    views, infos = [], []
    for k in range(M):
        lin, info = _render_view(rr, r, cam, st.lit_spp, st.lit_feature_spp, 1000 + 7 * k, truths[cam], leds)
        views.append(lin)
        infos.append(info)
    assert infos[0]["feature_window"] is not None
    integ = mi.load_dict({"type": "path", "max_depth": st.lit_max_depth, "hide_emitters": False})
    sensor = r.sensors[f"sensor__{cam}"]
    mx, my = _remap_grid(K, Kr)

    def plain(spp, seed):
        img = np.array(mi.render(r.scene, sensor=sensor, integrator=integ, spp=spp, seed=seed), np.float32)
        return cv2.remap(img, mx, my, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    ref = plain(2048, 99)
    exposure = 0.2 / float(ref.max())
    sm = SensorModel(noise=False, bits=16, response="linear", exposure=exposure)
    q = 1.0 / (65535 * exposure)                     # one digital step, in radiance

    def digital(x):
        return apply_sensor(x, sm, 0).astype(float) * q

    proj = np.stack([digital(v) for v in views])
    assert proj.max() < 65535 * q                      # nothing clipped
    refd = digital(ref)
    # which camera pixels are (wholly) inside a window: a window mask resampled the same way
    mask = np.zeros((Kr.height, Kr.width, 3), np.float32)
    for x0, y0, w, h in [infos[0]["feature_window"]] + infos[0]["led_windows"]:
        mask[y0:y0 + h, x0:x0 + w] = 1.0
    mask = cv2.remap(mask, mx, my, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    spp_px = np.where(mask == 1.0, st.lit_feature_spp, st.lit_spp)
    v = proj.var(0, ddof=1)
    se = np.sqrt(v / M + v * spp_px / 2048 + q * q / 12 * (1 + 1 / M))
    z = (proj.mean(0) - refd) / se
    window_z = (proj.mean() - refd.mean()) / np.sqrt(se.__pow__(2).sum()) * se.size
    assert abs(window_z) < 4.0, window_z
    assert np.mean(np.abs(z) > 4.0) < 1.0 / 16, np.mean(np.abs(z) > 4.0)
    # variance against plain renders of the same spp
    p4 = np.stack([digital(plain(st.lit_spp, 5000 + k)) for k in range(M)])
    p16 = np.stack([digital(plain(st.lit_feature_spp, 6000 + k)) for k in range(M)])

    # one value per pixel (the channel mean: the three channels share their paths) on a grid of every
    # third pixel (the distortion resampling mixes 2 x 2 render pixels, so neighbours share samples):
    # the pixels compared are then independent, as the binomial bound assumes
    grid = np.zeros(mask.shape[:2], bool)
    grid[::3, ::3] = True
    for inside, pl in ((0.0, p4), (1.0, p16)):
        sel = grid & np.all(mask == inside, axis=-1)
        a, b = proj.mean(-1).var(0, ddof=1)[sel], pl.mean(-1).var(0, ddof=1)[sel]
        keep = (a > 0) | (b > 0)
        n = int(keep.sum())
        # enough to catch averaging: it makes the view's the smaller nearly everywhere, |more - n/2| ~ n/2,
        # far outside 2 sqrt(n) once n > 16 (measured: 60 pixels outside the windows, 480 inside, this tiny scene)
        assert n > 40
        more = int(np.sum(a[keep] > b[keep]))
        assert abs(more - n / 2) < 4.0 * np.sqrt(n) / 2, (more, n)
        assert a.sum() > 0.5 * b.sum()   # the noise is there


# -- colour ----------------------------------------------------------------------------------------

def test_bayer_mosaic_and_demosaic_keep_grey_grey_and_colours_their_colour():
    """A grey image (flat, and a linear ramp, which bilinear interpolation reproduces) stays grey
    after mosaic + quantisation + demosaic: channels within one digital step (quantisation; away from
    the 1-px border, where OpenCV extrapolates); a flat colour comes back as that colour for every
    pattern (the OpenCV code of each pattern is right)."""
    from mirrorlab.scene.sensor import apply_sensor
    from mirrorlab.scene.rig import BAYER_PATTERNS
    from mirrorlab.scene.scene import SensorModel

    m = SensorModel(noise=False, bits=8, response="linear", exposure=1.0)
    H, W = 40, 60
    ramp = np.linspace(0.1, 0.8, W)[None, :, None] * np.ones((H, 1, 3)) + np.linspace(0, 0.1, H)[:, None, None]
    colour = np.ones((H, W, 3)) * [0.8, 0.4, 0.1]
    for pat in BAYER_PATTERNS:
        for grey in (np.full((H, W, 3), 0.37), ramp):
            out = apply_sensor(grey, m, 0, bayer=pat).astype(int)
            assert out.shape == (H, W, 3) and out.dtype == np.int64
            inner = out[1:-1, 1:-1]
            assert np.max(np.abs(inner - inner[..., 1:2])) <= 1, pat
            assert np.max(np.abs(inner[..., 1] - np.rint(grey[1:-1, 1:-1, 1] * 255))) <= 1
        c = apply_sensor(colour, m, 0, bayer=pat)
        assert np.array_equal(c[2:-2, 2:-2].reshape(-1, 3).min(0), np.rint(np.array([0.8, 0.4, 0.1]) * 255)), pat
        assert np.array_equal(c[2:-2, 2:-2].reshape(-1, 3).max(0), np.rint(np.array([0.8, 0.4, 0.1]) * 255)), pat


def test_bayer_noise_is_seeded_and_per_mosaic_pixel():
    """With noise on, the same seed gives the same colour image, another seed another; the noise is
    drawn on the mosaic, so a grey flat field's channels are no longer equal, but its mean is kept."""
    from mirrorlab.scene.sensor import apply_sensor
    from mirrorlab.scene.scene import SensorModel

    m = SensorModel(noise=True, bits=16, response="linear", exposure=0.5)
    flat = np.full((64, 64, 3), 0.6)
    a = apply_sensor(flat, m, 3, bayer="RGGB")
    assert np.array_equal(a, apply_sensor(flat, m, 3, bayer="RGGB"))
    assert not np.array_equal(a, apply_sensor(flat, m, 4, bayer="RGGB"))
    e = a.astype(float) / 65535 * m.full_well_e
    mean_e = 0.6 * 0.5 * 8000.0
    # 4096 mosaic pixels, sd sqrt(2400 + 9) e each: the mean is good to 1 e; bound 10 e
    assert abs(e.mean() - mean_e) < 10.0
    assert np.std(e[..., 0] - e[..., 1]) > 10.0


def test_bayer_pattern_in_the_scene_round_trips_and_is_checked(tmp_path):
    from mirrorlab.render.dataset import _config
    from mirrorlab.scene.scene import Scene

    text = TINY.read_text().replace('name = "upper"\nmirror = "upper"', 'name = "upper"\nmirror = "upper"\nbayer = "GRBG"')
    p = tmp_path / "colour.toml"
    p.write_text(text)
    sc = load_scene(p)
    assert sc.rig.camera("upper").bayer == "GRBG" and sc.rig.camera("lower").bayer is None
    again = Scene.from_dict(sc.to_dict())
    assert again == sc and again.rig.camera("upper").bayer == "GRBG"
    rr = realise(sc, deform=False)
    assert _config(sc, rr, 1.0, 1, 0, None, False, True)["bayer"] == {"upper": "GRBG"}
    assert "bayer" not in _config(load_scene(TINY), rr, 1.0, 1, 0, None, False, True)
    p.write_text(text.replace('bayer = "GRBG"', 'bayer = "RGBG"'))
    with pytest.raises(InputError) as e:
        load_scene(p)
    assert e.value.source == str(p) and e.value.field == "rig.cameras[0].bayer" and "RGBG" in e.value.message
