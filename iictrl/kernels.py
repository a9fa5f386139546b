"""Numba kernels of iictrl's blocks, for ``compile_system(sys,
backend='numba')`` (optional extra ``iictrl[fast]``).

Every function here is the same equation as the numpy block it mirrors
(named in its docstring), written with scalars and loops so that numba
compiles it to machine code; :mod:`iictrl.fused` calls them from one
generated right-hand side per interconnection. The tests check each
against its numpy twin at random points (1e-12 relative).

Signatures (all arrays float64, 1-D):

* block kernels ``update(t, x, u, p) -> dx`` and ``output(t, x, u, p) ->
  y``, with `p` the block's parameters packed by the block's kernel
  factory (see :func:`iictrl._ordered.set_kernel`);
* regressor kernels ``phi(s, p) -> array`` and drift kernels ``f(s, p)
  -> float``, with `s` the values of the signals the regressor declares,
  in its declared order;
* the law of :class:`iictrl.backstepping.IIController` is not here: it
  is written once, :func:`iictrl.backstepping.ii_law`, which the numpy
  paths run as it is and the numba backend compiles.

Importing this module requires numba.
"""

import math

import numpy as np
from numba import njit

__all__ = []          # internal: reached through iictrl.fused

_jit = njit(cache=True, nogil=True, error_model="numpy")


# -- linear blocks and command filters ---------------------------------------
@_jit
def _affine(p, a, b, rows, x, u):
    """M x + N u with M = p[a:], N = p[b:] row-major, `rows` rows."""
    n, m = x.shape[0], u.shape[0]
    out = np.empty(rows)
    for i in range(rows):
        acc = 0.0
        for j in range(n):
            acc += p[a + i * n + j] * x[j]
        for j in range(m):
            acc += p[b + i * m + j] * u[j]
        out[i] = acc
    return out


@_jit
def linear_update(t, x, u, p):
    """dx = A x + B u; p = [n, m, ny, A (row-major), B, C, D]."""
    n = int(p[0])
    return _affine(p, 3, 3 + n * n, n, x, u)


@_jit
def linear_output(t, x, u, p):
    """y = C x + D u (same packing as :func:`linear_update`)."""
    n, m, ny = int(p[0]), int(p[1]), int(p[2])
    c = 3 + n * n + n * m
    return _affine(p, c, c + ny * n, ny, x, u)


@_jit
def states_output(t, x, u, p):
    """y = x (filters, actuators, the MDS plant)."""
    return x.copy()


@_jit
def _clip(v, lo, hi):
    # np.minimum(np.maximum(v, lo), hi) with NaN kept (numpy propagates it)
    if v != v:
        return v
    return min(max(v, lo), hi)


@_jit
def farrell_update(t, x, u, p):
    """Constrained command filter, :class:`iictrl.filters._FarrellDynamics`:
    q1' = q2, q2' = 2ζω_n [S_R(ω_n/(2ζ) (S_M(x_cd) − q1)) − q2].
    p = [lower, upper, rate, gain, pole] per channel (5 per channel)."""
    nch = u.shape[0]
    dx = np.empty(2 * nch)
    for c in range(nch):
        lo, hi, rate = p[5 * c], p[5 * c + 1], p[5 * c + 2]
        gain, pole = p[5 * c + 3], p[5 * c + 4]
        x_cd = _clip(u[c], lo, hi)                               # S_M
        rate_cmd = _clip(gain * (x_cd - x[2 * c]), -rate, rate)  # S_R
        dx[2 * c] = x[2 * c + 1]
        dx[2 * c + 1] = pole * (rate_cmd - x[2 * c + 1])
    return dx


@_jit
def converter_output(t, x, u, p):
    """γ_cd = asin(sat((−k_h (h − h_ref) + ḣ_ref)/V)),
    :func:`iictrl.ahv_control.command_converter`; u = [h, V, h_ref,
    h_ref_dot], p = [k_h, sin γ_max]."""
    s = (-p[0] * (u[0] - u[2]) + u[3]) / u[1]
    y = np.empty(1)
    y[0] = math.asin(_clip(s, -p[1], p[1]))
    return y


