"""How well a calibration knows the mirrors: parameter covariance, propagated to surfaces, rays and points.

mrcal's projection-uncertainty idea, for non-central mirrors.  At the solution of
:mod:`.solver` (residuals ``r``, Jacobian ``J_o`` of the corner observations, ``J_r`` of the
regularisation and pose-prior rows, all from :func:`.problem.evaluate`):

* pixel noise: ``sigma^2 = |r|^2 / (2 N - n_eff)`` per coordinate, where ``n_eff = trace(A^-1 J_o^T J_o)``
  is the effective number of fitted parameters (``n`` without regularisation or prior) and
  ``A = J_o^T J_o + J_r^T J_r`` the normal matrix of the solve;
* parameter covariance (linearised re-solve with new noise, prior and regularisation unchanged):
  ``C_noise = sigma^2 A^-1 J_o^T J_o A^-1``, the board poses marginalised (only the shared rows and
  columns are kept).  The gauge freedoms are not in it: the layout leaves them out
  (:class:`.problem.Layout`);
* the pose prior's pull (:class:`.problem.PosePrior`): the solution is drawn towards the CAD rig, so
  when the truth is off the CAD by ``delta`` the estimate is biased by ``-A^-1 J_p^T (delta / sigma_p)``.
  Over rigs assembled with errors of the prior's spread (``delta / sigma_p ~ N(0, 1)``) that bias
  has covariance ``C_prior = A^-1 J_p^T J_p A^-1``.  It is reported beside the noise term, never
  mixed into it silently: ``total = C_noise + C_prior``.

Propagation is linear (``C_q = L C L^T``) through maps ``L`` built here:

* :func:`surface_uncertainty`: height (at fixed ``(r, phi)`` of the calibrated surface, mm) and
  normal of each mirror, after removing the one rigid transform of the whole rig that the score
  fits to the true surfaces (:func:`mirrorlab.score.score.align_gauge`);
* :func:`point_uncertainty` / :func:`triangulation_uncertainty`: points triangulated from two
  cameras (least squares in the pixels, the calibration's error and the new pixels' noise), after
  the rigid alignment the score removes (``kabsch``), and depth against range;
* :func:`ray_uncertainty`: each pixel's back-projected ray (direction angle, origin offset).

Units: mm, rad, px.  Shapes are in the docstrings.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping, NamedTuple, Sequence

import numpy as np
import scipy.linalg as sla

from ..geometry.projection import backproject
from ..serialize import DocumentResult
from .models import surface_param_derivatives
from .problem import Block, Layout, Observations, PosePrior, RigState, _prior_rows, evaluate, skew
from .solver import _normal_matrix

__all__ = ["ParameterCovariance", "parameter_covariance", "assembly_prior_covariance", "surface_uncertainty", "point_jacobians",
           "triangulation_uncertainty", "depth_against_range", "ray_uncertainty", "UNCERTAINTY_NOTE",
           "rig_centre_axis", "reprojection_uncertainty", "used_bands", "describe", "for_solve", "DEPTH_RANGES_MM",
           "ReprojectionUncertainty", "TriangulationUncertainty", "RayUncertainty", "RayPart", "SurfacePrediction",
           "UncertaintySummary", "headline_part"]

UNCERTAINTY_NOTE = ("linearised at the solution; pixel noise Gaussian and independent per coordinate, its sigma from "
                    "the residuals with the effective-degrees-of-freedom correction (or the planner's detector noise); "
                    "'noise': a re-solve with new noise; 'prior': the pose prior's pull when the as-built rig is off "
                    "the CAD by the prior's sigma; 'total' = both; model error (a surface the model cannot represent) "
                    "is not in any of them")


@dataclass(frozen=True, eq=False)
class ParameterCovariance:
    """Covariance of the shared (surface, rig, intrinsic) parameters of a calibration.

    ``noise`` ``(n, n)``: per unit of increment (mm, rad, model units), for the pixel noise
    ``sigma_px`` (already multiplied in); ``prior`` ``(n, n)`` or None: the pose prior's pull
    (see the module text); ``names`` ``(n,)`` the parameter names of ``layout``'s shared blocks.
    """

    names: tuple[str, ...]
    blocks: tuple[Block, ...]
    noise: np.ndarray
    prior: np.ndarray | None
    sigma_px: float
    sigma_source: str              # "residuals" or "given"
    n_obs: int                     # corner observations (2 coordinates each)
    n_params: int                  # all free parameters, boards included
    n_eff: float                   # effective number of fitted parameters
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.names)

    def total(self) -> np.ndarray:
        return self.noise if self.prior is None else self.noise + self.prior

    def parts(self) -> dict[str, np.ndarray]:
        out = {"noise": self.noise}
        if self.prior is not None:
            out["prior"] = self.prior
            out["total"] = self.total()
        return out

    def summary_dict(self) -> dict[str, Any]:
        """The covariance's figures as the uncertainty section of a CALIB.json (or a plan) opens with them."""
        return {"sigma_px": self.sigma_px, "sigma_source": self.sigma_source, "n_obs": self.n_obs,
                "n_params": self.n_params, "n_shared_params": self.n, "n_eff": self.n_eff,
                "has_prior_term": self.prior is not None, "assumptions": UNCERTAINTY_NOTE, **self.extra}

    # -- the covariance's one file ------------------------------------------------------------
    def save(self, path: str | Path) -> str:
        """Write ``path`` (``.npz``); returns its sha256."""
        import io

        from ..atomic import atomic_path

        buf = io.BytesIO()
        arrays = {"noise": self.noise, "names": np.array(self.names),
                  "blocks": np.array([(b.kind, b.index, b.start, ",".join(map(str, b.mask))) for b in self.blocks]),
                  "scalars": np.array([self.sigma_px, self.n_obs, self.n_params, self.n_eff]),
                  "sigma_source": np.array(self.sigma_source)}
        if self.prior is not None:
            arrays["prior"] = self.prior
        np.savez(buf, **arrays)
        data = buf.getvalue()
        with atomic_path(path) as tmp:
            tmp.write_bytes(data)
        return hashlib.sha256(data).hexdigest()

    @classmethod
    def load(cls, path: str | Path) -> "ParameterCovariance":
        with np.load(path) as z:
            # files written before the source was kept: their sigma always came from the residuals
            sigma_source = str(z["sigma_source"]) if "sigma_source" in z else "residuals"
            blocks = tuple(Block(str(k), int(i), int(s), tuple(int(v) for v in m.split(",") if v != ""))
                           for k, i, s, m in z["blocks"])
            sc = z["scalars"]
            return cls(tuple(str(n) for n in z["names"]), blocks, np.array(z["noise"]),
                       np.array(z["prior"]) if "prior" in z else None, float(sc[0]), sigma_source,
                       int(sc[1]), int(sc[2]), float(sc[3]))


