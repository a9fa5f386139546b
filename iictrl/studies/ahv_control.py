"""The paper's AHV flight controller (§4.2, eqs. (37)–(62), Fig. 4).

Both loops are built with the generic builder
:func:`~iictrl.backstepping.ii_controller` (no second copy of the law):

* velocity loop (37)–(43): one step, state V, input φ, regressors φ_v1 (9)
  and φ_v2 (4), known drift −g sin γ;
* altitude loop (44)–(62): a command converter h → γ_c, then three steps
  γ → α → Q → δe; the middle step has known dynamics α̇ = Q − γ̇ (drift −γ̇
  from the measured γ̇, ĝ = 1).

Two blocks of the project's design sit beside the paper's
(:class:`~iictrl.studies.ahv.AHVSettings`): :func:`elevator_lowpass`, the
measured δe at which the γ step evaluates the elevator lift, and
:func:`alpha_protection`, a limit on the α command from the elevator
authority left.

Parameter names carry a loop prefix (``v_``, ``g_``, ``q_``), see
:mod:`iictrl.plants.ahv_regressors`.
"""

import numpy as np
import control as ct

from .. import _validate as v
from ..backends.elementwise import Record, SignalFunctions, clip, rows
from ..backends.ordered import Block, BlockKernel
from ..backstepping import StrictFeedbackModel, StrictFeedbackStep
from ..plants import ahv_regressors as R

__all__ = ["velocity_model", "altitude_model", "command_converter",
           "speed_integral", "elevator_lowpass", "alpha_protection",
           "throttle_protection", "gains_from_scales"]


def drift_velocity(s, p):
    """−g sin γ of (37) [ft/s²]; s = [γ [rad]], p: ``g`` [ft/s²]."""
    return -p.g * np.sin(s[0])


def drift_flight_path(s, p):
    """−g cos γ / V of (44) [rad/s]; s = [γ [rad], V [ft/s]]."""
    return -p.g * np.cos(s[0]) / s[1]


def drift_angle_of_attack(s, p):
    """−γ̇ of (44) [rad/s]; s = [γ̇ [rad/s]]."""
    return -s[0]


class _Drift(SignalFunctions):
    """Known drift terms (picklable): the functions above, called with the
    measured signals (floats, or arrays over the cases of a batch)."""

    _KERNELS = {"velocity": (drift_velocity, ("gamma",)),
                "flight_path": (drift_flight_path, ("gamma", "V")),
                "angle_of_attack": (drift_angle_of_attack, ("gamma_dot",))}

    def __init__(self, g):
        self.g = g
        self.record = Record("drift", g=g)

    def kernel_of(self, name):
        return self._KERNELS[name]

    def velocity(self, s):
        # V̇ = θ_v1ᵀφ_v1 + θ_v2ᵀφ_v2 φ − g sin γ      (37)
        return self.call("velocity", s)

    def flight_path(self, s):
        # γ̇ = θ_γ1ᵀφ_γ1 + θ_γ2 φ_γ2 α − g cos γ / V   (44)
        return self.call("flight_path", s)

    def angle_of_attack(self, s):
        # α̇ = Q − γ̇                                  (44)
        return self.call("angle_of_attack", s)


def velocity_model(params, delta_e_signal="delta_e"):
    """Strict-feedback description of the velocity subsystem (37).

    Parameters
    ----------
    params : AHVParameters
        Gives the known constants m, S, g (not the coefficients).
    delta_e_signal : str, optional
        Where the elevator-drag entries of φ_v1 take the deflection: the
        measured ``'delta_e'`` (default, the paper's (37)) or another
        measured signal [rad], for example ``'delta_e_lp'`` of
        :func:`elevator_lowpass`; the remainder of the drag acts as
        non-parametric uncertainty on V̇.

    Returns
    -------
    StrictFeedbackModel
        One step, state ``V`` [ft/s], input ``phi`` (desired ``phi_cd``,
        filtered ``phi_c``, applied ``phi`` = actuator output).
    """
    reg = R.VelocityRegressors(params, delta_e_signal)
    drift = _Drift(params.g)
    step = StrictFeedbackStep(
        state="V", theta1=R.THETA_V1, phi1=reg.phi1, theta2=R.THETA_V2,
        phi2=reg.phi2, drift=drift.velocity,
        signals=("alpha", delta_e_signal, "qbar", "gamma"))
    return StrictFeedbackModel(steps=[step], input="phi", applied="phi",
                               vectorized=True)