@_jit
def alpha_protection_output(t, x, u, p):
    """A command limited by the elevator authority left,
    :func:`iictrl.ahv_control.alpha_protection` (u = [α_cd, α, δe]) and
    :func:`iictrl.ahv_control.throttle_protection` (u = [φ_cd, φ, δe]);
    p = [slope, δe_upper, δe_lower]."""
    y = np.empty(1)
    hi = u[1] + (p[1] - u[2]) / p[0]
    lo = u[1] - (u[2] - p[2]) / p[0]
    y[0] = min(max(u[0], lo), hi)
    return y


@_jit
def converter_i_output(t, x, u, p):
    """γ_cd with integral action, :func:`iictrl.ahv_control.command_converter`
    (k_hi > 0); x = [z_h], u = [h, V, h_ref, h_ref_dot], p = [k_h,
    sin γ_max, k_hi]."""
    s = (-p[0] * (u[0] - u[2]) - p[2] * x[0] + u[3]) / u[1]
    y = np.empty(1)
    y[0] = math.asin(_clip(s, -p[1], p[1]))
    return y


@_jit
def converter_i_update(t, x, u, p):
    """ż_h = h − h_ref, held while γ_cd is at a limit the error would push
    further; arguments as :func:`converter_i_output`."""
    e = u[0] - u[2]
    s = (-p[0] * e - p[2] * x[0] + u[3]) / u[1]
    dx = np.empty(1)
    if (s >= p[1] and e < 0.0) or (s <= -p[1] and e > 0.0):
        dx[0] = 0.0
    else:
        dx[0] = e
    return dx


@_jit
def speed_integral_output(t, x, u, p):
    """V_ref,i, the state, :func:`iictrl.ahv_control.speed_integral`;
    x = [V_ref,i], u = [V, V_ref, V̇_ref, φ_cd(, φ_cd,p)], p = [k_Vi/k_V,
    lower, upper]."""
    y = np.empty(1)
    y[0] = x[0]
    return y


@_jit
def speed_integral_update(t, x, u, p):
    """V̇_ref,i = V̇_ref − (k_Vi/k_V)(V − V_ref), the integral term held
    while the throttle command passed on falls short of φ_cd in the
    direction the error pushes; arguments as
    :func:`speed_integral_output`."""
    e = u[0] - u[1]
    limited = u[4] if u.shape[0] > 4 else u[3]
    passed = _clip(limited, p[1], p[2])
    dx = np.empty(1)
    if (passed < u[3] and e < 0.0) or (passed > u[3] and e > 0.0):
        dx[0] = u[2]
    else:
        dx[0] = u[2] - p[0] * e
    return dx


# -- mass-damper-spring ------------------------------------------------------
@_jit
def mds_update(t, x, u, p):
    """Eq. (30), :func:`iictrl.plants.mds.mds_plant`: m ẍ = u + d − k_p x −
    k_v ẋ + Δ; u = [u, Δ], p = [m, k_p, k_v, d]."""
    dx = np.empty(2)
    dx[0] = x[1]
    dx[1] = (u[0] + p[3] - p[1] * x[0] - p[2] * x[1] + u[1]) / p[0]
    return dx


@_jit
def mds_phi1(s, p):
    """φ_1 = [−x1, −x2, 1] of eq. (31); s = [x1, x2]."""
    out = np.empty(3)
    out[0] = -s[0]
    out[1] = -s[1]
    out[2] = 1.0
    return out


# -- air-breathing hypersonic vehicle ----------------------------------------
# The AHV parameter vector: iictrl.plants.ahv.kernel_parameters (10
# constants, 24 coefficients, then the ILLUSTRATIVE flexible data)
_NC = 10
_F = _NC + 24                      # start of the flexible data