def _shared_blocks(layout: Layout) -> tuple[Block, ...]:
    return tuple(b for b in layout.blocks if b.kind != "board")


def parameter_covariance(state: RigState, T_ref_board: np.ndarray, obs: Observations, layout: Layout,
                         reg_weight: float = 0.0, prior: PosePrior | None = None, *,
                         sigma_px: float | None = None, prior_spread: float | np.ndarray = 1.0,
                         obs_sigma_px: np.ndarray | None = None) -> ParameterCovariance:
    """Covariance of the shared parameters of ``layout`` at ``state`` (the solution of a solve with the same
    ``layout``, ``reg_weight`` and ``prior``), boards marginalised.  ``sigma_px``: the pixel noise per
    coordinate; None estimates it from the residuals (degrees-of-freedom corrected).  ``prior_spread``: the as-built
    rig's spread about the CAD in units of the prior's sigmas, one number or one per prior row
    (the prior term is scaled by its square), or the ``(R, R)`` covariance of the prior's residual rows.  ``obs_sigma_px`` ``(N,)``: a noise per observation instead
    (e.g. per board distance; the planner): the solve weights every corner alike, so the noise term is
    the sandwich ``A^-1 J^T diag(sigma^2) J A^-1``; ``sigma_px`` is then their RMS over the valid ones.
    Raises ``np.linalg.LinAlgError`` when the normal matrix is singular (a freedom nothing observes)."""
    ev = evaluate(state, T_ref_board, obs, layout, reg_weight=reg_weight)
    W = np.repeat(ev.valid.astype(float), 2)
    ns = layout.n_shared
    B = _normal_matrix(ev.J, W, ns)                     # J_o^T J_o
    R = np.zeros_like(B)
    if ev.reg_J is not None:
        R += (ev.reg_J.T @ ev.reg_J).toarray()
    Jp = None
    if prior is not None:
        blocks = {(b.kind, b.index): b for b in layout.blocks}
        _r, Jp = _prior_rows(state, prior, blocks, layout.n)
        R += Jp.T @ Jp
    A = B + R
    cf = sla.cho_factor(A, check_finite=False)
    X = sla.cho_solve(cf, np.eye(layout.n)[:, :ns], check_finite=False)   # (n, ns): A^-1 restricted
    AiB_trace = float(np.trace(sla.cho_solve(cf, B, check_finite=False)))
    n_meas = int(2 * ev.valid.sum())
    if obs_sigma_px is not None:      # the noise term's J^T diag(sigma^2) J
        s2 = np.repeat(np.asarray(obs_sigma_px, float) ** 2, 2)
        if s2.shape != W.shape:
            raise ValueError(f"obs_sigma_px has {len(s2) // 2} values for {len(W) // 2} observations")
        sigma, source = float(np.sqrt(np.sum(W * s2) / max(np.sum(W), 1.0))), "given per observation"
        Bn = _normal_matrix(ev.J, W * s2, ns)
    else:
        if sigma_px is None:
            r = ev.residual[W > 0]
            dof = max(n_meas - AiB_trace, 1.0)
            sigma, source = float(np.sqrt(np.sum(r * r) / dof)), "residuals"
        else:
            sigma, source = float(sigma_px), "given"
        Bn = sigma ** 2 * B
    C_noise = X.T @ Bn @ X
    C_prior = None
    if Jp is not None:
        sp_ = np.asarray(prior_spread, float)
        if sp_.ndim == 2:       # a covariance of the prior's residual rows (correlations included)
            if sp_.shape != (Jp.shape[0], Jp.shape[0]):
                raise ValueError(f"prior_spread is {sp_.shape}, the prior has {Jp.shape[0]} rows")
            C_prior = X.T @ (Jp.T @ sp_ @ Jp) @ X
        else:
            s2 = np.broadcast_to(sp_ ** 2, (Jp.shape[0],))
            C_prior = X.T @ ((Jp.T * s2) @ Jp) @ X
    C_noise = 0.5 * (C_noise + C_noise.T)
    if C_prior is not None:
        C_prior = 0.5 * (C_prior + C_prior.T)
    names = tuple(layout.names(state)[:ns])
    return ParameterCovariance(names, _shared_blocks(layout), C_noise, C_prior, sigma, source, int(ev.valid.sum()),
                               layout.n, AiB_trace)


