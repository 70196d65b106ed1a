"""Mirror models for calibration: names, initial surfaces, parameter derivatives, regularisation.

Model names (the ``--model`` of ``mirrorlab calibrate``):

* ``hyperbola:N`` -- Jud et al. eq. 1, ``N`` hyperbolas interpolated in phi (``N = 1`` is
  rotationally symmetric);
* ``poly:K`` -- Jud et al. eq. 2, even polynomial of order ``2K`` (rotationally symmetric);
* ``polyfourier:K,M`` -- ``poly:K`` plus ``M`` Fourier harmonics in phi, each with a radial
  polynomial of degree 2 (Jud et al.'s third model);
* ``spline:NR,NPHI`` -- beyond Jud et al.: a fitted base model (``hyperbola:1`` by default) plus a
  smooth cubic-B-spline deviation on an ``NR x NPHI`` polar grid over the stereo region,
  regularised by its second differences (so it follows print steps and sanding waves without the
  local minima high-order Fourier series have).

Every model here is a :class:`~mirrorlab.surfaces.base.Surface`; the calibration only needs the
sag and its gradient and their derivatives with respect to the parameter vector, which
:func:`surface_param_derivatives` gives (analytic for the spline, central differences for the
others, which are cheap closed forms).  Units: mm, rad.
"""

from __future__ import annotations

import functools

import re
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..surfaces.base import Surface
from ..surfaces.heightfield import HeightField, bspline_basis, coefficient_map
from ..surfaces.hyperbolas import InterpolatedHyperbolas
from ..surfaces.polynomial import EvenPolynomial, PolyFourier

__all__ = ["ModelSpec", "parse_model", "initial_surface", "is_symmetric", "roll_freedom", "surface_param_derivatives",
           "regularisation_rows", "MODEL_HELP"]

MODEL_HELP = "hyperbola:N, poly:K, polyfourier:K,M or spline:NR,NPHI (e.g. hyperbola:4, poly:6, polyfourier:4,3, spline:8,24)"


@dataclass(frozen=True)
class ModelSpec:
    """A parsed model name: ``kind`` and its integer arguments."""

    kind: str
    args: tuple[int, ...]

    @property
    def name(self) -> str:
        return f"{self.kind}:{','.join(str(a) for a in self.args)}"


_ARITY = {"hyperbola": 1, "poly": 1, "polyfourier": 2, "spline": 2}


def parse_model(name: str) -> ModelSpec:
    """``"hyperbola:4"`` -> ``ModelSpec("hyperbola", (4,))``; clear errors for unknown names."""
    m = re.fullmatch(r"\s*([a-z]+)\s*:\s*([0-9]+(?:\s*,\s*[0-9]+)*)\s*", str(name))
    if not m or m.group(1) not in _ARITY:
        raise InputError(f"unknown model {name!r}; known: {MODEL_HELP}", field="--model")
    kind = m.group(1)
    args = tuple(int(v) for v in m.group(2).split(","))
    if len(args) != _ARITY[kind]:
        raise InputError(f"model {kind} takes {_ARITY[kind]} number(s), got {name!r}; known: {MODEL_HELP}", field="--model")
    lim = {"hyperbola": [(1, 64)], "poly": [(1, 12)], "polyfourier": [(1, 12), (1, 12)], "spline": [(3, 64), (3, 256)]}[kind]
    for v, (lo, hi) in zip(args, lim):
        if not lo <= v <= hi:
            raise InputError(f"model {name!r}: {v} is outside {lo}..{hi}", field="--model")
    return ModelSpec(kind, args)


def is_symmetric(surface: Surface) -> bool:
    """Rotationally symmetric models: their rotation about the axis is a gauge freedom."""
    if isinstance(surface, InterpolatedHyperbolas):
        return surface.n == 1
    if isinstance(surface, HeightField):
        return False
    return isinstance(surface, EvenPolynomial) or surface.kind == "design"


