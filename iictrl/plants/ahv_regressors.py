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

from ..backends.elementwise import Record, SignalFunctions, rows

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


# -- the regressors, written once ---------------------------------------------
# Elementwise over cases (iictrl.backends.elementwise): `s` holds the signals a
# regressor declares as rows (floats for one case, arrays over the cases of
# a batch), `p` the known constants by name, `out` (optional) the buffer to
# write the regressor into; the numba backend compiles the same functions.

def velocity_phi1(s, p, out=None):
    """φ_v1 of (37); s = [α [rad], δe [rad], q̄ [psf]], p: S, m."""
    a, de = s[0], s[1]
    ca = np.cos(a)
    k = s[2] * p.S / p.m
    out = rows(s, 9, out)
    out[0] = k * (a ** 3 * ca)
    out[1] = k * (a ** 2 * ca)
    out[2] = k * (a * ca)
    out[3] = k * ca
    out[4] = k * (-a ** 2)
    out[5] = k * (-a)
    out[6] = k * (-de ** 2)
    out[7] = k * (-de)
    out[8] = k * (-1.0)
    return out


def velocity_phi2(s, p, out=None):
    """φ_v2 of (37); s = [α [rad], q̄ [psf]], p: S, m."""
    a = s[0]
    k = s[1] * p.S * np.cos(a) / p.m
    out = rows(s, 4, out)
    out[0] = k * a ** 3
    out[1] = k * a ** 2
    out[2] = k * a
    out[3] = k * 1.0
    return out


def _fpa_phi1(a, phi, de, qbar, V, p, out):
    sa = np.sin(a)
    k = qbar * p.S / (p.m * V)
    out[0] = k * de
    out[1] = k * 1.0
    out[2] = k * (a ** 3 * phi * sa)
    out[3] = k * (a ** 2 * phi * sa)
    out[4] = k * (a * phi * sa)
    out[5] = k * (phi * sa)
    out[6] = k * (a ** 3 * sa)
    out[7] = k * (a ** 2 * sa)
    out[8] = k * (a * sa)
    out[9] = k * sa
    return out


def flight_path_phi1(s, p, out=None):
    """φ_γ1 of (44) with a measured δe; s = [α, φ, δe, q̄, V]."""
    return _fpa_phi1(s[0], s[1], s[2], s[3], s[4], p, rows(s, 10, out))


def flight_path_phi1_ref(s, p, out=None):
    """φ_γ1 of (44) with δe held at p.delta_e_ref [rad]; s = [α, φ, q̄,
    V]."""
    return _fpa_phi1(s[0], s[1], p.delta_e_ref, s[2], s[3], p,
                     rows(s, 10, out))


def flight_path_phi2(s, p, out=None):
    """φ_γ2 of (44); s = [q̄ [psf], V [ft/s]]."""
    out = rows(s, 1, out)
    out[0] = s[0] * p.S / (p.m * s[1])
    return out


def pitch_phi1(s, p, out=None):
    """φ_q1 of (44); s = [α [rad], φ [-], q̄ [psf]], p: S, Iyy, zT, cbar."""
    a, phi = s[0], s[1]
    zT, c = p.zT, p.cbar
    k = s[2] * p.S / p.Iyy
    out = rows(s, 11, out)
    out[0] = k * (zT * phi * a ** 3)
    out[1] = k * (zT * phi * a ** 2)
    out[2] = k * (zT * phi * a)
    out[3] = k * (zT * phi)
    out[4] = k * (zT * a ** 3)
    out[5] = k * (zT * a ** 2)
    out[6] = k * (zT * a)
    out[7] = k * zT
    out[8] = k * (c * a ** 2)
    out[9] = k * (c * a)
    out[10] = k * c
    return out


def pitch_phi2(s, p, out=None):
    """φ_q2 of (44); s = [q̄ [psf]], p: S, cbar, Iyy."""
    out = rows(s, 1, out)
    out[0] = s[0] * p.cbar * p.S / p.Iyy
    return out