# -- the predictions, typed ---------------------------------------------------------------------

def headline_part(parts) -> str:
    """The covariance part a headline figure is taken from: ``"total"`` when there is one (a pose prior), else
    ``"noise"``."""
    return "total" if "total" in parts else "noise"


class SurfacePrediction(NamedTuple):
    """One mirror's predicted surface figures for one covariance part: expected RMS of the height error (um),
    the piston's sigma (um), the expected RMS of the shape (um) and of the normal angle (mrad)."""

    height_rms_um: float
    piston_sigma_um: float
    shape_rms_um: float
    normal_rms_mrad: float

    @classmethod
    def of(cls, part: Mapping[str, Any]) -> "SurfacePrediction":
        """From one part of a :func:`surface_uncertainty` entry (``e["total"]``, ``e["noise"]``)."""
        return cls(part["height_rms_um"], part["piston_sigma_um"], part["shape_rms_um"], part["normal_rms_mrad"])


@dataclass(frozen=True)
class ReprojectionUncertainty:
    """:func:`reprojection_uncertainty`: over ``n`` corners, the new corners' noise alone and, per covariance part
    (``noise``, ``prior``, ``total``), the calibration's part and the whole expected RMS (px); ``reason`` when no
    corner projects (then ``n`` is 0 and there are no figures)."""

    n: int
    pixel_noise_rms_px: float | None = None
    calibration_rms_px: Mapping[str, float] = field(default_factory=dict)
    rms_px: Mapping[str, float] = field(default_factory=dict)
    reason: str | None = None

    def to_dict(self) -> dict[str, Any]:
        if self.reason is not None:
            return {"n": self.n, "reason": self.reason}
        out: dict[str, Any] = {"n": self.n, "pixel_noise_rms_px": self.pixel_noise_rms_px}
        for part, v in self.rms_px.items():
            out[part] = {"calibration_rms_px": self.calibration_rms_px[part], "rms_px": v}
        return out


@dataclass(frozen=True)
class TriangulationUncertainty:
    """:func:`triangulation_uncertainty`: over ``n`` points, the new pixels' noise alone and, per covariance part,
    the calibration's part and the whole expected RMS (mm); ``reason`` when no point is seen by both cameras."""

    n: int
    pixel_noise_rms_mm: float | None = None
    sigma_px: float | None = None
    rigid_alignment_removed: bool = True
    calibration_rms_mm: Mapping[str, float] = field(default_factory=dict)
    rms_mm: Mapping[str, float] = field(default_factory=dict)
    reason: str | None = None

    def to_dict(self) -> dict[str, Any]:
        if self.reason is not None:
            return {"n": self.n, "reason": self.reason}
        out: dict[str, Any] = {"n": self.n, "pixel_noise_rms_mm": self.pixel_noise_rms_mm, "sigma_px": self.sigma_px,
                               "rigid_alignment_removed": self.rigid_alignment_removed}
        for part, v in self.rms_mm.items():
            out[part] = {"calibration_rms_mm": self.calibration_rms_mm[part], "rms_mm": v}
        return out


class RayPart(NamedTuple):
    """One covariance part of :func:`ray_uncertainty`: per pixel ``(K,)`` the sigma of the ray's direction
    (mrad) and of its origin's offset (um), NaN where the pixel has no ray, and their medians over the rays."""

    angle_sigma_mrad: np.ndarray
    origin_sigma_um: np.ndarray
    angle_sigma_median_mrad: float
    origin_sigma_median_um: float

    def to_dict(self) -> dict[str, Any]:
        return {"angle_sigma_mrad": self.angle_sigma_mrad.round(6).tolist(),
                "origin_sigma_um": self.origin_sigma_um.round(3).tolist(),
                "angle_sigma_median_mrad": self.angle_sigma_median_mrad,
                "origin_sigma_median_um": self.origin_sigma_median_um}

    def medians_dict(self) -> dict[str, float]:
        return {"angle_sigma_median_mrad": self.angle_sigma_median_mrad,
                "origin_sigma_median_um": self.origin_sigma_median_um}


@dataclass(frozen=True, eq=False)
class RayUncertainty:
    """:func:`ray_uncertainty` of pixels ``px`` ``(K, 2)``: which have a ray (``valid`` ``(K,)``) and, per
    covariance part, the sigmas of their rays (:class:`RayPart`; none when no pixel has a ray)."""

    px: np.ndarray
    valid: np.ndarray
    parts: Mapping[str, RayPart] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"px": self.px.tolist(), "valid": self.valid.tolist(), **{k: v.to_dict() for k, v in self.parts.items()}}