def altitude_model(params, delta_e_ref=None):
    """Strict-feedback description of the γ → α → Q chain (44).

    Parameters
    ----------
    params : AHVParameters
        Gives the known constants m, S, c̄, z_T, I_yy, g.
    delta_e_ref : None, float or str, optional
        Where the elevator lift C_L^δe δe of φ_γ1 takes its deflection.
        None uses the measured δe, as in the paper's (44); then the chain
        γ → α → Q → δe inverts the non-minimum-phase zero of γ/δe (lift
        from δe acts on γ̇ directly): with the gains of the earlier
        designs the loop had a fast unstable real pole (+16 to +19 1/s,
        exact parameters, adaptation off), with today's it has none
        (docs/ahv-study.md, deviation 1). A float [rad] freezes the entry at
        that deflection (the trim δe); a str names a measured signal, for
        example ``'delta_e_lp'``, the elevator seen through the low-pass
        :func:`elevator_lowpass`, whose bandwidth is kept below the zero.
        The remainder C_L^δe q̄S/(mV)(δe − δe_ref) acts as non-parametric
        uncertainty Δ_γ.

    Returns
    -------
    StrictFeedbackModel
        Steps ``gamma`` [rad], ``alpha`` [rad] (known dynamics,
        parameter ``a_g`` = 1 known), ``Q`` [rad/s]; input ``delta_e``
        (desired ``delta_e_cd``, filtered ``delta_e_c``, applied
        ``delta_e`` = actuator output).
    """
    fpa = R.FlightPathRegressors(params, delta_e_ref)
    pitch = R.PitchRegressors(params)
    drift = _Drift(params.g)
    steps = [
        StrictFeedbackStep(state="gamma", theta1=R.THETA_G1, phi1=fpa.phi1,
                           theta2=R.THETA_G2, phi2=fpa.phi2,
                           drift=drift.flight_path,
                           signals=("V", "phi", "qbar")
                           + ((fpa.delta_e_signal,)
                              if fpa.delta_e_signal else ())),
        StrictFeedbackStep(state="alpha", theta2=("a_g",), known={"a_g": 1.0},
                           drift=drift.angle_of_attack,
                           signals=("gamma_dot",)),
        StrictFeedbackStep(state="Q", theta1=R.THETA_Q1, phi1=pitch.phi1,
                           theta2=R.THETA_Q2, phi2=pitch.phi2,
                           signals=("phi", "qbar")),
    ]
    return StrictFeedbackModel(steps=steps, input="delta_e",
                               applied="delta_e", vectorized=True)


def _converter_arg(x, u, p):
    """(−k_h (h − h_ref) − k_hi z_h + ḣ_ref)/V [-]; u = [h, V, h_ref,
    ḣ_ref], x = [z_h] or no state."""
    s = -p.k_h * (u[0] - u[2]) + u[3]
    if x.shape[0] > 0:
        s = s - p.k_hi * x[0]
    return s / u[1]


def converter_output(t, x, u, p, out=None):
    """γ_cd = asin(sat(arg)) [rad], |γ_cd| <= γ_max; p: ``k_h`` [1/s],
    ``k_hi`` [1/s²], ``sin_max`` = sin γ_max (the one definition, every
    backend; elementwise over cases)."""
    y = rows(u, 1, out)
    y[0] = np.arcsin(clip(_converter_arg(x, u, p), -p.sin_max, p.sin_max))
    return y


def converter_update(t, x, u, p, out=None):
    """ż_h = h − h_ref [ft], held at 0 while γ_cd is at a limit that the
    error would push further (conditional integration: no wind-up)."""
    e = u[0] - u[2]
    s = _converter_arg(x, u, p)
    held = ((s >= p.sin_max) & (e < 0.0)) | ((s <= -p.sin_max) & (e > 0.0))
    dx = rows(x, 1, out)
    dx[0] = e - e * held                      # 0 (not −0) while held
    return dx


