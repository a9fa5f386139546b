"""Regressors of the paper's AHV design, eqs. (37) and (44).

With the dimensionless thrust T = q̄S[C_Tφ(α) φ + C_T(α)] the rigid model
is linear in its coefficients::

    V̇ = θ_v1ᵀφ_v1 + (θ_v2ᵀφ_v2) φ − g sin γ                  (37)
    γ̇ = θ_γ1ᵀφ_γ1 + (θ_γ2 φ_γ2) α − g cos γ / V              (44)
    Q̇ = θ_q1ᵀφ_q1 + (θ_q2 φ_q2) δe                           (44)

The regressor functions take a mapping of measured signals (``V``,
``alpha``, ``phi``, ``delta_e``, ``qbar``; angles in rad, q̄ in lbf/ft²)
and the known constants m, S, c̄, z_T, I_yy of an
:class:`~iictrl.plants.ahv_params.AHVParameters`. Parameter names carry a
loop prefix (``v_``, ``g_``, ``q_``) so that the estimates of the three
loops stay distinct signals in one closed loop. Entries with a canard term
are effective coefficients: C_D^δe² + k_ec² C_D^δc², C_D^δe + k_ec C_D^δc,
C_L^δe + k_ec C_L^δc, C_M^δe + k_ec C_M^δc.
"""

import numpy as np

from .._ordered import RegressorKernel

__all__ = ["THETA_V1", "THETA_V2", "THETA_G1", "THETA_G2", "THETA_Q1",
           "THETA_Q2", "true_theta", "VelocityRegressors",
           "FlightPathRegressors", "PitchRegressors"]

_CT_PHI = ("CT_phi_a3", "CT_phi_a2", "CT_phi_a1", "CT_phi")
_CT = ("CT_3", "CT_2", "CT_1", "CT_0")

#: θ_v1 (9 entries) and θ_v2 (4) of eq. (37).
THETA_V1 = tuple("v_" + n for n in _CT + ("CD_alpha2", "CD_alpha",
                                          "CD_de2", "CD_de", "CD_0"))
THETA_V2 = tuple("v_" + n for n in _CT_PHI)
#: θ_γ1 (10) and θ_γ2 (1) of eq. (44).
THETA_G1 = tuple("g_" + n for n in ("CL_de", "CL_0") + _CT_PHI + _CT)
THETA_G2 = ("g_CL_alpha",)
#: θ_q1 (11) and θ_q2 (1) of eq. (44).
THETA_Q1 = tuple("q_" + n for n in _CT_PHI + _CT + ("CM_alpha2",
                                                     "CM_alpha", "CM_0"))
THETA_Q2 = ("q_CM_de",)


def true_theta(params):
    """True values of every θ entry, by prefixed name.

    Parameters
    ----------
    params : AHVParameters
        With uncertainty applied (the truth the controller does not know).

    Returns
    -------
    dict
        ``{name: value}`` for the names in THETA_V1 … THETA_Q2.
    """
    c = params.coefficients()
    k = params.k_ec
    eff = dict(c)
    eff["CD_de2"] = c["CD_de2"] + k ** 2 * c["CD_dc2"]
    eff["CD_de"] = c["CD_de"] + k * c["CD_dc"]
    eff["CL_de"] = c["CL_de"] + k * c["CL_dc"]
    eff["CM_de"] = c["CM_de"] + k * c["CM_dc"]
    names = THETA_V1 + THETA_V2 + THETA_G1 + THETA_G2 + THETA_Q1 + THETA_Q2
    return {n: float(eff[n[2:]]) for n in names}


def _stack(*entries):
    """Regressor entries as one array: (k,) for scalar signals, (k, N)
    when the signals are arrays over N cases (constants broadcast)."""
    try:
        # all scalars, or all arrays over the same cases: the fast path
        return np.array(entries, dtype=float)
    except ValueError:            # constants mixed with per-case arrays
        return np.stack(np.broadcast_arrays(*entries))


class _Known:
    """Known constants of the regressors (picklable callable base)."""

    def __init__(self, params):
        self.m = params.m
        self.S = params.S
        self.cbar = params.cbar
        self.zT = params.zT
        self.Iyy = params.Iyy


