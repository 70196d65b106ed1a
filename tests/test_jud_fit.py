"""The synthetic Table 1 of mirrorlab.score.jud_fit: its rig is the rendered truth, its views are whole
boards, its targets say pass and fail where they should."""

from __future__ import annotations

import numpy as np
import pytest

from mirrorlab.score.jud_fit import JUD_TABLE1, _observations, as_built, sanding_spec, targets


def test_as_built_is_the_render_truth():
    """With the scene's own deformation spec and seed, the synthetic rig is realise()'s, bit for bit
    (surfaces and poses): the synthetic corners go through the rig a render would use."""
    from mirrorlab.scene import load_scene
    from mirrorlab.scene.realise import realise

    sc = load_scene("jud2014-compact")
    ref = realise(sc)
    rr = as_built("jud2014-compact", sanding_spec(None, sc.deformation.seed))
    for n, m in ref.mirrors.items():
        np.testing.assert_array_equal(rr.mirrors[n].surface.values, m.surface.values)
        np.testing.assert_array_equal(rr.mirrors[n].T_world_mirror, m.T_world_mirror)
    for n, c in ref.cameras.items():
        np.testing.assert_array_equal(rr.cameras[n].T_world_cam, c.T_world_cam)
    # and an override reaches the surfaces
    other = as_built("jud2014-compact", sanding_spec({"amplitude": 0.1}, sc.deformation.seed))
    assert not np.array_equal(other.mirrors["top"].surface.values, ref.mirrors["top"].surface.values)


def test_synthetic_views_are_whole_boards():
    """Like the detector, a synthetic view is kept only with every corner of the board, and every such
    view is kept."""
    from mirrorlab.calibrate.setup import state_from_rig
    from mirrorlab.calibrate.synthetic import board_grid, synthetic_observations
    from mirrorlab.frames import invert_T
    from mirrorlab.scene import load_scene
    from mirrorlab.scene.realise import realise

    sc = load_scene("jud2014-compact")
    rr = realise(sc, deform=False)
    truth = state_from_rig(rr, nominal=False)
    spec = sc.world.board
    board = board_grid(spec.cols, spec.rows, spec.square_mm)
    T0 = sc.world.placement.draw(spec, np.random.default_rng(3), rr.T_world_rig)
    # the same board moved up and down through the edge of the stereo band: whole, partial and unseen views
    poses = []
    for dz in np.linspace(-200.0, 200.0, 17):
        T = T0.copy()
        T[2, 3] += dz
        poses.append(T)
    poses = np.array(poses)
    T_world_ref = rr.mirrors[truth.mirror_names[0]].T_world_mirror
    raw = synthetic_observations(truth, invert_T(T_world_ref)[None] @ poses, board, 0.0)
    ids, counts = np.unique(raw.frame * 2 + raw.camera, return_counts=True)
    assert np.any(counts < len(board)) and np.any(counts == len(board))   # the case is there to be filtered
    obs = _observations(truth, T_world_ref, poses, board, 0.0, np.random.default_rng(0))
    kept, kc = np.unique(obs.frame * 2 + obs.camera, return_counts=True)
    assert set(kc.tolist()) == {len(board)}
    np.testing.assert_array_equal(kept, ids[counts == len(board)])


def test_targets_pass_and_fail():
    paper = {m: {"test_px": v} for m, v in JUD_TABLE1.items()}
    t = targets(paper, 0.25)
    assert all(x["pass"] for x in t), t
    bad = {**paper, "hyperbola:8": {"test_px": 0.85 * JUD_TABLE1["hyperbola:4"]},
           "poly:2": {"test_px": 1.31 * JUD_TABLE1["poly:2"]}}
    t = {x["target"]: x["pass"] for x in targets(bad, 0.4)}
    assert not t["hyperbola:8 not better than hyperbola:4 by more than 10 %"]
    assert not t["poly:2 within +-30 % of 3.93 px"]
    assert not [v for k, v in t.items() if k.startswith("Fig. 10")][0]
    assert t["hyperbola:1 within +-30 % of 2.72 px"]
    worse = {**paper, "poly:10": {"test_px": 2.1}}
    t = {x["target"]: x for x in targets(worse, 0.25)}
    assert not t["hyperbola:4 better than hyperbola:1, hyperbola:2 and every poly"]["pass"]
    assert t["hyperbola:4 better than hyperbola:1, hyperbola:2 and every poly"]["value"] == "not: poly:10"


def test_a_failed_model_fails_its_targets():
    paper = {m: {"test_px": v} for m, v in JUD_TABLE1.items()}
    t = {x["target"]: x for x in targets({**paper, "hyperbola:2": {"test_px": None}}, None)}
    assert not t["hyperbola:2 within +-30 % of 2.66 px"]["pass"] and t["hyperbola:2 within +-30 % of 2.66 px"]["value"] == "failed"
    assert not t["hyperbola:4 better than hyperbola:1, hyperbola:2 and every poly"]["pass"]


def test_rendered_table_is_read_with_what_it_was_rendered_with():
    from mirrorlab.reports.jud_fit import RenderedTable

    table = {"pairs": 50, "rows": [{"model": "hyperbola:4", "test_px": 2.5, "train_px": 2.4}],
             "rendered_with": {"config_hash": "abc", "lenses": {"top": None},
                               "mirrors": {"top": {"deformation": {"sanding": {"amplitude": 0.24}}}}}}
    r = RenderedTable.of(table, "t.json")
    assert r.rows == {"hyperbola:4": 2.5} and r.sanding == {"top": {"amplitude": 0.24}} and r.config_hash == "abc"
    assert r.matches({"amplitude": 0.24}) and not r.matches({"amplitude": 0.25})
    assert list(r.to_dict()) == ["file", "pairs", "config_hash", "lenses", "sanding", "rows", "train_rows"]
    # a table written before it recorded its inputs: no sanding, so it cannot count as the verification
    old = RenderedTable.of({"pairs": 50, "rows": table["rows"]}, "t.json")
    assert old.sanding == {} and not old.matches({"amplitude": 0.24})


@pytest.mark.parametrize("name", ["max_harmonic", "radial_modes", "spots"])
def test_integer_overrides_stay_integers(name):
    spec = sanding_spec({name: 3.0}, 1)
    assert getattr(spec.sanding, name) == 3 and isinstance(getattr(spec.sanding, name), int)