class _Known(SignalFunctions):
    """Known constants of the regressors and the calls of the functions
    above (picklable callable base): ``phi1(s)``, ``phi2(s)`` take the
    signal mapping of the builder."""

    def __init__(self, params, **extra):
        self.m = params.m
        self.S = params.S
        self.cbar = params.cbar
        self.zT = params.zT
        self.Iyy = params.Iyy
        self.record = Record("ahv_known", S=self.S, m=self.m, cbar=self.cbar,
                             zT=self.zT, Iyy=self.Iyy, **extra)

    def phi1(self, s):
        return self.call("phi1", s)

    def phi2(self, s):
        return self.call("phi2", s)


class VelocityRegressors(_Known):
    """φ_v1(s) and φ_v2(s) of eq. (37): ``phi1(s)``, ``phi2(s)``.

    Parameters
    ----------
    params : AHVParameters
        Known constants.
    delta_e_signal : str, optional
        The measured signal [rad] at which the elevator-drag entries of
        φ_v1 (−δe², −δe) take the deflection: ``'delta_e'`` (default,
        the paper's (37)) or, for example, the low-passed elevator
        ``'delta_e_lp'`` of
        :func:`iictrl.studies.ahv_control.elevator_lowpass`. The
        difference then acts as non-parametric uncertainty on V̇.
    """

    def __init__(self, params, delta_e_signal="delta_e"):
        if not isinstance(delta_e_signal, str) or not delta_e_signal:
            raise ValueError(f"delta_e_signal must be a signal name, got "
                             f"{delta_e_signal!r}")
        self.delta_e_signal = delta_e_signal
        super().__init__(params)

    def kernel_of(self, name):
        return {"phi1": (velocity_phi1,
                         ("alpha", self.delta_e_signal, "qbar")),
                "phi2": (velocity_phi2, ("alpha", "qbar"))}[name]


class FlightPathRegressors(_Known):
    """φ_γ1(s) and φ_γ2(s) of eq. (44).

    Parameters
    ----------
    params : AHVParameters
        Known constants.
    delta_e_ref : None, float or str, optional
        Where the elevator-lift entry of φ_γ1 takes its deflection (see
        :func:`iictrl.studies.ahv_control.altitude_model`): None, the measured
        ``delta_e`` (the paper's (44)); a float, that constant [rad]; a
        str, the measured signal of that name [rad] (for example the
        low-passed elevator ``delta_e_lp`` of
        :func:`iictrl.studies.ahv_control.elevator_lowpass`). The difference
        C_L^δe q̄S/(mV)·(δe − δe_ref) is then non-parametric uncertainty.
    """

    def __init__(self, params, delta_e_ref=None):
        if delta_e_ref is None or isinstance(delta_e_ref, str):
            self.delta_e_ref = delta_e_ref
        else:
            self.delta_e_ref = float(delta_e_ref)
        super().__init__(params, delta_e_ref=(
            self.delta_e_ref if isinstance(self.delta_e_ref, float)
            else 0.0))

    @property
    def delta_e_signal(self):
        """Name of the measured signal that φ_γ1 reads for δe, or None
        when the entry is frozen at a constant."""
        if self.delta_e_ref is None:
            return "delta_e"
        return self.delta_e_ref if isinstance(self.delta_e_ref, str) \
            else None

    def kernel_of(self, name):
        if name == "phi2":
            return flight_path_phi2, ("qbar", "V")
        signal = self.delta_e_signal
        if signal is not None:
            return flight_path_phi1, ("alpha", "phi", signal, "qbar", "V")
        return flight_path_phi1_ref, ("alpha", "phi", "qbar", "V")


class PitchRegressors(_Known):
    """φ_q1(s) and φ_q2(s) of eq. (44)."""

    def kernel_of(self, name):
        return {"phi1": (pitch_phi1, ("alpha", "phi", "qbar")),
                "phi2": (pitch_phi2, ("qbar",))}[name]