@dataclass(frozen=True)
class UncertaintySummary(DocumentResult):
    """The uncertainty section of a CALIB.json (or a plan's prediction): the covariance's figures, per mirror
    the predicted height and normal errors with sigma maps, per camera the median ray sigmas, depth against
    range (:func:`describe`); for a calibration also where its covariance file is.  A calibration without a
    covariance has only the ``reason``."""

    sigma_px: float | None = None
    reason: str | None = None
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "UncertaintySummary":
        return cls(d.get("sigma_px"), d.get("reason"), dict(d))

    @classmethod
    def unavailable(cls, reason: str) -> "UncertaintySummary":
        return cls.from_dict({"reason": reason})

    @property
    def ok(self) -> bool:
        return "mirrors" in self.document

    def surfaces(self) -> dict[str, tuple[SurfacePrediction, SurfacePrediction]]:
        """Per mirror name: ``(headline, noise alone)`` predictions (the headline: the total where there is one)."""
        return {n: (SurfacePrediction.of(e.get("total", e["noise"])), SurfacePrediction.of(e["noise"]))
                for n, e in (self.document.get("mirrors") or {}).items()}

    def with_covariance_file(self, name: str, sha256: str, seconds: float) -> "UncertaintySummary":
        """The same with the covariance file's name and checksum and the seconds it took (a calibration's)."""
        return UncertaintySummary.from_dict({**self.document, "covariance_file": name, "covariance_sha256": sha256,
                                             "seconds": seconds})


# -- surfaces ----------------------------------------------------------------------------------

def _block_cols(cov: ParameterCovariance, kind: str, index: int) -> tuple[Block | None, list[int]]:
    for b in cov.blocks:
        if b.kind == kind and b.index == index:
            return b, list(b.mask)
    return None, []


def _trace_rows(L: np.ndarray, C: np.ndarray) -> np.ndarray:
    """``diag(L C L^T)`` ``(rows,)``."""
    return np.einsum("ij,ij->i", L @ C, L)


def surface_maps(state: RigState, cov: ParameterCovariance, samples: Mapping[int, tuple[np.ndarray, np.ndarray]]):
    """Linear maps from the shared parameters to the height and normal errors at ``samples``
    (mirror index -> ``(R, P)`` grids, mm / rad, calibrated mirror frame), after the rigid gauge.

    Returns ``(L_h, L_n, index)``: ``L_h`` ``(S, n)`` heights (mm), ``L_n`` ``(3 S, n)`` normal changes
    (unit vector components, i.e. rad), ``index[m]`` the rows of mirror ``m`` in ``L_h``."""
    n = cov.n
    Lh, Ln, Hg, Ng, index = [], [], [], [], {}
    row = 0
    for m, (R, P) in samples.items():
        s = state.surfaces[m]
        x, y = (R * np.cos(P)).ravel(), (R * np.sin(P)).ravel()
        z, zx, zy, zxx, zxy, zyy = s.derivatives_xy(x, y, order=2)
        S = len(x)
        index[m] = np.arange(row, row + S)
        row += S
        q = np.stack([x, y, z], -1)
        npr = np.stack([-zx, -zy, np.ones_like(zx)], -1)            # n' = (-z_x, -z_y, 1)
        Lnorm = np.linalg.norm(npr, axis=1)
        nu = npr / Lnorm[:, None]

        def dn_of(dnp):  # derivative of the unit normal for a change dnp (S, 3, k) of n'
            return (dnp - nu[:, :, None] * np.einsum("si,sik->sk", nu, dnp)[:, None, :]) / Lnorm[:, None, None]

        # spatial derivative of the unit normal (S, 3, 2): d n / d(x, y)
        Gn = dn_of(np.stack([np.stack([-zxx, -zxy, 0 * zxx], -1), np.stack([-zxy, -zyy, 0 * zxx], -1)], -1))

        def rigid(Dq, Dw):  # height and normal change of a rigid motion: Dq (S, 3, 6) point, Dw (3, 6) / (S, 3, 6) turn
            dh = np.einsum("si,sik->sk", npr, Dq)
            dn = -np.einsum("sij,sjk->sik", skew(nu), np.broadcast_to(Dw, Dq.shape)) - np.einsum("sij,sjk->sik", Gn, Dq[:, :2, :])
            return dh, dn

        h = np.zeros((S, n))
        nn = np.zeros((S, 3, n))
        b, mask = _block_cols(cov, "surface", m)
        if b is not None:
            dz, dzx, dzy = (np.asarray(a.toarray() if hasattr(a, "toarray") else a) for a in surface_param_derivatives(s, x, y))
            h[:, b.start:b.start + b.size] = dz[:, mask]
            dnp = np.stack([-dzx[:, mask], -dzy[:, mask], np.zeros((S, len(mask)))], 1)
            nn[:, :, b.start:b.start + b.size] = dn_of(dnp)
        b, mask = _block_cols(cov, "mirror_pose", m)
        if b is not None:   # T_ref_mirror <- T_ref_mirror [R(w) | t]: in the mirror's own frame
            Dq = np.concatenate([-skew(q), np.broadcast_to(np.eye(3), (S, 3, 3))], 2)
            Dw = np.concatenate([np.eye(3), np.zeros((3, 3))], 1)
            dh, dn = rigid(Dq, Dw)
            h[:, b.start:b.start + b.size] = dh[:, mask]
            nn[:, :, b.start:b.start + b.size] = dn[:, :, mask]
        # the gauge: one rigid motion (w, t) of the whole calibrated rig in the reference frame
        T = state.T_ref_mirror[m]
        Rm = T[:3, :3]
        x_ref = q @ Rm.T + T[:3, 3]
        Dq = np.einsum("ji,sjk->sik", Rm, np.concatenate([-skew(x_ref), np.broadcast_to(np.eye(3), (S, 3, 3))], 2))
        Dw = Rm.T @ np.concatenate([np.eye(3), np.zeros((3, 3))], 1)
        dh, dn = rigid(Dq, Dw)
        Lh.append(h)
        Ln.append(nn)
        Hg.append(dh)
        Ng.append(dn)
    Lh, Ln = np.concatenate(Lh), np.concatenate(Ln)
    Hg, Ng = np.concatenate(Hg), np.concatenate(Ng)
    # the score fits the gauge g to the heights: g = -pinv(Hg) (Lh dp); a direction the surfaces cannot see
    # (the turn about the axis of symmetric mirrors) has a tiny singular value and is left alone
    G = np.linalg.pinv(Hg, rcond=1e-8) @ Lh                     # (6, n)
    Lh = Lh - Hg @ G
    Ln = (Ln - np.einsum("sik,kn->sin", Ng, G)).reshape(-1, n)
    return Lh, Ln, index


