"""Trim of the AHV models in level flight, on `control.find_operating_point`.

Level flight at (V, h): γ = 0, Q = 0 (and η̇ = 0 for the truth model) are
fixed; α, φ, δe (and η) are solved so that V̇ = γ̇ = Q̇ = 0 (and η̈ = 0).
α̇ = Q − γ̇ vanishes with γ̇, and ḣ = V sin γ with γ. To make the
constraint count match the unknowns python-control expects, h is left
free and pinned by the output constraint h = h_trim.

:func:`trim_at_throttle` holds the throttle instead and leaves V̇ free:
the vehicle in level, pitch-trimmed flight at a given φ, and the
acceleration that throttle gives there.
"""

from __future__ import annotations

from collections.abc import Mapping

from dataclasses import dataclass

import numpy as np
import control as ct

from ..errors import TrimError
from .ahv import FLEX_STATES, trim_rigid_fixed_eta
from .ahv_params import AHVParameters

__all__ = ["trim", "trim_at_throttle", "TrimResult", "TrimError",
           "trim_rigid_fixed_eta"]


@dataclass
class TrimResult:
    """Result of :func:`trim`.

    Attributes
    ----------
    op : OperatingPoint
        python-control operating point: ``op.states``, ``op.inputs``,
        ``op.outputs`` (system order).
    states : dict
        ``{state name: value}`` (US units: ft, ft/s, rad, rad/s; η [-],
        η̇ [1/s]).
    inputs : dict
        ``{input name: value}`` (φ [-], δe [rad], noise inputs 0).
    residual : float
        max_i abs(ẋ_i) / s_i over the constrained derivatives, where s_i is
        the largest magnitude of the terms that cancel in ẋ_i (for
        example max(abs(T cos α), abs(D))/m for V̇) [-].
    residuals : dict
        ``{state name: ẋ_i}`` of the constrained derivatives (own units).
    params : dict
        ``{'ahv': AHVParameters}`` the trim was computed with (pass it on
        to `linearize` or simulations).
    acceleration : float
        V̇ at the point [ft/s²]: 0 up to the residual for :func:`trim`,
        the acceleration the held throttle gives for
        :func:`trim_at_throttle`.
    """

    op: object
    states: dict
    inputs: dict
    residual: float
    residuals: dict
    params: dict
    acceleration: float = 0.0

    def as_dict(self):
        """JSON-ready dict: states, inputs, residual (angles in rad)."""
        return {"states": {k: float(v) for k, v in self.states.items()},
                "inputs": {k: float(v) for k, v in self.inputs.items()},
                "residual": float(self.residual),
                "residuals": {k: float(v) for k, v in
                              self.residuals.items()}}


def _scales(p, x, u, labels):
    """Size of the terms that cancel in each trimmed derivative."""
    from .ahv import ahv_forces
    s = dict(zip(labels, x))
    eta = [s.get(n, 0.0) for n in FLEX_STATES[0::2]]
    phi, delta_e = u[0], u[1]
    qbar, L, D, T, M = ahv_forces(s["V"], s["h"], s["alpha"], phi, delta_e,
                                  p, eta)
    a, V, g = s["alpha"], s["V"], p.g
    out = {"V": max(abs(T * np.cos(a)), abs(D)) / p.m,
           "gamma": max(abs(L), abs(T * np.sin(a)), p.m * g) / (p.m * V),
           "Q": abs(p.zT * T) / p.Iyy + abs(M) / p.Iyy}
    f = p.flexible
    for i, n in enumerate(FLEX_STATES[1::2]):
        if n in s:
            out[n] = max(f.omega[i] ** 2 * abs(eta[i]), 1e-300)
    return out


def trim(sys: ct.NonlinearIOSystem, V: float, h: float,
         params: Mapping | None = None, alpha0: float = 0.03,
         phi0: float = 0.2, delta_e0: float = 0.2,
         tol: float = 1e-8) -> TrimResult:
    """Trim an AHV model in level flight at (V, h).

    Parameters
    ----------
    sys : NonlinearIOSystem
        :func:`~iictrl.ahv_rigid` or :func:`~iictrl.ahv_flexible`.
    V : float
        Airspeed [ft/s], > 0.
    h : float
        Altitude [ft], > 0.
    params : AHVParameters, optional
        Model parameters (uncertainty applied); default: the block's own.
    alpha0, phi0, delta_e0 : float, optional
        Initial guesses: α [rad], φ [-], δe [rad].
    tol : float, optional
        Largest accepted scaled residual (default 1e-8).

    Returns
    -------
    TrimResult

    Raises
    ------
    TrimError
        If the solver fails or the scaled residual exceeds `tol`; the error
        reports the residual and the best point found.

    Examples
    --------
    >>> import iictrl
    >>> res = iictrl.trim(iictrl.ahv_rigid(), V=7846.4, h=85000.0)
    >>> round(res.residual, 12) <= 1e-8
    True
    """
    return _solve(sys, V, h, params, None, alpha0, phi0, delta_e0, tol)


