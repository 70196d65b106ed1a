"""Scoring against the ground truth, on synthetic truth: the gauge fit and the surface errors.

A calibration equal to the as-built rig (deformed surfaces, assembly errors) must score zero; a
known error of one mirror must show up as exactly that, split by the one rigid transform of the
whole rig that the score removes (never removed per mirror)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mirrorlab.calibrate.setup import state_from_rig
from mirrorlab.frames import invert_T
from mirrorlab.scene.realise import realise
from mirrorlab.scene.scene import load_scene
from mirrorlab.score.score import align_gauge, surface_errors


@pytest.fixture(scope="module")
def truth():
    rt = realise(load_scene("jud2014-compact"))
    st = state_from_rig(rt, nominal=False)     # the true surfaces and as-built poses, mirror 0's frame
    Tw = [rt.mirrors[n].T_world_mirror for n in st.mirror_names]
    T_true_ref = {m: invert_T(Tw[m]) @ Tw[0] for m in range(len(Tw))}
    surf = {m: st.surfaces[m] for m in range(len(Tw))}
    bands = {m: (13.0, 33.0) for m in range(len(Tw))}
    samples = {m: np.meshgrid(np.linspace(13.0, 33.0, 24), 2 * np.pi * np.arange(96) / 96, indexing="ij")
               for m in range(len(Tw))}
    return st, T_true_ref, surf, bands, samples


def test_the_truth_itself_scores_zero(truth):
    st, T_true_ref, surf, bands, samples = truth
    G = align_gauge(st, T_true_ref, surf, samples)
    assert np.abs(G - np.eye(4)).max() < 1e-9    # nothing to remove (Gauss-Newton from the identity)
    for e in surface_errors(st, T_true_ref, surf, G, bands).values():
        # rounding only: heights to ~1e-11 um; the normals' angle is an arccos of a dot product within a
        # few 1e-16 of 1, i.e. ~2e-8 rad = 2e-5 mrad at the floor (measured 2.0e-5); bounds 1e-6 um, 1e-4 mrad
        assert e["rms_um"] < 1e-6 and e["normal_rms_mrad"] < 1e-4


def test_a_mirror_set_off_along_its_axis_shows_up_as_piston(truth):
    """Mirror 1 moved 40 um along its own axis: heights at fixed (x, y) change by exactly 40 um.  The
    two mirrors face each other, so the rig translation that the gauge may remove moves their
    heights in opposite senses along the common axis: the best it can do is split the error,
    +20 um on each mirror (measured 19.9988 um each, 39.998 in all; bound 1 %).  The as-built axes
    are a few mrad off parallel, so the removed translation also shifts mirror 1 sideways and its
    slopes turn a little of that into shape error (measured 0.03 and 0.21 um RMS); bound 5 % of
    the offset (2 um): the offset shows as piston, not as shape."""
    st, T_true_ref, surf, bands, samples = truth
    d_mm = 0.040
    shift = np.eye(4)
    shift[2, 3] = d_mm
    moved = replace(st, T_ref_mirror=(st.T_ref_mirror[0], st.T_ref_mirror[1] @ shift))
    G = align_gauge(moved, T_true_ref, surf, samples)
    err = surface_errors(moved, T_true_ref, surf, G, bands)
    pistons = [err[m]["piston_um"] for m in (0, 1)]
    assert abs(pistons[0]) + abs(pistons[1]) == pytest.approx(d_mm * 1e3, rel=0.01), pistons
    assert pistons[0] == pytest.approx(pistons[1], rel=0.01), pistons
    for e in err.values():
        assert e["shape_rms_um"] < 0.05 * d_mm * 1e3, e["shape_rms_um"]