def surface_uncertainty(state: RigState, cov: ParameterCovariance,
                        bands: Mapping[int, tuple[float, float]], *, n_r: int = 20, n_phi: int = 72) -> dict[int, dict[str, Any]]:
    """Per mirror (index): predicted height (um) and normal (mrad) errors over ``bands`` (mm, the radii the score
    uses), for each part of the covariance (``noise``, ``prior``, ``total``): expected RMS of the height
    error, the piston's sigma, the expected RMS of the shape (height minus its mean), the expected RMS of
    the normal angle, and a sigma map ``sigma_um`` ``(n_r, n_phi)`` on ``r_mm`` x ``phi_rad``."""
    samples = {}
    for m, (lo, hi) in bands.items():
        R, P = np.meshgrid(np.linspace(lo, hi, n_r), 2 * np.pi * np.arange(n_phi) / n_phi, indexing="ij")
        samples[m] = (R, P)
    Lh, Ln, index = surface_maps(state, cov, samples)
    out: dict[int, dict[str, Any]] = {}
    for m, rows in index.items():
        L = Lh[rows]
        Lc = L - L.mean(0)
        lbar = L.mean(0)
        Lnm = Ln.reshape(-1, 3, cov.n)[rows].reshape(-1, cov.n)
        e: dict[str, Any] = {"r_mm": samples[m][0][:, 0].tolist(), "phi_rad": samples[m][1][0].tolist(),
                             "r_band_mm": [float(bands[m][0]), float(bands[m][1])]}
        for part, C in cov.parts().items():
            var = _trace_rows(L, C)
            e[part] = {"height_rms_um": float(np.sqrt(var.mean()) * 1e3),
                       "piston_sigma_um": float(np.sqrt(max(lbar @ C @ lbar, 0.0)) * 1e3),
                       "shape_rms_um": float(np.sqrt(max(_trace_rows(Lc, C).mean(), 0.0)) * 1e3),
                       "normal_rms_mrad": float(np.sqrt(max(_trace_rows(Lnm, C).sum() / len(rows), 0.0)) * 1e3),
                       "sigma_um": (np.sqrt(np.maximum(var, 0)) * 1e3).reshape(samples[m][0].shape).round(4).tolist()}
        out[m] = e
    return out


# -- points and rays -------------------------------------------------------------------------------

def point_jacobians(state: RigState, cov: ParameterCovariance, X_ref: np.ndarray, cameras: Sequence[int]):
    """Projection Jacobians of world points in each camera.

    ``X_ref`` ``(P, 3)`` (mm, reference frame).  Returns ``(Jx, Jp, valid, px)``: ``Jx`` ``(P, C, 2, 3)``
    d px / d X, ``Jp`` ``(P, C, 2, n)`` d px / d shared parameters, ``valid`` ``(P, C)`` (a reflection
    point on the modelled radii and inside the image), ``px`` ``(P, C, 2)``."""
    X_ref = np.asarray(X_ref, float).reshape(-1, 3)
    P, C, ns = len(X_ref), len(cameras), cov.n
    blocks = list(cov.blocks) + [Block("board", f, ns + 3 * f, (3, 4, 5)) for f in range(P)]
    lay = Layout(tuple(blocks), ns + 3 * P, ns, ())
    Tb = np.broadcast_to(np.eye(4), (P, 4, 4)).copy()
    Tb[:, :3, 3] = X_ref
    fr = np.repeat(np.arange(P), C)
    ca = np.tile(np.asarray(cameras, int), P)
    obs = Observations(fr, ca, np.zeros(P * C, int), np.zeros((P * C, 2)), np.zeros((1, 3)),
                       tuple(f"p{f}" for f in range(P)))
    ev = evaluate(state, Tb, obs, lay)
    J = ev.J.tocsr()
    Jp = J[:, :ns].toarray().reshape(P, C, 2, ns)
    Jb = J[:, ns:].tocsr()
    Jx = np.zeros((P * C, 2, 3))
    rows = np.arange(P * C)
    for k in range(3):
        Jx[:, 0, k] = np.asarray(Jb[2 * rows, 3 * fr + k]).ravel()
        Jx[:, 1, k] = np.asarray(Jb[2 * rows + 1, 3 * fr + k]).ravel()
    valid = ev.valid.copy()
    for c in cameras:
        s = ca == c
        valid[s] &= state.intrinsics[c].in_image(ev.px[s], 0.0)
    return Jx.reshape(P, C, 2, 3), Jp, valid.reshape(P, C), ev.px.reshape(P, C, 2)


def _rigid_basis(X: np.ndarray) -> np.ndarray:
    """``(3 P, 6)``: displacement of points ``X`` ``(P, 3)`` under a small rigid motion ``(w, t)``."""
    return np.concatenate([-skew(X), np.broadcast_to(np.eye(3), (len(X), 3, 3))], 2).reshape(-1, 6)