class _Converter:
    def __init__(self, k_h, gamma_max, k_hi=0.0):
        self.k_h = k_h
        self.k_hi = k_hi
        self.sin_max = np.sin(gamma_max)
        self.record = Record("converter", k_h=k_h, k_hi=k_hi,
                             sin_max=self.sin_max)

    def __call__(self, t, x, u, params):
        # documented limit |γ_c| <= γ_max (asin needs |s| <= 1 anyway)
        return converter_output(t, x, u, self.record.value)

    def update(self, t, x, u, params):
        """ż_h, :func:`converter_update`."""
        return converter_update(t, x, u, self.record.value)

    def kernel(self, params=None):
        """Numba kernels (:mod:`iictrl.backends.fused`): the same functions."""
        return BlockKernel(converter_update if self.k_hi else None,
                           converter_output, self.record.packed,
                           self.record.fields)


def command_converter(k_h, gamma_max, k_hi=0.0, name="converter"):
    """Altitude-to-flight-path-angle command converter.

    γ_cd = asin(sat((−k_h (h − h_ref) − k_hi z_h + ḣ_ref)/V)), where sat
    limits the argument to ±sin γ_max, so |γ_cd| <= γ_max (a documented
    saturation, like a command filter's magnitude limit). With integral
    action (k_hi > 0), ż_h = h − h_ref, held while γ_cd is at a limit the
    error would push further (conditional integration); it removes the
    steady altitude error that a steady γ error leaves behind the
    proportional term (V γ̃ / k_h, e.g. the σ-law's equilibrium).

    Parameters
    ----------
    k_h : float
        Altitude error gain [1/s], > 0.
    gamma_max : float
        Flight-path-angle command limit [rad], in (0, π/2).
    k_hi : float, optional
        Integral gain on the altitude error [1/s²], >= 0 (default 0: the
        static converter of the paper's structure).
    name : str, optional

    Returns
    -------
    NonlinearIOSystem
        Inputs ``h`` [ft], ``V`` [ft/s], ``h_ref`` [ft], ``h_ref_dot``
        [ft/s]; output ``gamma_cd`` [rad]; no params. No states when
        k_hi = 0; else the state ``z_h`` [ft·s], ∫(h − h_ref) dt.
    """
    k_h = float(v.positive(k_h, "k_h"))
    gamma_max = v.real_scalar(gamma_max, "gamma_max", low=0, high=np.pi / 2,
                              low_open=True, high_open=True)
    k_hi = v.real_scalar(k_hi, "k_hi [1/s²]", low=0)
    conv = _Converter(k_h, gamma_max, k_hi)
    inputs = ["h", "V", "h_ref", "h_ref_dot"]
    states = {"states": ["z_h"]} if k_hi else {}      # no state when k_hi = 0
    return Block(conv.update if k_hi else None, conv, inputs=inputs,
                 outputs=["gamma_cd"], name=name, batch=True,
                 kernel=conv.kernel, **states)


def speed_integral_update(t, x, u, p, out=None):
    """V̇_ref,i = V̇_ref − (k_Vi/k_V)(V − V_ref) [ft/s²], the integral term
    held while the throttle command passed on falls short of φ_cd in the
    direction the error pushes (conditional integration); x = [V_ref,i],
    u = [V, V_ref, V̇_ref, φ_cd(, φ_cd,p)], p: ``shift`` = k_Vi/k_V
    [1/s], ``lower``, ``upper`` [-] (the one definition, every backend;
    elementwise over cases)."""
    e = u[0] - u[1]
    limited = u[4] if u.shape[0] > 4 else u[3]
    passed = clip(limited, p.lower, p.upper)
    held = ((passed < u[3]) & (e < 0.0)) | ((passed > u[3]) & (e > 0.0))
    dx = rows(x, 1, out)
    dx[0] = u[2] - p.shift * (e - e * held)
    return dx