@_jit
def _ahv_rates(x, phi, de, eta, p, out):
    """(36a–e) with the forces of :func:`iictrl.plants.ahv.ahv_forces`;
    writes V̇, ḣ, γ̇, α̇, Q̇ into out[:5] and returns q̄."""
    V, h, gamma, alpha = x[0], x[1], x[2], x[3]
    rho0, h0, hs, S, cbar = p[0], p[1], p[2], p[3], p[4]
    m, g, Iyy, zT, k_ec = p[5], p[6], p[7], p[8], p[9]
    c = _NC
    rho = rho0 * math.exp(-(h - h0) / hs)
    qbar = 0.5 * rho * V * V
    qS = qbar * S
    a, a2, a3 = alpha, alpha * alpha, alpha ** 3
    f = _F
    e1, e2, e3 = eta[0], eta[1], eta[2]
    CL = (p[c] * a + (p[c + 1] + k_ec * p[c + 2]) * de + p[c + 3]
          + p[f] * e1 + p[f + 1] * e2 + p[f + 2] * e3)
    CD = (p[c + 4] * a2 + p[c + 5] * a
          + (p[c + 6] + k_ec ** 2 * p[c + 7]) * de * de
          + (p[c + 8] + k_ec * p[c + 9]) * de + p[c + 10]
          + p[f + 3] * e1 + p[f + 4] * e2 + p[f + 5] * e3)
    CT = ((p[c + 11] * a3 + p[c + 12] * a2 + p[c + 13] * a + p[c + 14]) * phi
          + p[c + 15] * a3 + p[c + 16] * a2 + p[c + 17] * a + p[c + 18]
          + p[f + 6] * e1 + p[f + 7] * e2 + p[f + 8] * e3)
    CM = (p[c + 19] * a2 + p[c + 20] * a + p[c + 21]
          + (p[c + 22] + k_ec * p[c + 23]) * de
          + p[f + 9] * e1 + p[f + 10] * e2 + p[f + 11] * e3)
    T = qS * CT
    L = qS * CL
    D = qS * CD
    M = zT * T + qS * cbar * CM
    sa, ca = math.sin(alpha), math.cos(alpha)
    out[0] = (T * ca - D) / m - g * math.sin(gamma)                # (36a)
    out[1] = V * math.sin(gamma)                                   # (36b)
    out[2] = (L + T * sa) / (m * V) - g * math.cos(gamma) / V       # (36c)
    out[3] = x[4] - out[2]                                         # (36d)
    out[4] = M / Iyy                                               # (36e)
    return qbar


@_jit
def _plant_outputs(x, gamma_dot, qbar):
    """The AHV blocks' outputs: their states, then γ̇ and q̄."""
    n = x.shape[0]
    y = np.empty(n + 2)
    y[:n] = x
    y[n] = gamma_dot
    y[n + 1] = qbar
    return y


@_jit
def ahv_rigid_update(t, x, u, p):
    """:func:`iictrl.plants.ahv.ahv_rigid`; u = [φ, δe]."""
    dx = np.empty(5)
    _ahv_rates(x, u[0], u[1], np.zeros(3), p, dx)
    return dx


@_jit
def ahv_rigid_output(t, x, u, p):
    """[V, h, γ, α, Q, γ̇, q̄] of the rigid model."""
    r = np.empty(5)
    qbar = _ahv_rates(x, u[0], u[1], np.zeros(3), p, r)
    return _plant_outputs(x, r[2], qbar)


@_jit
def _modal_coordinates(x):
    """η1, η2, η3 from the truth model's state [rigid, η1, η̇1, …]."""
    eta = np.empty(3)
    for i in range(3):
        eta[i] = x[5 + 2 * i]
    return eta


