"""A calibration's plausibility verdict: named checks, each with its value and limit, and the problems in words.

Every CALIB.json carries one (``plausibility``).  ``converged`` in a CALIB.json is true only when the
solver converged *and* every check passed; a calibration that fails a check is still written, with
the problems named, and the command line exits with status 3 (``--accept-unconverged``: 0).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["Verdict", "MAX_RMS_PX", "MIN_KEPT_FRACTION", "EXIT_IMPLAUSIBLE", "solve_checks", "verdict_line"]

MAX_RMS_PX = 1.0             # a model that fits a mirror ends below this (corner detectors: 0.03-0.4 px)
MIN_KEPT_FRACTION = 0.9      # a fit that keeps fewer of the corners passed to it has bought its RMS by losing them
EXIT_IMPLAUSIBLE = 3         # the command line's exit status for a calibration that is not converged or implausible


class Verdict:
    """Checks in the order they are made; :meth:`to_dict` is the CALIB.json's ``plausibility``."""

    def __init__(self) -> None:
        self.checks: dict[str, Any] = {}
        self.problems: list[str] = []

    def check(self, name: str, value: Any, limit: Any, ok: bool, problem: str) -> None:
        self.checks[name] = {"value": value, "limit": limit, "ok": bool(ok)}
        if not ok:
            self.problems.append(problem)

    def note(self, name: str, value: Any, note: str) -> None:
        """A figure recorded beside the checks that decides nothing."""
        self.checks[name] = {"value": value, "limit": None, "ok": True, "note": note}

    @property
    def plausible(self) -> bool:
        return not self.problems

    def to_dict(self) -> dict[str, Any]:
        return {"plausible": self.plausible, "problems": list(self.problems), "checks": dict(self.checks),
                "definition": "implausible when any check fails; converged = the solver converged and the result is "
                              "plausible"}

    def settle(self, doc: dict[str, Any], solver_converged: bool) -> None:
        """Write the verdict into a CALIB.json document: ``plausibility``, ``converged`` (solver and verdict) and,
        for a converged but implausible result, the ``reason``."""
        doc["plausibility"] = self.to_dict()
        doc["converged"] = bool(solver_converged and self.plausible)
        if solver_converged and not self.plausible:
            doc["reason"] = "implausible: " + "; ".join(self.problems)


def verdict_line(plausibility: dict[str, Any] | None, implausible: str = "IMPLAUSIBLE") -> str:
    """A CALIB.json's ``plausibility`` in words: ``plausible``, or ``implausible`` and its problems."""
    if not plausibility:
        return "no verdict"
    if plausibility.get("plausible"):
        return "plausible"
    return f"{implausible}: " + "; ".join(plausibility.get("problems", []))


def solve_checks(v: Verdict, solver_converged: bool, reason: str, rms_kept_px: float | None, n_kept: int, n_solve: int, *,
                 max_rms_px: float = MAX_RMS_PX) -> None:
    """The checks every calibration makes: the solver converged, the kept corners' RMS below ``max_rms_px``,
    at least MIN_KEPT_FRACTION of the ``n_solve`` corners passed to the fit kept."""
    v.check("solver_converged", bool(solver_converged), True, solver_converged, f"not converged: {reason}")
    rms = float(rms_kept_px) if rms_kept_px is not None else float("nan")
    v.check("rms_kept_px", rms, max_rms_px, bool(np.isfinite(rms) and rms <= max_rms_px),
            f"RMS {rms:.3f} px over the kept corners is far above a corner detector's noise (limit {max_rms_px} px): "
            f"the model does not represent this mirror")
    kept = n_kept / max(n_solve, 1)
    v.check("fraction_of_solve_corners_kept", kept, MIN_KEPT_FRACTION, kept >= MIN_KEPT_FRACTION,
            f"the fit kept only {kept:.0%} of the {n_solve} corners passed to it (the rest rejected: outliers or no "
            f"reflection point under the fitted model)")