def roll_freedom(surface: Surface) -> str:
    """How a mirror's rotation about its own axis (its roll) shows in the images under this model.

    * ``"gauge"``: not at all.  The model's shapes are closed under rotation about the axis, so a
      turned mirror is the same surface as a phase-shifted shape: rotationally symmetric models,
      ``polyfourier`` (each harmonic's cosine and sine turn into each other) and ``hyperbola:N``
      with odd ``N`` (the trigonometric interpolant of ``N`` samples holds harmonics
      ``0 .. (N-1)/2``, each with both phases).  The layout holds the roll.
    * ``"weak"``: ``hyperbola:N`` with even ``N >= 2``.  Only the Nyquist term ``cos(N phi / 2)``,
      whose phase the sample angles fix, tells a turned mirror from a phase-shifted shape, and a
      turn by ``2 pi / N`` with the samples shifted by one is an exact symmetry.  While the shape
      is still (nearly) symmetric -- the start of every richer model is the fitted ``hyperbola:1``
      -- the roll is a gauge and the first steps can turn the mirror by any angle; the calibration
      therefore fits such a model with the roll held first and frees it for a final solve from
      close to the solution (:func:`mirrorlab.calibrate.run.solve_model`).
    * ``"free"``: everything else, which is the spline: its deviation grid sits at fixed azimuths
      of the mirror frame, and a turn that is not a whole number of grid steps is not a phase
      shift of the grid.  (It starts at zero on the fitted ``hyperbola:1``, where the roll is a
      gauge too, and a turn by one grid step with the values shifted is an exact symmetry; its
      regularisation pulls the deviation towards zero.  Treating it as ``"weak"`` is left to the
      calibration issue: it would change the best model's results.)
    """
    if is_symmetric(surface):
        return "gauge"
    if isinstance(surface, InterpolatedHyperbolas):
        return "weak" if surface.n % 2 == 0 else "gauge"
    if isinstance(surface, PolyFourier):
        return "gauge"
    return "free"


def _fit_linear(model: Surface, ref: Surface, r_range: tuple[float, float], n_r: int = 64, n_phi: int = 64) -> Surface:
    """Least-squares fit of a model that is linear in its parameters to ``ref``'s sag over an annulus."""
    r = np.linspace(r_range[0], r_range[1], n_r)
    phi = 2 * np.pi * np.arange(n_phi) / n_phi
    R, P = np.meshgrid(r, phi, indexing="ij")
    z = ref.sag(R, P).ravel()
    A = np.stack([model.with_params(np.eye(model.n_params)[k]).sag(R, P).ravel() for k in range(model.n_params)], axis=1)
    c, *_ = np.linalg.lstsq(A, z, rcond=None)
    return model.with_params(c)


def initial_surface(spec: ModelSpec, ref: Surface, r_range: tuple[float, float], *,
                    hyperbola: tuple[float, float, float] | None = None, base: Surface | None = None) -> Surface:
    """The start surface of model ``spec``: the reference shape ``ref`` (usually the design) in that model.

    ``hyperbola = (a, b, r0)`` (mm) starts the hyperbola model exactly on a design's main part;
    without it, ``hyperbola:N`` starts from a fit of ``a``, ``b`` to ``ref`` with ``r0`` = 0.
    ``base``: for ``spline``, the fitted simpler surface it sits on (default: ``ref``).
    """
    r_scale = float(r_range[1])
    if spec.kind == "hyperbola":
        n = spec.args[0]
        if hyperbola is None:
            hyperbola = _fit_hyperbola(ref, r_range)
        a, b, r0 = hyperbola
        return InterpolatedHyperbolas.uniform(n, a, b, r0)
    if spec.kind == "poly":
        return _fit_linear(EvenPolynomial((0.0,) * (spec.args[0] + 1), r_scale), ref, r_range)
    if spec.kind == "polyfourier":
        k, m = spec.args
        poly = _fit_linear(EvenPolynomial((0.0,) * (k + 1), r_scale), ref, r_range)
        return PolyFourier.from_polynomial(poly, m, 2)
    n_r, n_phi = spec.args
    return HeightField(np.zeros((n_r, n_phi)), float(r_range[0]), float(r_range[1]), base if base is not None else ref)


def _fit_hyperbola(ref: Surface, r_range: tuple[float, float]) -> tuple[float, float, float]:
    from scipy.optimize import least_squares

    r = np.linspace(r_range[0], r_range[1], 200)
    z = ref.sag(r, np.zeros_like(r))

    def res(p):
        a, b = np.exp(p)
        return b - b / a * np.sqrt(r * r + a * a) - z

    sol = least_squares(res, np.log([20.0, 20.0]))
    a, b = np.exp(sol.x)
    return float(a), float(b), 0.0


# -- parameter derivatives -----------------------------------------------------------------------