@_jit
def ahv_flexible_update(t, x, u, p):
    """:func:`iictrl.plants.ahv.ahv_flexible`, (36a–f); u = [φ, δe, w_V,
    w_h]; the flexible data (ILLUSTRATIVE) follow the coefficients in p."""
    dx = np.empty(11)
    eta = _modal_coordinates(x)
    qbar = _ahv_rates(x, u[0], u[1], eta, p, dx)
    dx[0] += u[2]
    dx[1] += u[3]
    alpha, de = x[3], u[1]
    f = _F + 12
    for i in range(3):
        omega, zeta = p[f + i], p[f + 3 + i]
        N = qbar * (p[f + 6 + i] * alpha ** 2 + p[f + 9 + i] * alpha
                    + p[f + 12 + i] + p[f + 15 + i] * de
                    + p[f + 18 + 3 * i] * eta[0]
                    + p[f + 18 + 3 * i + 1] * eta[1]
                    + p[f + 18 + 3 * i + 2] * eta[2])
        dx[5 + 2 * i] = x[6 + 2 * i]
        dx[6 + 2 * i] = (-2 * zeta * omega * x[6 + 2 * i]
                         - omega ** 2 * eta[i] + N)                # (36f)
    return dx


@_jit
def ahv_flexible_output(t, x, u, p):
    """[rigid states, η1, η̇1, …, η̇3, γ̇, q̄] of the truth model."""
    r = np.empty(5)
    qbar = _ahv_rates(x, u[0], u[1], _modal_coordinates(x), p, r)
    return _plant_outputs(x, r[2], qbar)


# regressors of eqs. (37), (44): iictrl.plants.ahv_regressors
@_jit
def ahv_velocity_phi1(s, p):
    """φ_v1; s = [α, δe, q̄], p = [S, m]."""
    a, de = s[0], s[1]
    ca = math.cos(a)
    k = s[2] * p[0] / p[1]
    out = np.empty(9)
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


@_jit
def ahv_velocity_phi2(s, p):
    """φ_v2; s = [α, q̄], p = [S, m]."""
    a = s[0]
    k = s[1] * p[0] * math.cos(a) / p[1]
    out = np.empty(4)
    out[0] = k * a ** 3
    out[1] = k * a ** 2
    out[2] = k * a
    out[3] = k * 1.0
    return out


@_jit
def _fpa_phi1(a, phi, de, qbar, V, S, m):
    sa = math.sin(a)
    k = qbar * S / (m * V)
    out = np.empty(10)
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


@_jit
def ahv_fpa_phi1(s, p):
    """φ_γ1 with the measured δe; s = [α, φ, δe, q̄, V], p = [S, m]."""
    return _fpa_phi1(s[0], s[1], s[2], s[3], s[4], p[0], p[1])


@_jit
def ahv_fpa_phi1_ref(s, p):
    """φ_γ1 with δe held at δe_ref; s = [α, φ, q̄, V], p = [S, m,
    δe_ref]."""
    return _fpa_phi1(s[0], s[1], p[2], s[2], s[3], p[0], p[1])


@_jit
def ahv_fpa_phi2(s, p):
    """φ_γ2; s = [q̄, V], p = [S, m]."""
    out = np.empty(1)
    out[0] = s[0] * p[0] / (p[1] * s[1])
    return out


@_jit
def ahv_pitch_phi1(s, p):
    """φ_q1; s = [α, φ, q̄], p = [S, I_yy, z_T, c̄]."""
    a, phi = s[0], s[1]
    zT, c = p[2], p[3]
    k = s[2] * p[0] / p[1]
    out = np.empty(11)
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


@_jit
def ahv_pitch_phi2(s, p):
    """φ_q2; s = [q̄], p = [S, c̄, I_yy]."""
    out = np.empty(1)
    out[0] = s[0] * p[1] * p[0] / p[2]
    return out


@_jit
def drift_velocity(s, p):
    """−g sin γ of (37); s = [γ], p = [g]."""
    return -p[0] * math.sin(s[0])


@_jit
def drift_flight_path(s, p):
    """−g cos γ / V of (44); s = [γ, V], p = [g]."""
    return -p[0] * math.cos(s[0]) / s[1]


@_jit
def drift_angle_of_attack(s, p):
    """−γ̇ of (44); s = [γ̇]."""
    return -s[0]


@_jit
def all_finite(a):
    """True when every entry is finite."""
    for v in a.flat:
        if not math.isfinite(v):
            return False
    return True