def point_uncertainty(state: RigState, cov: ParameterCovariance, X_ref: np.ndarray, cameras=(0, 1), *,
                      sigma_px: float | None = None):
    """Triangulation of ``X_ref`` ``(P, 3)`` from two cameras by least squares in the pixels.

    Returns ``(M, D, valid)``: ``M`` ``(P, 3, n)`` the point's change per shared parameter (the
    calibration's error), ``D`` ``(P, 3, 3)`` the covariance from new pixel noise ``sigma_px`` per
    coordinate (default: the calibration's), ``valid`` ``(P,)`` seen by both cameras."""
    sig = cov.sigma_px if sigma_px is None else float(sigma_px)
    Jx, Jp, valid, _px = point_jacobians(state, cov, X_ref, cameras)
    ok = valid.all(1)
    Jx2 = Jx.reshape(len(Jx), -1, 3)
    Jp2 = Jp.reshape(len(Jp), -1, cov.n)
    N = np.einsum("pki,pkj->pij", Jx2, Jx2)
    N[~ok] = np.eye(3)
    Ni = np.linalg.inv(N)
    M = -np.einsum("pij,pkj,pkn->pin", Ni, Jx2, Jp2)
    M[~ok] = 0.0
    D = sig ** 2 * Ni
    D[~ok] = 0.0
    return M, D, ok


def triangulation_uncertainty(state: RigState, cov: ParameterCovariance, X_ref: np.ndarray, cameras=(0, 1), *,
                              sigma_px: float | None = None, remove_rigid: bool = True,
                              max_points: int | None = None) -> TriangulationUncertainty:
    """Expected RMS (mm) of the triangulation error of points ``X_ref`` ``(P, 3)`` (the score's rule: after one
    rigid alignment of all points when ``remove_rigid``), split into the calibration's part (per
    covariance part) and the new pixels' noise.  ``max_points``: an expected RMS needs only a sample of
    the points; at most that many, drawn with a fixed seed."""
    X_ref = np.asarray(X_ref, float).reshape(-1, 3)
    if max_points is not None and len(X_ref) > 0:
        X_ref = X_ref[np.random.default_rng(0).choice(len(X_ref), min(len(X_ref), max_points), replace=False)]
    M, D, ok = point_uncertainty(state, cov, X_ref, cameras, sigma_px=sigma_px)
    X = X_ref[ok]
    M, D = M[ok], D[ok]
    P = len(X)
    if P == 0:
        return TriangulationUncertainty(0, reason="no point is seen by both cameras")
    Mf = M.reshape(-1, cov.n)
    tr_noise = float(np.trace(D.sum(0)))
    if remove_rigid and P >= 3:
        Bm = _rigid_basis(X - X.mean(0))
        pinv = np.linalg.pinv(Bm, rcond=1e-10)
        Mf = Mf - Bm @ (pinv @ Mf)
        BtB_i = np.linalg.pinv(Bm.T @ Bm, rcond=1e-10)
        Bb = Bm.reshape(P, 3, 6)
        BDB = np.einsum("pia,pij,pjb->ab", Bb, D, Bb)
        tr_noise -= float(np.trace(BtB_i @ BDB))
    cal_rms, rms = {}, {}
    for part, C in cov.parts().items():
        cal = float(_trace_rows(Mf, C).sum())
        cal_rms[part] = float(np.sqrt(max(cal, 0.0) / P))
        rms[part] = float(np.sqrt(max(cal + tr_noise, 0.0) / P))
    return TriangulationUncertainty(int(P), float(np.sqrt(max(tr_noise, 0.0) / P)),
                                    cov.sigma_px if sigma_px is None else float(sigma_px), bool(remove_rigid), cal_rms, rms)


def rig_centre_axis(state: RigState) -> tuple[np.ndarray, np.ndarray]:
    """The rig's centre (mean of the mirror origins) and axis (the reference mirror's z) in the reference frame."""
    c = np.mean([T[:3, 3] for T in state.T_ref_mirror], axis=0)
    return c, state.T_ref_mirror[0][:3, 2].copy()