def _heightfield_param_derivatives(hf: HeightField, x: np.ndarray, y: np.ndarray):
    """Exact ``dz, dz_x, dz_y / d values`` ``(N, P)`` of a height field (linear in its values)."""
    r = np.maximum(np.hypot(x, y), 1e-9)
    phi = np.arctan2(y, x)
    n_r, n_phi = hf.shape
    i, tr, j, tp, hr, hp = hf.cells(r, phi)
    Br0, Br1 = bspline_basis(tr, 1)
    Bp0, Bp1 = bspline_basis(tp, 1)
    dr = r - np.clip(r, hf.r_min, hf.r_max)
    ri = i[:, None] + np.arange(4)
    pj = np.mod(j[:, None] + np.arange(-1, 3), n_phi)
    idx = (ri[:, :, None] * n_phi + pj[:, None, :]).reshape(len(r), 16)   # coefficient indices
    w_z = (Br0[:, :, None] * Bp0[:, None, :] + dr[:, None, None] * Br1[:, :, None] * Bp0[:, None, :] / hr).reshape(-1, 16)
    w_r = (Br1[:, :, None] * Bp0[:, None, :] / hr).reshape(-1, 16)
    w_p = (Br0[:, :, None] * Bp1[:, None, :] / hp + dr[:, None, None] * Br1[:, :, None] * Bp1[:, None, :] / (hr * hp)).reshape(-1, 16)
    import scipy.sparse as sps

    M = coefficient_map(n_r, n_phi)       # (n_coeff, P)
    rows = np.repeat(np.arange(len(r)), 16)
    shape = (len(r), M.shape[0])
    # each point touches 16 coefficients: a sparse (N, n_coeff) map times the dense coefficient map
    dz, dzr, dzp = (sps.csr_matrix((w.ravel(), (rows, idx.ravel())), shape=shape) @ M for w in (w_z, w_r, w_p))
    c, s = np.cos(phi)[:, None], np.sin(phi)[:, None]
    return dz, c * dzr - s * dzp / r[:, None], s * dzr + c * dzp / r[:, None]


def surface_param_derivatives(surface: Surface, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Derivatives of ``z``, ``z_x``, ``z_y`` at mirror-frame ``(x, y)`` ``(N,)`` with respect to the
    parameter vector: three ``(N, P)`` arrays (mm per unit parameter, and per mm for the slopes)."""
    x = np.asarray(x, float).ravel()
    y = np.asarray(y, float).ravel()
    if isinstance(surface, HeightField):
        return _heightfield_param_derivatives(surface, x, y)
    p = surface.params
    out = [np.empty((len(x), len(p))) for _ in range(3)]
    linear = isinstance(surface, (EvenPolynomial, PolyFourier))
    f0 = surface.derivatives_xy(x, y, order=1) if linear else None
    for k in range(len(p)):
        h = 1.0 if linear else 1e-6 * max(1.0, abs(p[k]))
        q = p.copy()
        q[k] += h
        fp = surface.with_params(q).derivatives_xy(x, y, order=1)
        if linear:  # exact: the model is linear in its parameters
            for o, a, b in zip(out, fp, f0):
                o[:, k] = (a - b) / h
        else:
            q[k] -= 2 * h
            fm = surface.with_params(q).derivatives_xy(x, y, order=1)
            for o, a, b in zip(out, fp, fm):
                o[:, k] = (a - b) / (2 * h)
    return out[0], out[1], out[2]


def regularisation_rows(surface: Surface, weight: float):
    """Linear penalty rows ``(A, b)`` with residual ``A @ params - b`` for a spline deviation, or None;
    ``A`` a ``scipy.sparse`` CSR matrix (three or one entries a row; the same for every call with the grid
    shape and weight, so it is built once).

    Second differences along r and phi of the grid values, in mm per grid step squared, times
    ``weight`` (1/mm: the residual is in the same units as pixels), plus a weak pull of the
    values towards zero (``weight / 100``) that fixes the offset and tilt the spline shares with
    the mirror pose.
    """
    if not isinstance(surface, HeightField):
        return None
    A = _regularisation_matrix(tuple(int(v) for v in surface.shape), float(weight))
    return A, np.zeros(A.shape[0])


@functools.lru_cache(maxsize=16)
def _regularisation_matrix(shape: tuple[int, int], weight: float):
    import scipy.sparse as sp

    n_r, n_phi = shape
    P = n_r * n_phi
    idx = np.arange(P).reshape(n_r, n_phi)
    # along r: rows (i, j) for i = 1 .. n_r - 2; along phi (periodic): rows (i, j) for every i, j
    r_c = idx[1:-1, :].ravel()
    r_rows = np.repeat(np.arange(len(r_c)), 3)
    r_cols = np.stack([r_c - n_phi, r_c, r_c + n_phi], 1).ravel()
    i, j = np.divmod(np.arange(P), n_phi)
    p_rows = len(r_c) + np.repeat(np.arange(P), 3)
    p_cols = np.stack([idx[i, (j - 1) % n_phi], idx[i, j], idx[i, (j + 1) % n_phi]], 1).ravel()
    n2 = len(r_c) + P
    e_rows = n2 + np.arange(P)
    vals = np.concatenate([np.tile([1.0, -2.0, 1.0], len(r_c) + P) * weight, np.full(P, weight / 100.0)])
    A = sp.csr_matrix((vals, (np.concatenate([r_rows, p_rows, e_rows]), np.concatenate([r_cols, p_cols, np.arange(P)]))),
                      shape=(n2 + P, P))
    A.sum_duplicates()
    for arr in (A.data, A.indices, A.indptr):   # shared by every caller (cached): read-only
        arr.flags.writeable = False
    return A
