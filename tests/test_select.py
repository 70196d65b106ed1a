"""``--model auto``: cross-validation picks the model where the answer is known.

Synthetic corners (exact projection + 0.1 px noise) of a rig whose mirrors are exactly a
``hyperbola:1`` (then the richer ``hyperbola:4`` can only fit noise: the simpler one must win, by
held-out error or, tied, by its lower uncertainty) or exactly a ``hyperbola:4`` with sector
differences of about 0.5 % (which ``hyperbola:1`` cannot represent: measured when written, held-out
2.83 px against 0.42 px)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mirrorlab.calibrate.select import ModelChoice, choose_model, frames_subset, parse_candidates
from mirrorlab.errors import InputError
from mirrorlab.scene.realise import realise
from mirrorlab.scene.scene import load_scene

from test_calibrate import _problem


@pytest.fixture(scope="module")
def rigs():
    sc = load_scene("jud2014-compact")
    return realise(sc), realise(sc, deform=False, assembly=False)


@pytest.mark.parametrize("truth_model", ["hyperbola:1", "hyperbola:4"])
def test_auto_picks_the_model_the_corners_come_from(rigs, truth_model):
    nominal, hyp, _truth, _Tb, obs, _board = _problem(rigs, truth_model, n_boards=9)
    obs = replace(obs, px=obs.px + np.random.default_rng(1).normal(0, 0.1, obs.px.shape))
    choice, full = choose_model(nominal, obs, (7, 5), ("hyperbola:1", "hyperbola:4"), folds=3, hyperbolas=hyp)
    assert choice.chosen == truth_model, choice.why
    assert set(full) == {"hyperbola:1", "hyperbola:4"} and full[truth_model].converged
    by = {c.model: c for c in choice.candidates}
    assert all(len(c.fold_rms_px) == 3 and c.heldout_rms_px > 0 for c in by.values())
    if truth_model == "hyperbola:4":   # the symmetric model is far worse on held-out boards, and the reason says so
        assert by["hyperbola:1"].heldout_rms_px > 3 * by["hyperbola:4"].heldout_rms_px
        assert "worse on held-out boards: hyperbola:1" in choice.why
    else:                              # tied or better, and never the one with more parameters on a tie
        assert by["hyperbola:1"].n_params < by["hyperbola:4"].n_params
    assert ModelChoice.from_dict(choice.to_dict()) == choice


def test_folds_and_candidates_are_checked(rigs):
    nominal, hyp, _truth, _Tb, obs, _board = _problem(rigs, "hyperbola:1", n_boards=5)
    with pytest.raises(InputError, match="too few"):
        choose_model(nominal, obs, (7, 5), ("hyperbola:1", "hyperbola:4"), folds=3, hyperbolas=hyp)
    with pytest.raises(InputError):
        parse_candidates("hyperbola:1 nonsense:3")
    with pytest.raises(InputError, match="two different"):
        parse_candidates("hyperbola:1 hyperbola:1")
    sub = frames_subset(obs, np.array([1, 3]))
    assert sub.n_frames == 2 and set(sub.frame.tolist()) == {0, 1} and sub.frame_labels == (obs.frame_labels[1], obs.frame_labels[3])
    assert sub.n == int(np.isin(obs.frame, [1, 3]).sum())