class _SpeedIntegral:
    """V̇_ref,i of :func:`speed_integral_update` (picklable)."""

    def __init__(self, k_Vi, k_V, lower, upper):
        self.shift = k_Vi / k_V
        self.lower, self.upper = lower, upper
        self.record = Record("speed_integral", shift=self.shift,
                             lower=lower, upper=upper)

    def output(self, t, x, u, params):
        return x[:1]

    def update(self, t, x, u, params):
        """V̇_ref,i; u = [V, V_ref, V_ref_dot, φ_cd(, φ_cd,p)]."""
        return speed_integral_update(t, x, u, self.record.value)

    def kernel(self, params=None):
        """Numba kernels (:mod:`iictrl.backends.fused`): the same function; the
        output is the state."""
        return BlockKernel(speed_integral_update, None, self.record.packed,
                           self.record.fields)


def speed_integral(k_Vi, k_V, lower, upper, limited="phi_cdp",
                   name="speed_integral"):
    """Integral action for the speed step: a shifted speed reference.

    The speed step tracks V_ref,i = V_ref − (k_Vi/k_V) z_V, where
    z_V = ∫(V − V_ref) dt, so that its command law
    V̇_cmd = −k_V (V − V_ref,i) + V̇_ref = −k_V (V − V_ref) − k_Vi z_V + V̇_ref
    is a PI law on the speed error. It removes the steady speed error that
    the σ-law's equilibrium leaves behind the proportional term (the
    leakage holds the estimates off the values that would null it).

    The block's state is V_ref,i itself,
    V̇_ref,i = V̇_ref − (k_Vi/k_V) ż_V, started at V_ref; its output is
    its state, so it has no direct feedthrough and the throttle command
    can steer the hold without an algebraic loop. The reference
    derivative passed to the step stays V̇_ref (the shift moves on the
    integrator's slow time scale).

    ż_V = V − V_ref is held at 0 while the throttle command falls short of
    what the speed step asks for in the direction the error pushes
    (conditional integration, no wind-up): while
    min(max(φ_cd,p, lower), upper) < φ_cd with V < V_ref, or > φ_cd with
    V > V_ref, where φ_cd,p is the command after the throttle protection
    and [lower, upper] the φ command filter's magnitude limits.

    Parameters
    ----------
    k_Vi : float
        Integral gain on the speed error [1/s²], > 0.
    k_V : float
        The speed step's gain [1/s], > 0 (the reference moves by
        k_Vi/k_V [1/s] times the integral).
    lower, upper : float
        Magnitude limits of the φ command filter [-], lower < upper.
    limited : str, optional
        The throttle command after any protection, as the φ filter
        receives it (default ``'phi_cdp'``; ``'phi_cd'`` without a
        protection).
    name : str, optional

    Returns
    -------
    NonlinearIOSystem
        Inputs ``V`` [ft/s], ``V_ref`` [ft/s], ``V_ref_dot`` [ft/s²],
        ``phi_cd`` [-] and, unless it is ``'phi_cd'``, `limited` [-];
        output and state ``V_refi`` [ft/s] (start it at V_ref: then
        z_V = 0); no params.
    """
    k_Vi = float(v.positive(k_Vi, "k_Vi [1/s²]"))
    k_V = float(v.positive(k_V, "k_V [1/s]"))
    upper = v.real_scalar(upper, "upper [-]")
    lower = v.real_scalar(lower, "lower [-]", high=upper, high_open=True)
    blk = _SpeedIntegral(k_Vi, k_V, lower, upper)
    inputs = ["V", "V_ref", "V_ref_dot", "phi_cd"] + (
        [] if limited == "phi_cd"
        else [v.signal_names(limited, "limited", 1)[0]])
    return Block(blk.update, blk.output, inputs=inputs, outputs=["V_refi"],
                 states=["V_refi"], name=name, feedthrough=False, batch=True,
                 kernel=blk.kernel)


def elevator_lowpass(omega, name="elevator_lowpass"):
    """First-order low-pass of the measured elevator deflection.

    δe_lp' = ω (δe − δe_lp): the deflection at which the altitude
    controller evaluates the elevator lift of φ_γ1
    (``altitude_model(params, delta_e_ref='delta_e_lp')``). With ω well
    below the non-minimum-phase zero of γ/δe (about 3.6 1/s at the
    nominal trim) the γ step does not invert that zero, while in steady
    flight the lift model uses the deflection the vehicle actually
    trims at, not the nominal model's trim.

    Parameters
    ----------
    omega : float
        Bandwidth [rad/s], > 0.
    name : str, optional

    Returns
    -------
    StateSpace
        Input ``delta_e`` [rad], output and state ``delta_e_lp`` [rad].
        At rest, δe_lp = δe.
    """
    omega = float(v.positive(omega, "omega [rad/s]"))
    return ct.ss([[-omega]], [[omega]], [[1.0]], [[0.0]],
                 inputs=["delta_e"], outputs=["delta_e_lp"],
                 states=["delta_e_lp"], name=name)


