"""Calibration of catadioptric rigs: mirror models, the non-linear least squares problem, the solver,
datasets -> CALIB.json, real single-mirror cameras (see README "Calibration and score")."""

from .models import MODEL_HELP, ModelSpec, parse_model
from .problem import Layout, Observations, PosePrior, RigState
from .run import CalibrationResult, FitSettings, StageRecord, calibrate_observations
from .solver import SolveOptions, SolveResult, solve

__all__ = ["MODEL_HELP", "ModelSpec", "parse_model", "Layout", "Observations", "PosePrior", "RigState",
           "CalibrationResult", "FitSettings", "StageRecord", "calibrate_observations", "SolveOptions", "SolveResult", "solve"]
