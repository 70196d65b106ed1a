"""The calibration planner's figure that a rig's depth sigma takes (``design metrics --plan-boards N``).

:func:`mirrorlab.scene.metrics.design_metrics` adds a calibration's own part of the test reprojection to the
detector noise in quadrature when it is given one (``planned_px``).  The planner
(:func:`mirrorlab.calibrate.plan.plan_calibration`) comes after the scene in the pipeline, so the figure is
planned here, by the metrics' callers, and passed in.
"""

from __future__ import annotations

import math

from ..scene.scene import Scene

__all__ = ["planned_reprojection_px"]


def planned_reprojection_px(scene: str | Scene, boards: int) -> float:
    """The calibration's own part of the planner's predicted test reprojection for ``boards`` boards of
    ``scene`` (its ``total`` figure where the plan has one, else ``noise``): the RMS per corner (2-D) as a
    per-coordinate sigma (px), what ``design_metrics(planned_px=)`` takes."""
    from ..calibrate.plan import PlanSettings, plan_calibration

    tr = plan_calibration(scene, PlanSettings(boards=boards)).prediction["test_reprojection"]
    return tr["total" if "total" in tr else "noise"]["calibration_rms_px"] / math.sqrt(2.0)