def authority_limit_output(t, x, u, p, out=None):
    """A command limited by the elevator authority left: u = [command,
    x, δe], output min(max(command, x − (δe − lower)/slope), x + (upper −
    δe)/slope); p: ``slope`` = ∂δe_trim/∂x, ``upper``, ``lower`` [rad]
    (the one definition, every backend; elementwise over cases)."""
    y = rows(u, 1, out)
    hi = u[1] + (p.upper - u[2]) / p.slope
    lo = u[1] - (u[2] - p.lower) / p.slope
    y[0] = clip(u[0], lo, hi)
    return y


class _AuthorityLimit:
    """cmd limited to x − (δe − lower)/s … x + (upper − δe)/s, where s is
    ∂δe_trim/∂x (shared by the α and the throttle protection)."""

    def __init__(self, slope, upper, lower):
        self.slope, self.upper, self.lower = slope, upper, lower
        self.record = Record("authority", slope=slope, upper=upper,
                             lower=lower)

    def __call__(self, t, x, u, params):
        return authority_limit_output(t, x, u, self.record.value)

    def kernel(self, params=None):
        """Numba kernel (:mod:`iictrl.backends.fused`): the same function."""
        return BlockKernel(None, authority_limit_output, self.record.packed,
                           self.record.fields)


def _authority_limit(signal, slope, slope_name, delta_e_upper,
                     delta_e_lower, deflection, name):
    """The block of :class:`_AuthorityLimit` on `signal`: inputs
    ``<signal>_cd``, `signal`, `deflection`; output ``<signal>_cdp``."""
    slope = float(v.positive(slope, slope_name))
    upper = v.real_scalar(delta_e_upper, "delta_e_upper [rad]")
    lower = v.real_scalar(delta_e_lower, "delta_e_lower [rad]",
                          high=upper, high_open=True)
    blk = _AuthorityLimit(slope, upper, lower)
    return Block(None, blk, inputs=[f"{signal}_cd", signal, deflection],
                 outputs=[f"{signal}_cdp"], name=name, batch=True,
                 kernel=blk.kernel)


def alpha_protection(slope, delta_e_upper, delta_e_lower,
                     deflection="delta_e", name="alpha_protection"):
    """Angle-of-attack command limits from the elevator authority left.

    The trim elevator grows with α on this statically unstable vehicle
    (∂δe_trim/∂α = (∂C_M/∂α)/|C_M^δe| > 0), so an α command is only
    useful while the deflection it needs stays inside the actuator's
    range. With the measured deflection δe (or another signal named by
    `deflection`) and a slope estimate s, the α at which the trim
    deflection would reach δe_upper (δe_lower) is about
    α + (δe_upper − δe)/s (α − (δe − δe_lower)/s); the block limits the
    γ step's α command to that range::

        α_cd,p = min(max(α_cd, α − (δe − δe_lower)/s),
                     α + (δe_upper − δe)/s)

    It sits between the γ step and the α command filter, so the filter's
    compensation ξ_γ sees the limit like a filter limit (the adaptation is
    not driven by it). A larger s is more conservative.

    Parameters
    ----------
    slope : float
        s, the assumed ∂δe_trim/∂α [rad/rad], > 0.
    delta_e_upper, delta_e_lower : float
        Usable deflection range [rad] (inside the actuator limits, leaving
        room to stabilize the short period), lower < upper.
    deflection : str, optional
        The measured deflection signal read [rad] (default ``delta_e``,
        the actuator output; ``delta_e_lp`` reacts too slowly to protect).
    name : str, optional

    Returns
    -------
    NonlinearIOSystem
        Inputs ``alpha_cd`` [rad] (the γ step's α command), ``alpha``
        [rad] and `deflection` [rad]; output ``alpha_cdp`` [rad]; no
        states, no params.
    """
    return _authority_limit("alpha", slope, "slope [rad/rad]", delta_e_upper,
                            delta_e_lower, deflection, name)