def trim_at_throttle(sys: ct.NonlinearIOSystem, V: float, h: float,
                     phi: float, params: Mapping | None = None,
                     alpha0: float = 0.03, delta_e0: float = 0.2,
                     tol: float = 1e-8) -> TrimResult:
    """Level, pitch-trimmed flight at (V, h) with the throttle held at φ.

    γ = 0, Q = 0 (and η̇ = 0) are fixed as in :func:`trim`, the throttle
    is held at `phi`, and α, δe (and η) are solved so that γ̇ = Q̇ = 0
    (and η̈ = 0); V̇ is left free and returned as ``acceleration``: what
    that throttle adds at (V, h) once the elevator trims the thrust's
    pitching moment (the elevator's drag included). At full throttle it
    is the most the engine can accelerate the vehicle in level flight.

    Parameters
    ----------
    sys : NonlinearIOSystem
        :func:`~iictrl.ahv_rigid` or :func:`~iictrl.ahv_flexible`.
    V : float
        Airspeed [ft/s], > 0.
    h : float
        Altitude [ft], > 0.
    phi : float
        Throttle setting [-], finite and > 0.
    params : AHVParameters, optional
        Model parameters (uncertainty applied); default: the block's own.
    alpha0, delta_e0 : float, optional
        Initial guesses: α [rad], δe [rad] (for example a level trim's).
    tol : float, optional
        Largest accepted scaled residual of γ̇, Q̇ (and η̈) (default 1e-8).

    Returns
    -------
    TrimResult
        ``acceleration`` V̇ [ft/s²]; ``residuals`` without V.

    Raises
    ------
    TrimError
        If the solver fails or the scaled residual exceeds `tol`.

    Examples
    --------
    >>> import iictrl
    >>> res = iictrl.trim_at_throttle(iictrl.ahv_rigid(), V=7846.4,
    ...                               h=85000.0, phi=1.2)
    >>> res.acceleration > 0
    True
    """
    if isinstance(phi, bool) or not isinstance(phi, (int, float)) or \
            not np.isfinite(phi) or not phi > 0:
        raise ValueError(f"phi must be a finite number > 0 [-], got "
                         f"{phi!r}")
    return _solve(sys, V, h, params, float(phi), alpha0, phi, delta_e0, tol)


def _solve(sys, V, h, params, held_phi, alpha0, phi0, delta_e0, tol):
    """:func:`trim` (`held_phi` None: φ free, V̇ = 0) or
    :func:`trim_at_throttle` (φ held at `held_phi`, V̇ free)."""
    for name, val in (("V", V), ("h", h)):
        if isinstance(val, bool) or not isinstance(val, (int, float)) or \
                not np.isfinite(val):
            raise ValueError(f"{name} must be a finite number, got {val!r}")
        if val <= 0:
            raise ValueError(f"{name} must be > 0, got {val!r}")
    p = sys.params["ahv"] if params is None else params
    if not isinstance(p, AHVParameters):
        raise TypeError(f"params must be an AHVParameters, got "
                        f"{type(p).__name__}")
    labels = list(sys.state_labels)
    inputs = list(sys.input_labels)
    ix_name = {n: j for j, n in enumerate(labels)}
    flexible = "eta1" in ix_name
    x0 = np.zeros(len(labels))
    x0[ix_name["V"]] = V
    x0[ix_name["h"]] = h
    x0[ix_name["alpha"]] = alpha0
    u0 = np.zeros(len(inputs))
    u0[inputs.index("phi")] = phi0
    u0[inputs.index("delta_e")] = delta_e0
    fixed_states = ["V", "gamma", "Q"] + (list(FLEX_STATES[1::2])
                                          if flexible else [])
    constrained = (["V"] if held_phi is None else []) + ["gamma", "Q"] + (
        list(FLEX_STATES[1::2]) if flexible else [])
    free_inputs = ("phi", "delta_e") if held_phi is None else ("delta_e",)
    fixed_inputs = [j for j, n in enumerate(inputs) if n not in free_inputs]
    y0 = np.zeros(sys.noutputs)
    y0[sys.output_labels.index("h")] = h
    kwargs = dict(
        ix=[ix_name[n] for n in fixed_states],
        idx=[ix_name[n] for n in constrained],
        iy=[sys.output_labels.index("h")], return_result=True,
        params={"ahv": p}, root_kwargs={"tol": 1e-13})
    if fixed_inputs:
        kwargs["iu"] = fixed_inputs
    op = ct.find_operating_point(sys, x0, u0, y0, **kwargs)
    x, u = np.asarray(op.states, float), np.asarray(op.inputs, float)
    dx = sys.dynamics(0.0, x, u, params={"ahv": p})
    residuals = {n: float(dx[ix_name[n]]) for n in constrained}
    if not np.isfinite(x).all() or not np.isfinite(u).all():
        scaled = np.inf
    else:
        scales = _scales(p, x, u, labels)
        scaled = max(abs(residuals[n]) / scales[n] for n in constrained)
        scaled = max(scaled, abs(x[ix_name["h"]] - h) / h)
    best = {**dict(zip(labels, x)), **dict(zip(inputs, u))}
    if not op.result.success or not scaled <= tol:
        held = "" if held_phi is None else f" with phi held at {held_phi:g}"
        raise TrimError(
            f"trim at V = {V} ft/s, h = {h} ft{held} did not converge: scaled "
            f"residual {scaled:.3g} (tolerance {tol:g}); solver: "
            f"{' '.join(str(op.result.message).split())}; best point: "
            + ", ".join(f"{k} = {v:.6g}" for k, v in best.items()),
            residual=scaled, best=best)
    return TrimResult(op=op, states={k: float(val) for k, val in
                                     zip(labels, x)},
                      inputs={k: float(val) for k, val in zip(inputs, u)},
                      residual=float(scaled), residuals=residuals,
                      params={"ahv": p},
                      acceleration=float(dx[ix_name["V"]]))
