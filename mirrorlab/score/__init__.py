"""Score a calibration against the ground truth the renderer used (``mirrorlab score``)."""

from .score import SCORE_SCHEMA, MirrorScore, ScoreSummary, align_gauge, score_calibration, surface_errors

__all__ = ["SCORE_SCHEMA", "MirrorScore", "ScoreSummary", "align_gauge", "score_calibration", "surface_errors"]