def throttle_protection(slope, delta_e_upper, delta_e_lower,
                        deflection="delta_e", name="throttle_protection"):
    """Throttle command limits from the elevator authority left.

    The thrust line lies below the centre of gravity (z_T > 0), so thrust
    pitches the nose up and the trim elevator grows with the throttle:
    ∂δe_trim/∂φ = z_T C_Tφ(α)/(c̄ |C_M^δe|) (0.079 rad at the nominal trim,
    0.13 rad with C_M^δe at −40 %). While the elevator is near its limit, a
    throttle increase from the speed loop adds a nose-up moment that the
    elevator can no longer balance. With the measured deflection δe and a
    slope estimate s, the block limits the speed step's throttle command
    the way :func:`alpha_protection` limits the α command::

        φ_cd,p = min(max(φ_cd, φ − (δe − δe_lower)/s),
                     φ + (δe_upper − δe)/s)

    so the throttle may move only as far as the elevator can trim it. It
    sits between the speed step and the φ command filter; the filter's
    compensation ξ_V sees the limit like a filter limit (speed yields to
    attitude: pitch priority).

    Parameters
    ----------
    slope : float
        s, the assumed ∂δe_trim/∂φ [rad per unit φ], > 0.
    delta_e_upper, delta_e_lower : float
        Usable deflection range [rad], lower < upper.
    deflection : str, optional
        The measured deflection signal read [rad] (default ``delta_e``).
    name : str, optional

    Returns
    -------
    NonlinearIOSystem
        Inputs ``phi_cd`` [-] (the speed step's throttle command), ``phi``
        [-] (the actuator's throttle) and `deflection` [rad]; output
        ``phi_cdp`` [-]; no states, no params.
    """
    return _authority_limit("phi", slope, "slope [rad per unit phi]",
                            delta_e_upper, delta_e_lower, deflection, name)


def gains_from_scales(names, theta_nominal, regressor_scale, k, kappa, e_ref,
                      tau):
    """Per-entry adaptation gain r and σ from physical scales.

    r_j = κ_j |θ_j| / (|Φ_j| k e_ref): a compensated error e_ref held for
    one second moves θ̂_j by the fraction κ_j of its nominal size;
    σ_j = 1/(τ r_j): the leakage toward the σ-centre has time constant τ
    whatever κ_j.

    Parameters
    ----------
    names : sequence of str
        Estimated parameter names.
    theta_nominal : mapping
        Nominal value per name.
    regressor_scale : mapping
        Typical |Φ_j| at the operating point per name (nonzero).
    k : float
        The step's gain k_i [1/s].
    kappa : float or sequence of float
        Fraction of |θ_j| per second per e_ref [1/s], > 0: one for every
        entry, or one per name.
    e_ref : float
        Reference compensated error [unit of x_i].
    tau : float or None
        Leakage time constant [s]; None gives σ = 0 (pure I&I).

    Returns
    -------
    r, sigma : ndarray
    """
    kap = np.asarray(kappa, dtype=float)
    if kap.ndim == 0:
        kap = np.full(len(names), float(kap))
    if kap.shape != (len(names),):
        raise ValueError(f"gains_from_scales: kappa must be a scalar or have "
                         f"one entry per name ({len(names)}), got shape "
                         f"{kap.shape}")
    if not (np.isfinite(kap).all() and (kap > 0).all()):
        raise ValueError(f"gains_from_scales: kappa must be finite and > 0 "
                         f"[1/s], got {kappa!r}")
    r = np.array([kj * abs(theta_nominal[n])
                  / (abs(regressor_scale[n]) * k * e_ref)
                  for kj, n in zip(kap, names)])
    if (r <= 0).any() or not np.isfinite(r).all():
        bad = [n for n, val in zip(names, r) if not (val > 0 and
                                                    np.isfinite(val))]
        raise ValueError(f"gains_from_scales: zero nominal value or "
                         f"regressor scale for {bad}")
    sigma = np.zeros_like(r) if tau is None else 1.0 / (tau * r)
    return r, sigma