def depth_against_range(state: RigState, cov: ParameterCovariance, ranges_mm: Sequence[float], cameras=(0, 1), *,
                        n_azimuth: int = 24, elevation_deg: float = 0.0, sigma_px: float | None = None) -> list[dict[str, Any]]:
    """Per range (mm, horizontal from the rig axis): predicted sigma of the depth (the range component of a
    triangulated point, mm) and of the whole point, median over ``n_azimuth`` azimuths at ``elevation_deg``
    from the rig centre, for one pair of pixels (calibration error plus new pixel noise)."""
    c, ax = rig_centre_axis(state)
    e1 = np.cross(ax, [1.0, 0, 0] if abs(ax[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(ax, e1)
    az = 2 * np.pi * (np.arange(n_azimuth) + 0.5) / n_azimuth
    rows = []
    for rng in ranges_mm:
        u = np.cos(az)[:, None] * e1 + np.sin(az)[:, None] * e2
        X = c + rng * u + rng * np.tan(np.radians(elevation_deg)) * ax
        M, D, ok = point_uncertainty(state, cov, X, cameras, sigma_px=sigma_px)
        row: dict[str, Any] = {"range_mm": float(rng), "n": int(ok.sum())}
        if ok.any():
            uu = u[ok]
            dn = np.einsum("pi,pij,pj->p", uu, D[ok], uu)
            row["pixel_noise_depth_sigma_mm"] = float(np.median(np.sqrt(dn)))
            for part, C in cov.parts().items():
                Mu = np.einsum("pi,pin->pn", uu, M[ok])
                dc = np.maximum(_trace_rows(Mu, C), 0.0)
                full = np.einsum("pin,nm,pim->p", M[ok], C, M[ok]) + np.trace(D[ok], axis1=1, axis2=2)
                row[part] = {"depth_sigma_mm": float(np.median(np.sqrt(dc + dn))),
                             "depth_sigma_pct": float(np.median(np.sqrt(dc + dn)) / rng * 100),
                             "point_sigma_mm": float(np.median(np.sqrt(full)))}
        rows.append(row)
    return rows


def ray_uncertainty(state: RigState, cov: ParameterCovariance, camera: int, px: np.ndarray, *,
                    near_mm: float = 300.0, far_mm: float = 3000.0) -> RayUncertainty:
    """Each pixel's back-projected ray: sigma of its direction (mrad) and of its origin's offset (um), per
    covariance part.  ``px`` ``(K, 2)``.  The ray is taken through two points at ``near_mm`` and
    ``far_mm`` along it; each moves perpendicular to the ray by the least change that keeps its pixel."""
    m = state.camera_mirror[camera]
    bp = backproject(state.surfaces[m], state.intrinsics[camera], state.T_mirror_cam(camera), np.asarray(px, float))
    T = state.T_ref_mirror[m]
    o = bp.origin @ T[:3, :3].T + T[:3, 3]
    d = bp.direction @ T[:3, :3].T
    ok = np.asarray(bp.hit, bool) & np.all(np.isfinite(o), 1)
    if not ok.any():
        return RayUncertainty(np.asarray(px, float), ok)
    Xs = [o[ok] + near_mm * d[ok], o[ok] + far_mm * d[ok]]
    moves = []
    for X in Xs:
        Jx, Jp, valid, _ = point_jacobians(state, cov, X, (camera,))
        Jx, Jp = Jx[:, 0], Jp[:, 0]                       # (K, 2, 3), (K, 2, n)
        JJ = np.einsum("kai,kbi->kab", Jx, Jx)
        pinv = np.einsum("kai,kab->kib", Jx, np.linalg.inv(JJ))   # (K, 3, 2)
        moves.append(-np.einsum("kia,kan->kin", pinv, Jp))
    dM = (moves[1] - moves[0]) / (far_mm - near_mm)                 # direction change per parameter
    M0 = moves[0] - near_mm * dM                                   # the ray's displacement at its origin
    parts = {}
    for part, C in cov.parts().items():
        ang = np.sqrt(np.maximum(np.einsum("kin,nm,kim->k", dM, C, dM), 0)) * 1e3
        off = np.sqrt(np.maximum(np.einsum("kin,nm,kim->k", M0, C, M0), 0)) * 1e3
        a, b = np.full(len(ok), np.nan), np.full(len(ok), np.nan)
        a[ok], b[ok] = ang, off
        parts[part] = RayPart(a, b, float(np.median(ang)), float(np.median(off)))
    return RayUncertainty(np.asarray(px, float), ok, parts)


# -- a calibration's uncertainty, as CALIB.json stores it --------------------------------------------

def used_bands(state: RigState, T_ref_board: np.ndarray, obs: Observations) -> dict[int, tuple[float, float]]:
    """Per mirror: the radii (mm, min and max) of the reflection points of ``obs`` under ``state``."""
    ev = evaluate(state, T_ref_board, obs, None)
    bands: dict[int, tuple[float, float]] = {}
    for c in range(len(state.camera_names)):
        m = state.camera_mirror[c]
        s = (obs.camera == c) & ev.valid
        if s.any():
            rad = np.hypot(ev.start_xy[s, 0], ev.start_xy[s, 1])
            lo, hi = float(rad.min()), float(rad.max())
            if m in bands:
                lo, hi = min(lo, bands[m][0]), max(hi, bands[m][1])
            bands[m] = (lo, hi)
    return bands


#: ranges (mm) of the depth-against-range table a calibration stores
DEPTH_RANGES_MM = (250.0, 450.0, 600.0, 900.0, 1200.0, 1600.0, 2500.0, 4000.0)


def describe(state: RigState, cov: ParameterCovariance, bands: Mapping[int, tuple[float, float]],
             obs: Observations | None = None, *, ranges_mm: Sequence[float] = DEPTH_RANGES_MM,
             sigma_px: float | None = None, n_rays: int = 60) -> UncertaintySummary:
    """The uncertainty section of a CALIB.json (or of a plan): covariance summary, per mirror height and
    normal predictions with sigma maps, per camera the median ray sigmas over ``n_rays`` pixels of ``obs``
    (drawn with a fixed seed), depth against range for the first two cameras."""
    su = surface_uncertainty(state, cov, bands)
    out: dict[str, Any] = {**cov.summary_dict(),
                           "mirrors": {state.mirror_names[m]: e for m, e in su.items()}}
    rays = {}
    g = np.random.default_rng(0)
    for c in range(len(state.camera_names)) if obs is not None else ():
        px = obs.px[obs.camera == c]
        if len(px):
            r = ray_uncertainty(state, cov, c, px[g.choice(len(px), min(len(px), n_rays), replace=False)])
            rays[state.camera_names[c]] = {part: r.parts[part].medians_dict() for part in cov.parts() if part in r.parts}
    out["rays"] = rays
    if len(state.camera_names) >= 2:
        out["depth_against_range"] = depth_against_range(state, cov, ranges_mm, (0, 1), sigma_px=sigma_px)
    return UncertaintySummary.from_dict(out)


def for_solve(result, reg_weight: float, prior: PosePrior | None, *, sigma_px: float | None = None,
              prior_spread: float | np.ndarray = 1.0) -> tuple[ParameterCovariance | None, UncertaintySummary]:
    """``(covariance, description)`` of a :class:`.solver.SolveResult` (its layout, kept observations and
    solution), or ``(None, description with only its reason)`` when the normal matrix is singular."""
    try:
        cov = parameter_covariance(result.state, result.T_ref_board, result.obs, result.layout, reg_weight, prior,
                                   sigma_px=sigma_px, prior_spread=prior_spread)
    except (np.linalg.LinAlgError, ValueError) as e:
        return None, UncertaintySummary.unavailable(f"no covariance: the normal matrix is singular ({e})")
    bands = used_bands(result.state, result.T_ref_board, result.obs)
    return cov, describe(result.state, cov, bands, result.obs, sigma_px=sigma_px)


def reprojection_uncertainty(state: RigState, cov: ParameterCovariance, T_ref_board: np.ndarray, obs: Observations,
                             board_centre=(0.0, 0.0, 0.0), *, sigma_px: float | None = None) -> ReprojectionUncertainty:
    """Expected per-corner RMS (px) of the residuals of boards ``T_ref_board`` ``(F, 4, 4)`` fitted with the
    calibrated rig held (the score's test protocol): the calibration's error seen through each board's
    own pose fit, plus the new corners' noise (``2 K - 6`` degrees of freedom per board of ``K`` corners)."""
    sig = cov.sigma_px if sigma_px is None else float(sigma_px)
    ns = cov.n
    F = len(T_ref_board)
    blocks = list(cov.blocks) + [Block("board", f, ns + 6 * f, (0, 1, 2, 3, 4, 5)) for f in range(F)]
    lay = Layout(tuple(blocks), ns + 6 * F, ns, (), tuple(float(v) for v in board_centre))
    ev = evaluate(state, T_ref_board, obs, lay)
    ok = ev.valid
    J = ev.J.tocsr()
    tr = {part: 0.0 for part in cov.parts()}
    n_noise = 0.0
    for f in range(F):
        sel = np.nonzero((obs.frame == f) & ok)[0]
        if sel.size < 3:
            continue
        rows = np.stack([2 * sel, 2 * sel + 1], 1).ravel()
        Jf = J[rows]
        Jp = Jf[:, :ns].toarray()
        Jb = Jf[:, ns + 6 * f:ns + 6 * f + 6].toarray()
        Pj = Jp - Jb @ (np.linalg.pinv(Jb, rcond=1e-10) @ Jp)
        for part, C in cov.parts().items():
            tr[part] += float(_trace_rows(Pj, C).sum())
        n_noise += len(rows) - np.linalg.matrix_rank(Jb)
    N = int(ok.sum())
    if N == 0:
        return ReprojectionUncertainty(0, reason="no corner projects under the calibration")
    return ReprojectionUncertainty(N, float(np.sqrt(sig ** 2 * n_noise / N)),
                                   {part: float(np.sqrt(t / N)) for part, t in tr.items()},
                                   {part: float(np.sqrt((t + sig ** 2 * n_noise) / N)) for part, t in tr.items()})


def assembly_prior_covariance(rr, state, prior, *, n: int = 400, seed: int = 0x5EED) -> np.ndarray:
    """``(R, R)``: the covariance of the pose prior's residual rows (:func:`~mirrorlab.calibrate.problem._prior_rows`:
    mirrors ``m >= 1`` then cameras, in units of the prior's sigmas) over ``n`` as-built rigs drawn from the
    scene's assembly model (each part's error about its nominal pose, as :func:`~mirrorlab.scene.realise.realise`
    applies them; the reference mirror's own error moves every relative pose): the exact second moments,
    correlations included (a row-by-row approximation from the tolerances overstated them)."""
    from ..deform.assembly import AssemblyErrors
    from ..frames import invert_T

    sc = rr.scene
    tol = sc.assembly.tolerance
    mnames, cnames = list(state.mirror_names), list(state.camera_names)
    Tm0 = {m: rr.mirrors[m].T_world_mirror_nominal for m in mnames}
    Tc0 = {c: rr.cameras[c].T_world_cam_nominal for c in cnames}
    R = []
    for k in range(n):
        asm = AssemblyErrors.sample(tol, seed + k, mirrors=[m.name for m in sc.rig.mirrors],
                                    cameras=[c.name for c in sc.rig.cameras])
        Tm = {m: Tm0[m] @ asm.T_nominal_actual(f"mirror:{m}") for m in mnames}
        Tc = {c: Tc0[c] @ asm.T_nominal_actual(f"camera:{c}") for c in cnames}
        ref = invert_T(Tm[mnames[0]])
        st = replace(state, T_ref_mirror=tuple(ref @ Tm[m] for m in mnames), T_ref_cam=tuple(ref @ Tc[c] for c in cnames))
        R.append(_prior_rows(st, prior, {}, None)[0])
    R = np.array(R)
    return R.T @ R / n
