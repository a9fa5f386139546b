"""Longitudinal AHV models: rigid control-oriented (36a–e), flexible truth.

Forces and moment (paper's dimensionless thrust; δc = k_ec δe)::

    q̄ = ½ ρ(h) V²,  ρ = ρ0 exp(−(h − h0)/hs)
    L = q̄S [C_L^α α + (C_L^δe + k_ec C_L^δc) δe + C_L^0 + Σ C_L^ηj ηj]
    D = q̄S [C_D^α² α² + C_D^α α + (C_D^δe² + k_ec² C_D^δc²) δe²
            + (C_D^δe + k_ec C_D^δc) δe + C_D^0 + Σ C_D^ηj ηj]
    T = q̄S [(C_T^φα³ α³ + C_T^φα² α² + C_T^φα α + C_T^φ) φ
            + C_T^3 α³ + C_T^2 α² + C_T^1 α + C_T^0 + Σ C_T^ηj ηj]
    M = z_T T + q̄S c̄ [C_M^α² α² + C_M^α α + C_M^0
                      + (C_M^δe + k_ec C_M^δc) δe + Σ C_M^ηj ηj]

Dynamics::

    V̇ = (T cos α − D)/m − g sin γ  (+ w_V)      (36a)
    ḣ = V sin γ                    (+ w_h)      (36b)
    γ̇ = (L + T sin α)/(m V) − g cos γ / V       (36c)
    α̇ = Q − γ̇                                  (36d)
    Q̇ = M / I_yy                                (36e)
    η̈_i = −2ζ_iω_i η̇_i − ω_i² η_i + N_i          (36f, truth model only)
    N_i = q̄ (n_i^α² α² + n_i^α α + n_i^0 + n_i^δe δe + Σ_j n_ij^η η_j)

The η terms and (36f) are the flexible truth model; their data are
ILLUSTRATIVE (see :class:`~iictrl.plants.ahv_params.FlexibleParameters`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
import copy as _copy
import dataclasses

import numpy as np
from numpy.typing import ArrayLike
import scipy.optimize as so

from ..backends.elementwise import as_tuple, record_type, rows
from ..backends.ordered import Block, BlockKernel
from ..errors import TrimError
from ..filters import command_filter
from .ahv_params import ETA0, AHVParameters, NOMINAL_TRIM_H, NOMINAL_TRIM_V

__all__ = ["ahv_forces", "ahv_rigid", "ahv_flexible", "ahv_actuators",
           "calibrate_flexible", "kernel_parameters", "CoefficientStep",
           "RIGID_STATES",
           "FLEX_STATES", "ACTUATOR_LIMITS", "rigid_rates",
           "trim_rigid_fixed_eta"]

RIGID_STATES = ("V", "h", "gamma", "alpha", "Q")
FLEX_STATES = ("eta1", "eta1_dot", "eta2", "eta2_dot", "eta3", "eta3_dot")

#: Actuator settings (project's choice, documented in the model card):
#: φ within [0.05, 1.2], the range Parker's thrust fit is used in; δe
#: within ±30 deg (the trim needs about 12 deg, more with ΔC_M > 0).
ACTUATOR_LIMITS = {
    "phi": dict(lower=0.05, upper=1.2, rate=1.0, omega_n=20.0, zeta=1.0),
    "delta_e": dict(lower=-np.deg2rad(30.0), upper=np.deg2rad(30.0),
                    rate=np.deg2rad(60.0), omega_n=30.0, zeta=1.0),
}


# -- the equations, written once ----------------------------------------------
# Elementwise over cases (iictrl.backends.elementwise): floats for one case,
# arrays over the cases of a batch (a ΔC draw per case); the numba backend
# compiles these same functions. `c` holds the parameters by name (ahv_record:
# constants, coefficients with ΔC applied, flexible data); `out`, when given,
# is the buffer the result is written into.

def aero(V, h, alpha, phi, de, e1, e2, e3, c):
    """q̄ [psf] and L, D, T [lbf/ft], M [lbf·ft/ft] (module docstring)."""
    rho = c.rho0 * np.exp(-(h - c.h0) / c.hs)
    qbar = 0.5 * rho * V * V
    qS = qbar * c.S
    a, a2, a3 = alpha, alpha * alpha, alpha ** 3
    CL = (c.CL_alpha * a + (c.CL_de + c.k_ec * c.CL_dc) * de + c.CL_0
          + c.CL_eta[0] * e1 + c.CL_eta[1] * e2 + c.CL_eta[2] * e3)
    CD = (c.CD_alpha2 * a2 + c.CD_alpha * a
          + (c.CD_de2 + c.k_ec ** 2 * c.CD_dc2) * de * de
          + (c.CD_de + c.k_ec * c.CD_dc) * de + c.CD_0
          + c.CD_eta[0] * e1 + c.CD_eta[1] * e2 + c.CD_eta[2] * e3)
    CT = ((c.CT_phi_a3 * a3 + c.CT_phi_a2 * a2 + c.CT_phi_a1 * a
           + c.CT_phi) * phi
          + c.CT_3 * a3 + c.CT_2 * a2 + c.CT_1 * a + c.CT_0
          + c.CT_eta[0] * e1 + c.CT_eta[1] * e2 + c.CT_eta[2] * e3)
    CM = (c.CM_alpha2 * a2 + c.CM_alpha * a + c.CM_0
          + (c.CM_de + c.k_ec * c.CM_dc) * de
          + c.CM_eta[0] * e1 + c.CM_eta[1] * e2 + c.CM_eta[2] * e3)
    T = qS * CT
    return qbar, qS * CL, qS * CD, T, c.zT * T + qS * c.cbar * CM


def rates(V, h, gamma, alpha, Q, phi, de, e1, e2, e3, c):
    """(36a)–(36e): V̇ [ft/s²], ḣ [ft/s], γ̇, α̇ [rad/s], Q̇ [rad/s²], and
    q̄ [psf]; e1..e3 the modal coordinates acting on the forces."""
    qbar, L, D, T, M = aero(V, h, alpha, phi, de, e1, e2, e3, c)
    sa, ca = np.sin(alpha), np.cos(alpha)
    V_dot = (T * ca - D) / c.m - c.g * np.sin(gamma)              # (36a)
    h_dot = V * np.sin(gamma)                                     # (36b)
    gamma_dot = (L + T * sa) / (c.m * V) - c.g * np.cos(gamma) / V  # (36c)
    alpha_dot = Q - gamma_dot                                     # (36d)
    Q_dot = M / c.Iyy                                             # (36e)
    return V_dot, h_dot, gamma_dot, alpha_dot, Q_dot, qbar


def ahv_rigid_update(t, x, u, c, out=None):
    """Rigid model (36a–e): x = [V, h, γ, α, Q], u = [φ, δe]."""
    dx = rows(x, 5, out)
    dx[0], dx[1], dx[2], dx[3], dx[4], _ = rates(
        x[0], x[1], x[2], x[3], x[4], u[0], u[1], 0.0, 0.0, 0.0, c)
    return dx


def ahv_rigid_output(t, x, u, c, out=None):
    """[V, h, γ, α, Q, γ̇, q̄] of the rigid model."""
    y = rows(x, 7, out)
    _, _, gamma_dot, _, _, qbar = rates(x[0], x[1], x[2], x[3], x[4], u[0],
                                        u[1], 0.0, 0.0, 0.0, c)
    for j in range(5):
        y[j] = x[j]
    y[5] = gamma_dot
    y[6] = qbar
    return y


def ahv_flexible_update(t, x, u, c, out=None):
    """Truth model (36a–f): x = [V, h, γ, α, Q, η1, η̇1, η2, η̇2, η3, η̇3],
    u = [φ, δe, w_V, w_h]; the flexible data are ILLUSTRATIVE."""
    dx = rows(x, 11, out)
    V_dot, h_dot, dx[2], dx[3], dx[4], qbar = rates(
        x[0], x[1], x[2], x[3], x[4], u[0], u[1], x[5], x[7], x[9], c)
    dx[0] = V_dot + u[2]
    dx[1] = h_dot + u[3]
    alpha, de = x[3], u[1]
    for i in range(3):
        N = qbar * (c.n_alpha2[i] * alpha ** 2 + c.n_alpha[i] * alpha
                    + c.n_0[i] + c.n_de[i] * de
                    + c.n_eta[i][0] * x[5] + c.n_eta[i][1] * x[7]
                    + c.n_eta[i][2] * x[9])
        dx[5 + 2 * i] = x[6 + 2 * i]
        dx[6 + 2 * i] = (-2 * c.zeta[i] * c.omega[i] * x[6 + 2 * i]
                         - c.omega[i] ** 2 * x[5 + 2 * i] + N)     # (36f)
    return dx


def ahv_flexible_output(t, x, u, c, out=None):
    """[rigid states, η1, η̇1, …, η̇3, γ̇, q̄] of the truth model."""
    y = rows(x, 13, out)
    _, _, gamma_dot, _, _, qbar = rates(x[0], x[1], x[2], x[3], x[4], u[0],
                                        u[1], x[5], x[7], x[9], c)
    for j in range(11):
        y[j] = x[j]
    y[11] = gamma_dot
    y[12] = qbar
    return y


#: Parameters the equations read (``c.<name>``), in :func:`kernel_parameters`
#: order: constants, coefficients (uncertainty applied), flexible data.
KERNEL_CONSTANTS = ("rho0", "h0", "hs", "S", "cbar", "m", "g", "Iyy", "zT",
                    "k_ec")
#: The aerodynamic and thrust coefficients, after the constants (ΔC
#: applies to these).
KERNEL_COEFFICIENTS = (
    "CL_alpha", "CL_de", "CL_dc", "CL_0",
    "CD_alpha2", "CD_alpha", "CD_de2", "CD_dc2", "CD_de", "CD_dc", "CD_0",
    "CT_phi_a3", "CT_phi_a2", "CT_phi_a1", "CT_phi",
    "CT_3", "CT_2", "CT_1", "CT_0",
    "CM_alpha2", "CM_alpha", "CM_0", "CM_de", "CM_dc")
#: The flexible-mode data (REPRESENTATIVE values, see the model card),
#: after the coefficients; then ``n_eta`` (3x3).
KERNEL_FLEXIBLE = ("CL_eta", "CD_eta", "CT_eta", "CM_eta", "omega", "zeta",
                   "n_alpha2", "n_alpha", "n_0", "n_de")    # then n_eta (3x3)
#: (name, shape[, 'tuple']) of every entry, the fields of the record `c`
#: (the flexible data as tuples of floats, iictrl.backends.elementwise.Record).
KERNEL_FIELDS = (tuple((n, ()) for n in KERNEL_CONSTANTS + KERNEL_COEFFICIENTS)
                 + tuple((n, (3,), "tuple") for n in KERNEL_FLEXIBLE)
                 + (("n_eta", (3, 3), "tuple"),))
_AHVRecord = record_type("ahv", [f[0] for f in KERNEL_FIELDS])
_RECORDS = {}


def ahv_record(p):
    """The parameters of an AHVParameters as the record the equations
    read: floats (arrays over the cases of a batch) by name; cached per
    parameter object."""
    hit = _RECORDS.get(id(p))
    if hit is not None and hit[0] is p:
        return hit[1]
    c = p.coefficients()
    f = p.flexible
    vals = [getattr(p, n) for n in KERNEL_CONSTANTS]
    vals += [c[n] for n in KERNEL_COEFFICIENTS]
    vals += [as_tuple(getattr(f, n)) for n in KERNEL_FLEXIBLE]
    vals.append(as_tuple(np.reshape(f.n_eta, (3, 3))))
    rec = _AHVRecord(*vals)
    if len(_RECORDS) > 16:
        _RECORDS.clear()
    _RECORDS[id(p)] = (p, rec)
    return rec


def ahv_forces(V: ArrayLike, h: ArrayLike, alpha: ArrayLike, phi: ArrayLike,
               delta_e: ArrayLike, p: AHVParameters,
               eta: Sequence = (0.0, 0.0, 0.0)) -> tuple:
    """Dynamic pressure, lift, drag, thrust and pitching moment.

    Parameters
    ----------
    V : float
        Airspeed [ft/s].
    h : float
        Altitude [ft].
    alpha : float
        Angle of attack [rad].
    phi : float
        Fuel equivalence ratio [-].
    delta_e : float
        Elevator deflection [rad].
    p : AHVParameters
        Parameters (uncertainty already applied).
    eta : sequence of 3 float, optional
        Flexible modal coordinates [-] (0: rigid).

    Returns
    -------
    qbar, L, D, T, M : float
        [lbf/ft²], [lbf/ft] (L, D, T) and [lbf·ft/ft] (M).
    """
    e1, e2, e3 = eta
    return aero(V, h, alpha, phi, delta_e, e1, e2, e3, ahv_record(p))


def rigid_rates(x, phi, delta_e, p, eta):
    """The rigid-body rates (36a)–(36e) and the dynamic pressure.

    Parameters
    ----------
    x : sequence of 5 float
        V [ft/s], h [ft], γ [rad], α [rad], Q [rad/s].
    phi, delta_e : float
        Fuel-to-air ratio [-] and elevator [rad].
    p : AHVParameters
    eta : sequence of 3 float
        Modal coordinates acting on the forces (zeros: the rigid model).

    Returns
    -------
    rates : ndarray
        V̇ [ft/s²], ḣ [ft/s], γ̇ [rad/s], α̇ [rad/s], Q̇ [rad/s²].
    qbar : float
        Dynamic pressure [psf].
    """
    V, h, gamma, alpha, Q = x
    e1, e2, e3 = eta
    *r, qbar = rates(V, h, gamma, alpha, Q, phi, delta_e, e1, e2, e3,
                     ahv_record(p))
    return np.array(r), qbar


def _rigid_update(t, x, u, params):
    return ahv_rigid_update(t, x, u, ahv_record(params["ahv"]))


def _rigid_output(t, x, u, params):
    return ahv_rigid_output(t, x, u, ahv_record(params["ahv"]))


@dataclasses.dataclass(frozen=True)
class CoefficientStep:
    """A fault: coefficients multiplied by factors from time `t` on.

    Parameters
    ----------
    t : float
        Onset [s].
    factors : dict
        ``{coefficient name: factor}`` (names of
        :meth:`~iictrl.plants.ahv_params.AHVParameters.coefficient_names`),
        compounded with the run's ΔC; e.g. ``{'CM_de': 0.5, 'CL_de': 0.5}``
        is a 50 % loss of elevator effectiveness.
    """

    t: float
    factors: dict

    def __post_init__(self):
        names = AHVParameters.coefficient_names()
        bad = sorted(set(self.factors) - set(names))
        if bad:
            raise ValueError(f"factors: unknown coefficient(s) {bad}; "
                             f"allowed {names}")
        for k, v in self.factors.items():
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"factors[{k!r}] must be finite and >= 0, "
                                 f"got {v!r}")
        if not np.isfinite(self.t):
            raise ValueError(f"t must be finite [s], got {self.t!r}")

    def after(self, p):
        """`p` with the factors applied (works on batch parameters too);
        cached per parameter object."""
        cache = self.__dict__.setdefault("_cache", {})
        hit = cache.get(id(p))
        if hit is not None and hit[0] is p:
            return hit[1]
        out = _copy.copy(p)
        out.__dict__.pop("_coefficients", None)
        scale = dict(p.scale)
        for k, f in self.factors.items():
            scale[k] = scale.get(k, 1.0) * f
        object.__setattr__(out, "scale", scale)
        cache.clear()
        cache[id(p)] = (p, out)
        return out


def _plant_params(params, t):
    """The AHV parameters in effect at time t (a scheduled fault)."""
    p = params["ahv"]
    fault = params.get("fault")
    if fault is not None and t >= fault.t:
        return fault.after(p)
    return p


def _flex_update(t, x, u, params):
    return ahv_flexible_update(t, x, u, ahv_record(_plant_params(params, t)))


def _flex_output(t, x, u, params):
    return ahv_flexible_output(t, x, u, ahv_record(_plant_params(params, t)))


def kernel_parameters(p):
    """The AHV parameters as the float vector of the numba backend.

    Parameters
    ----------
    p : AHVParameters
        Scalar parameters (not a batch of
        :meth:`~iictrl.plants.ahv_params.AHVParameters.with_uncertainty_batch`).

    Returns
    -------
    ndarray
        The entries of :data:`KERNEL_FIELDS` in order:
        :data:`KERNEL_CONSTANTS` (slug/ft³, ft, ft, ft², ft, slug, ft/s²,
        slug·ft², ft, -), :data:`KERNEL_COEFFICIENTS` (with ΔC), then the
        flexible data of :data:`KERNEL_FLEXIBLE` (3 each) and n_eta row by
        row: 79 values.
    """
    p = _check_params(p)
    rec = ahv_record(p)
    if any(np.ndim(getattr(rec, n)) for n in KERNEL_COEFFICIENTS):
        raise ValueError("params: a batch of AHVParameters (from "
                         "with_uncertainty_batch) has no single kernel "
                         "parameter vector; use one case (take_cases)")
    return np.concatenate([np.ravel(np.asarray(v, float)) for v in rec])


class _AHVKernel:
    """Kernel factory of the AHV plant blocks (picklable)."""

    def __init__(self, flexible):
        self.flexible = flexible

    def __call__(self, params):
        if params.get("fault") is not None:
            return None             # no kernel for a scheduled fault
        if self.flexible:
            update, output = ahv_flexible_update, ahv_flexible_output
        else:
            update, output = ahv_rigid_update, ahv_rigid_output
        return BlockKernel(update, output, kernel_parameters(params["ahv"]),
                           KERNEL_FIELDS)


def _ahv_check(params):
    # run-time overrides: the AHVParameters object checked its own values
    if not isinstance(params["ahv"], AHVParameters):
        raise TypeError(f"ahv must be an AHVParameters, got "
                        f"{type(params['ahv']).__name__}")
    fault = params.get("fault")
    if fault is not None and not isinstance(fault, CoefficientStep):
        raise TypeError(f"fault must be a CoefficientStep or None, got "
                        f"{type(fault).__name__}")


def _check_params(params):
    if params is None:
        return AHVParameters()
    if not isinstance(params, AHVParameters):
        raise TypeError(f"params must be an AHVParameters, got "
                        f"{type(params).__name__}")
    return params


def ahv_rigid(params: AHVParameters | None = None,
              name: str = "ahv") -> Block:
    """Create the rigid control-oriented AHV model (36a–e).

    Parameters
    ----------
    params : AHVParameters, optional
        Default: nominal. Stored as the block's only parameter ``'ahv'``,
        so a run can swap it: ``params={'ahv': p.with_uncertainty('paper')}``.
    name : str, optional
        System name (default ``'ahv'``).

    Returns
    -------
    NonlinearIOSystem

    Notes
    -----
    ======== ================================================================
    Inputs   ``phi`` fuel equivalence ratio [-]; ``delta_e`` elevator [rad]
    Outputs  ``V`` [ft/s], ``h`` [ft], ``gamma`` [rad], ``alpha`` [rad],
             ``Q`` [rad/s]; ``gamma_dot`` [rad/s] (direct feedthrough from
             φ and δe through T and L); ``qbar`` dynamic pressure [lbf/ft²]
    States   ``V``, ``h``, ``gamma``, ``alpha``, ``Q``
    Params   ``ahv`` (AHVParameters)
    ======== ================================================================

    Examples
    --------
    >>> import iictrl
    >>> ahv = iictrl.ahv_rigid()
    >>> ahv.output_labels
    ['V', 'h', 'gamma', 'alpha', 'Q', 'gamma_dot', 'qbar']
    """
    params = _check_params(params)
    return Block(_rigid_update, _rigid_output, inputs=["phi", "delta_e"],
                 outputs=list(RIGID_STATES) + ["gamma_dot", "qbar"],
                 states=list(RIGID_STATES), params={"ahv": params},
                 name=name, batch=True, kernel=_AHVKernel(False),
                 param_check=_ahv_check)


def ahv_flexible(params: AHVParameters | None = None, name: str = "ahv",
                 fault: Mapping | None = None) -> Block:
    """Create the flexible AHV truth model: (36a–f) with η couplings.

    The flexible data are ILLUSTRATIVE (not published; see the model
    card). With every coupling of
    :class:`~iictrl.plants.ahv_params.FlexibleParameters` at zero the rigid
    states evolve exactly as in :func:`ahv_rigid`.

    Parameters
    ----------
    params : AHVParameters, optional
        Default: nominal, with the flexible data calibrated by
        :func:`calibrate_flexible` (static η at the nominal trim = the
        paper's η0). Stored as the block parameter ``'ahv'``.
    name : str, optional
        System name (default ``'ahv'``).
    fault : CoefficientStep, optional
        A scheduled change of coefficients (block parameter ``'fault'``);
        the numba backend has no kernel for it (the numpy paths run it).

    Returns
    -------
    NonlinearIOSystem

    Notes
    -----
    ======== ================================================================
    Inputs   ``phi`` [-], ``delta_e`` [rad]; process noise ``w_V`` added to
             V̇ [ft/s²] and ``w_h`` added to ḣ [ft/s]
    Outputs  the rigid outputs (``V``, ``h``, ``gamma``, ``alpha``, ``Q``,
             ``gamma_dot``, ``qbar``) and ``eta1``, ``eta1_dot``, ...,
             ``eta3_dot`` (modal coordinates [-] and their rates [1/s])
    States   rigid states, then ``eta1``, ``eta1_dot``, ``eta2``,
             ``eta2_dot``, ``eta3``, ``eta3_dot``
    Params   ``ahv`` (AHVParameters)
    ======== ================================================================
    """
    params = calibrate_flexible() if params is None else \
        _check_params(params)
    if fault is not None and not isinstance(fault, CoefficientStep):
        raise TypeError(f"fault must be a CoefficientStep or None, got "
                        f"{type(fault).__name__}")
    states = list(RIGID_STATES) + list(FLEX_STATES)
    outputs = list(RIGID_STATES) + list(FLEX_STATES) + ["gamma_dot", "qbar"]
    return Block(
        _flex_update, _flex_output, inputs=["phi", "delta_e", "w_V", "w_h"],
        outputs=outputs, states=states,
        params={"ahv": params, **({} if fault is None else {"fault": fault})},
        name=name, batch=True, kernel=_AHVKernel(True),
        param_check=_ahv_check)


def calibrate_flexible(params: AHVParameters | None = None,
                       V: float = NOMINAL_TRIM_V, h: float = NOMINAL_TRIM_H,
                       eta0: Sequence[float] = ETA0[0::2]
                       ) -> AHVParameters:
    """Set the constants n_i^0 so that the nominal trim has η = η0.

    The truth model is trimmed with η held at `eta0` (the η couplings act
    on the forces there); then n_i^0 is chosen so that the static
    deflection N_i/ω_i² at that trim equals η0_i. A trim of the calibrated
    truth model then returns η = η0 exactly (tested).

    Parameters
    ----------
    params : AHVParameters, optional
        Nominal parameters (default).
    V, h : float, optional
        Trim condition [ft/s], [ft] (default: the paper's nominal).
    eta0 : sequence of 3 float, optional
        Target static deflection (default: the paper's η0 positions).

    Returns
    -------
    AHVParameters
        With ``flexible.n_0`` set. The call with every default (the nominal
        calibration, which each campaign case asks for) is computed once
        per process; later calls return that same (frozen) object.
    """
    default = (params is None and V == NOMINAL_TRIM_V and h == NOMINAL_TRIM_H
               and np.array_equal(eta0, ETA0[0::2]))
    if default and _CALIBRATED:
        # the nominal calibration (a trim), asked for once per campaign
        # case: made once (AHVParameters are frozen)
        return _CALIBRATED[0]
    params = _check_params(params)
    eta0 = np.asarray(eta0, dtype=float)
    op = trim_rigid_fixed_eta(params, V, h, eta0)
    alpha, delta_e = op["alpha"], op["delta_e"]
    qbar = op["qbar"]
    f = params.flexible
    n0 = tuple(float(f.omega[i] ** 2 * eta0[i] / qbar
                     - (f.n_alpha2[i] * alpha ** 2 + f.n_alpha[i] * alpha
                        + f.n_de[i] * delta_e + np.dot(f.n_eta[i], eta0)))
               for i in range(3))
    out = dataclasses.replace(params, flexible=dataclasses.replace(
        f, n_0=n0))
    if default:
        _CALIBRATED.append(out)
    return out


_CALIBRATED = []        # the nominal calibration, once made


def ahv_actuators(limits: Mapping | None = None,
                  name: str = "actuators") -> Block:
    """Second-order φ and δe actuators with magnitude and rate limits.

    The same constrained second-order form as
    :func:`~iictrl.filters.command_filter` (Farrell), with ζ = 1 so the
    magnitude limits hold.

    Parameters
    ----------
    limits : dict, optional
        ``{'phi': {...}, 'delta_e': {...}}`` with keys ``lower``, ``upper``,
        ``rate``, ``omega_n``, ``zeta``; default :data:`ACTUATOR_LIMITS`
        (φ in [0.05, 1.2], ``|φ̇|`` <= 1 /s, ω_n = 20 rad/s; δe within ±30 deg,
        ``|δ̇e|`` <= 60 deg/s, ω_n = 30 rad/s).
    name : str, optional
        System name.

    Returns
    -------
    NonlinearIOSystem

    Notes
    -----
    ======== ===========================================================
    Inputs   ``phi_c`` [-], ``delta_e_c`` [rad] (commands)
    Outputs  ``phi`` [-], ``phi_dot`` [1/s], ``delta_e`` [rad],
             ``delta_e_dot`` [rad/s] (no direct feedthrough)
    States   the same names as the outputs
    Params   none
    ======== ===========================================================
    """
    lim = {k: dict(v) for k, v in ACTUATOR_LIMITS.items()}
    for key, val in (limits or {}).items():
        if key not in lim:
            raise ValueError(f"limits: unknown actuator {key!r}; allowed "
                             f"{list(lim)}")
        lim[key].update(val)
    keys = ("phi", "delta_e")
    return command_filter(
        ["phi_c", "delta_e_c"],
        omega_n=[lim[k]["omega_n"] for k in keys],
        zeta=[lim[k]["zeta"] for k in keys],
        lower=[lim[k]["lower"] for k in keys],
        upper=[lim[k]["upper"] for k in keys],
        rate=[lim[k]["rate"] for k in keys],
        outputs=["phi", "phi_dot", "delta_e", "delta_e_dot"], name=name)


def trim_rigid_fixed_eta(params, V, h, eta):
    """Level-flight trim with the modal coordinates held at `eta`.

    Used to calibrate the flexible data: solves V̇ = γ̇ = Q̇ = 0 for
    (α, φ, δe) at γ = Q = 0 with the η couplings acting at `eta`.

    Returns
    -------
    dict
        ``alpha`` [rad], ``phi`` [-], ``delta_e`` [rad], ``qbar`` [psf].
    """
    def residual(z):
        alpha, phi, delta_e = z
        rates, _ = rigid_rates([V, h, 0.0, alpha, 0.0], phi, delta_e,
                                params, eta)
        return [rates[0], rates[2], rates[4]]

    sol = so.root(residual, [0.03, 0.2, 0.2], tol=1e-12)
    worst = np.max(np.abs(residual(sol.x)))
    # V̇, γ̇, Q̇ are O(1e-3..10) per unit change of the unknowns here
    if not worst < 1e-10:
        raise TrimError(f"trim with η fixed at {list(eta)} did not "
                        f"converge: residual {worst:.3g}; {sol.message}",
                        residual=worst)
    alpha, phi, delta_e = sol.x
    _, qbar = rigid_rates([V, h, 0.0, alpha, 0.0], phi, delta_e, params,
                           eta)
    return {"alpha": alpha, "phi": phi, "delta_e": delta_e, "qbar": qbar}