class VelocityRegressors(_Known):
    """φ_v1(s) and φ_v2(s) of eq. (37): ``phi1(s)``, ``phi2(s)``."""

    def _iictrl_kernel(self, name):
        from .. import kernels
        signals = {"phi1": ("alpha", "delta_e", "qbar"),
                   "phi2": ("alpha", "qbar")}[name]
        return RegressorKernel(getattr(kernels, f"ahv_velocity_{name}"),
                               signals, (self.S, self.m))

    def phi1(self, s):
        a, de = s["alpha"], s["delta_e"]
        ca = np.cos(a)
        k = s["qbar"] * self.S / self.m
        return k * _stack(a ** 3 * ca, a ** 2 * ca, a * ca, ca, -a ** 2,
                          -a, -de ** 2, -de, -1.0)

    def phi2(self, s):
        a = s["alpha"]
        k = s["qbar"] * self.S * np.cos(a) / self.m
        return k * _stack(a ** 3, a ** 2, a, 1.0)


class FlightPathRegressors(_Known):
    """φ_γ1(s) and φ_γ2(s) of eq. (44).

    Parameters
    ----------
    params : AHVParameters
        Known constants.
    delta_e_ref : None, float or str, optional
        Where the elevator-lift entry of φ_γ1 takes its deflection (see
        :func:`iictrl.ahv_control.altitude_model`): None, the measured
        ``delta_e`` (the paper's (44)); a float, that constant [rad]; a
        str, the measured signal of that name [rad] (for example the
        low-passed elevator ``delta_e_lp`` of
        :func:`iictrl.ahv_control.elevator_lowpass`). The difference
        C_L^δe q̄S/(mV)·(δe − δe_ref) is then non-parametric uncertainty.
    """

    def __init__(self, params, delta_e_ref=None):
        super().__init__(params)
        if delta_e_ref is None or isinstance(delta_e_ref, str):
            self.delta_e_ref = delta_e_ref
        else:
            self.delta_e_ref = float(delta_e_ref)

    @property
    def delta_e_signal(self):
        """Name of the measured signal that φ_γ1 reads for δe, or None
        when the entry is frozen at a constant."""
        if self.delta_e_ref is None:
            return "delta_e"
        return self.delta_e_ref if isinstance(self.delta_e_ref, str) \
            else None

    def phi1(self, s):
        a, phi = s["alpha"], s["phi"]
        name = self.delta_e_signal
        de = self.delta_e_ref if name is None else s[name]
        sa = np.sin(a)
        k = s["qbar"] * self.S / (self.m * s["V"])
        return k * _stack(de, 1.0, a ** 3 * phi * sa, a ** 2 * phi * sa,
                          a * phi * sa, phi * sa, a ** 3 * sa,
                          a ** 2 * sa, a * sa, sa)

    def phi2(self, s):
        return _stack(s["qbar"] * self.S / (self.m * s["V"]))

    def _iictrl_kernel(self, name):
        from .. import kernels
        if name == "phi2":
            return RegressorKernel(kernels.ahv_fpa_phi2,
                                   ("qbar", "V"), (self.S, self.m))
        signal = self.delta_e_signal
        if signal is not None:
            return RegressorKernel(
                kernels.ahv_fpa_phi1,
                ("alpha", "phi", signal, "qbar", "V"), (self.S, self.m))
        return RegressorKernel(kernels.ahv_fpa_phi1_ref,
                               ("alpha", "phi", "qbar", "V"),
                               (self.S, self.m, self.delta_e_ref))


class PitchRegressors(_Known):
    """φ_q1(s) and φ_q2(s) of eq. (44)."""

    def phi1(self, s):
        a, phi = s["alpha"], s["phi"]
        zT, c = self.zT, self.cbar
        k = s["qbar"] * self.S / self.Iyy
        return k * _stack(zT * phi * a ** 3, zT * phi * a ** 2,
                          zT * phi * a, zT * phi, zT * a ** 3,
                          zT * a ** 2, zT * a, zT, c * a ** 2, c * a, c)

    def phi2(self, s):
        return _stack(s["qbar"] * self.cbar * self.S / self.Iyy)

    def _iictrl_kernel(self, name):
        from .. import kernels
        if name == "phi1":
            return RegressorKernel(kernels.ahv_pitch_phi1,
                                   ("alpha", "phi", "qbar"),
                                   (self.S, self.Iyy, self.zT, self.cbar))
        return RegressorKernel(kernels.ahv_pitch_phi2, ("qbar",),
                               (self.S, self.cbar, self.Iyy))
