"""The hypersonic-vehicle study of the paper's §4.2 (Figs. 5 and 6).

Settings not given by the paper (gains, filters, limits, manoeuvre, noise
sample time) are the project's choices, fixed in :class:`AHVSettings`.
The loop (paper Fig. 4) is drawn in :func:`ahv_closed_loop`.

Findings that shaped the design (docs/ahv-study.md, "Deviations from the
paper"):

* with the paper's φ_γ1, which contains the instantaneous δe, the
  γ → α → Q → δe chain inverts the non-minimum-phase zero of γ/δe (+3.56 1/s);
  with the gains of the earlier designs the loop linearized at the nominal
  trim had a fast unstable real pole (+16 to +19 1/s), with today's it has
  none (largest real part of the non-zero modes −0.047 1/s, as with the
  low-pass; docs/ahv-study.md); the elevator-lift entry is evaluated at the
  measured δe through a 0.2 rad/s low-pass
  (:func:`~iictrl.studies.ahv_control.elevator_lowpass`; the previous design
  froze it at the nominal trim deflection), and so are the speed step's
  elevator-drag entries (``AHVSettings.drag_reads``): with a weak
  elevator, the throttle answering the elevator's drag and the thrust's
  pitching moment needing elevator closed a sustained cycle;
* flown from each vehicle's own trim, a vehicle is lost when the α command
  asks for more trim elevator than the actuator has (the airframe is
  statically unstable): :func:`~iictrl.studies.ahv_control.alpha_protection`
  limits the α command by the elevator authority left;
* started at the nominal trim, a vehicle with a weak elevator and a
  nose-up moment error saturates the elevator within 0.4 s, and the speed
  loop's throttle then adds thrust below the centre of gravity (a nose-up
  moment) that no elevator history can balance:
  :func:`~iictrl.studies.ahv_control.throttle_protection` lets the throttle
  move only as far as the elevator authority left can trim it (pitch priority);
* gains and command filters come from a search over truth-trim starts of
  the hard cases, checked on the 1000-case campaign: k_γ = 0.11,
  k_α = 1.4, a 2.2 rad/s α command filter, integral action in the
  altitude converter; k_h = 0.15, k_hi = 0.016, k_V = 0.7, k_Vi = 0.035
  and k_Q = 7 from the adverse vertices of the box and the worst-case
  search (docs/ahv-study.md, "Holding the adverse vertices");
* the δe command filter (100 rad/s, ζ = 0.5) is chosen for the margins
  at the elevator, measured with the frozen loops of :func:`ahv_margins`:
  it adds 19° of phase margin at the nominal point, and the campaigns
  are unchanged. k_γ < 1 is inside Theorem 1: its k_j > 1 comes
  from the paper's unweighted bounds; re-derived, any k_j > 0 gives the
  ultimate bound (see :class:`~iictrl.adaptive.StepGains`, Notes).

:meth:`AHVSettings.previous` keeps the earlier design for comparison.
"""

import functools
import math
import warnings
from dataclasses import dataclass, field

import control as ct
import numpy as np

from .._limits import run_signals, time_grid
from .._validate import nonnegative, positive
from ..adaptive import StepGains, TheoremAssumptionWarning
from .ahv_control import (alpha_protection, altitude_model,
                          command_converter, elevator_lowpass,
                          gains_from_scales, speed_integral,
                          throttle_protection, velocity_model)
from ..backstepping import ii_controller
from ..backends.compiled import for_backend
from ..filters import command_filter, reference_prefilter
from ..metrics import transient_metrics
from ..plants import ahv_regressors as R
from ..plants.ahv import ACTUATOR_LIMITS, ahv_actuators, ahv_flexible, \
    ahv_rigid, calibrate_flexible
from ..plants.ahv_params import NOMINAL_TRIM_H, NOMINAL_TRIM_V
from ..simulation import simulate
from ..plants.ahv_trim import trim
from ..wiring import closed_loop, initial_state, rebuild, rest_state

__all__ = ["AHVSettings", "PREVIOUS_DESIGN", "ahv_closed_loop", "run_ahv",
           "ahv_initial_state", "ahv_start_values", "ahv_feasibility",
           "elevator_authority", "ACCEPTANCE_WINDOW", "ACCEPTANCE_BOUNDS",
           "STARTS",
           "ahv_metrics", "ahv_hold_check", "LAWS", "CASES",
           "ahv_margins_along",
           "ahv_margins", "ahv_loop_transfers", "ahv_operating_point",
           "ahv_delayed_loop", "ahv_delay_margin_by_simulation",
           "AHV_BREAKS", "scaled_adaptation", "ahv_margin_sweep",
           "DESIGNS", "HISTORY_DESIGNS", "design_settings", "PAPER_DESIGN",
           "STRUCTURE_OPTIONS", "MARGIN_DESIGN", "SLOW_GAMMA_DESIGN",
           "SLOW_LIFT_SLOPE_DESIGN", "SLOW_THRUST_DESIGN",
           "UNIFORM_KAPPA_DESIGN", "DEFAULT_KAPPA_ENTRIES",
           "ahv_pitch_recovery", "ahv_unrecoverable"]

LAWS = ("sigma", "pure")
CASES = ("fig5", "fig6")


#: The thrust entries of the γ and Q steps (the eight C_T coefficients
#: each, whose regressors grow with the throttle and with powers of α off
#: trim).
_THRUST_ENTRIES = tuple(n for n in R.THETA_G1 + R.THETA_Q1
                        if n[2:].startswith("CT_"))

#: κ [1/s] of single entries in the default design: the sixteen thrust
#: entries at 0.001 and the γ step's control-effectiveness entry C_L^α
#: (θ_γ2) at 0.0015; every other entry takes its loop's κ.
DEFAULT_KAPPA_ENTRIES = {**dict.fromkeys(_THRUST_ENTRIES, 0.001),
                         "g_CL_alpha": 0.0015}


#: The default of the releases before the speed integral (docs/ahv-study.md,
#: "The integral-speed default"): one κ = 0.005/s for every entry of every
#: loop, k_Q = 9.5, a proportional speed step (k_Vi = 0). The designs below
#: that name it as their base are changes to it:
#: :meth:`AHVSettings.uniform_kappa`.
UNIFORM_KAPPA_DESIGN = dict(
    k_Q=9.5, k_Vi=0.0, h_omega=0.047, k_h=0.39, k_hi=0.032, k_V=2.0,
    delta_e_lowpass=0.5, drag_reads="delta_e",
    alpha_protection=(6.0, np.deg2rad(24.0), np.deg2rad(-25.0)),
    throttle_protection=(0.25, np.deg2rad(26.0), np.deg2rad(-25.0)),
    throttle_reads="delta_e",
    kappa={"V": 0.005, "gamma": 0.005, "Q": 0.005}, kappa_entries={})


#: The design of the first releases (before the ±40 % box work), kept
#: to compare with: :meth:`AHVSettings.previous`.
PREVIOUS_DESIGN = dict(
    UNIFORM_KAPPA_DESIGN,
    h_omega=0.1, k_h=0.6, k_hi=0.0, k_gamma=0.3, k_alpha=2.0, k_Q=2.0,
    delta_e_lowpass=None, alpha_protection=None, throttle_protection=None,
    filters={
        "gamma": (5.0, -np.deg2rad(3.0), np.deg2rad(3.0), np.deg2rad(1.0)),
        "alpha": (20.0, -np.deg2rad(5.0), np.deg2rad(10.0),
                  np.deg2rad(10.0)),
        "Q": (30.0, -np.deg2rad(10.0), np.deg2rad(10.0), np.deg2rad(30.0)),
        "phi": (20.0, 0.05, 1.2, 1.0),
        "delta_e": (40.0, -np.deg2rad(30.0), np.deg2rad(30.0),
                    np.deg2rad(60.0)),
    })


#: uniform-kappa with a ten times slower γ-step adaptation (κ_γ =
#: 0.0005/s) and k_α = 1.5, k_Q = 9 (docs/ahv-study.md, "Margins against the
#: campaign"): it removes corner 5's limit cycle and meets every
#: frozen-loop margin target of the hard case, and its altitude settles
#: about three times slower: :meth:`AHVSettings.slow_gamma`.
SLOW_GAMMA_DESIGN = dict(
    UNIFORM_KAPPA_DESIGN, k_alpha=1.5, k_Q=9.0,
    kappa={"V": 0.005, "gamma": 0.0005, "Q": 0.005})


#: uniform-kappa with the γ step's control-effectiveness estimate (C_L^α, θ_γ2)
#: adapting 3.3 times slower (κ = 0.0015/s) and k_Q = 8 (docs/ahv-study.md,
#: "Retuning around slow-gamma, and single adaptation entries"): it removes
#: corner 5's limit cycle, keeps the campaign from each vehicle's trim and
#: raises the hard-case δe phase and delay margins, at 0.5 dB less
#: gain-reduction margin and a larger altitude transient:
#: :meth:`AHVSettings.slow_lift_slope`.
SLOW_LIFT_SLOPE_DESIGN = dict(UNIFORM_KAPPA_DESIGN, k_Q=8.0,
                              kappa_entries={"g_CL_alpha": 0.0015})


#: uniform-kappa with the sixteen thrust entries of the γ and Q steps adapting
#: five times slower (κ = 0.001/s) and the velocity step's κ 0.003/s
#: (docs/ahv-study.md, "The slow-thrust design"): every hard-case margin target
#: is met with the integrators frozen and in the live loop, at uniform-kappa's
#: campaign rates; the σ-law's steady speed error is 0.625 ft/s:
#: :meth:`AHVSettings.slow_thrust`.
SLOW_THRUST_DESIGN = dict(
    UNIFORM_KAPPA_DESIGN,
    kappa={"V": 0.003, "gamma": 0.005, "Q": 0.005},
    kappa_entries=dict.fromkeys(_THRUST_ENTRIES, 0.001))


#: A design shaped for the frozen-loop margins alone (docs/ahv-study.md,
#: "Margins against the campaign"), on uniform-kappa: every margin target of
#: the hard case is met, and it keeps fewer vehicles of the ±40 % box.
MARGIN_DESIGN = dict(
    UNIFORM_KAPPA_DESIGN,
    k_alpha=2.0, k_Q=8.0,
    kappa={"V": 0.005, "gamma": 0.001, "Q": 0.001},
    filters={"alpha": (3.0, -np.deg2rad(5.0), np.deg2rad(10.0),
                       np.deg2rad(11.0))})


#: The default before the adverse-vertex redesign (docs/ahv-study.md,
#: "Holding the adverse vertices"): the speed step reads the measured δe
#: in its elevator-drag entries, with k_h = 0.39, k_hi = 0.032, k_V = 2,
#: k_Vi = 0.1, k_Q = 8 and a 0.5 rad/s elevator low-pass; it met every
#: settled-point margin target and left 43 of the 370 feasible
#: ahv-vertices in sustained elevator limit cycles:
#: :meth:`AHVSettings.coupled_throttle`.
COUPLED_THROTTLE_DESIGN = dict(
    k_h=0.39, k_hi=0.032, k_V=2.0, k_Vi=0.1, k_Q=8.0, delta_e_lowpass=0.5,
    drag_reads="delta_e")


def _actuator_filters():
    """The φ and δe filters of the paper's design: the actuator model
    (:data:`~iictrl.plants.ahv.ACTUATOR_LIMITS`), in the filter tuple
    form."""
    out = {}
    for key in ("phi", "delta_e"):
        a = ACTUATOR_LIMITS[key]
        out[key] = (float(a["omega_n"]), float(a["lower"]),
                    float(a["upper"]), float(a["rate"]), float(a["zeta"]))
    return out


#: The paper's design as written (``design='paper'``): φ_γ1 reads the
#: measured δe (no low-pass), one r per block and one σ per loop, no speed
#: or converter integral, no α or throttle protection, and the φ and δe
#: command filters are the actuators (no separate servo). The paper
#: states no gains, filter or prefilter settings: those are the default
#: design's (κ per loop, τ, the γ, α, Q filters, the prefilters, k_γ,
#: k_α), except k_h = 0.39, k_V = 2 and k_Q = 8, the earlier default's
#: (`coupled_throttle`): the adverse-vertex redesign chose k_h, k_V and
#: k_Q for the default's structure, and with them the paper's structure
#: does worse (docs/ahv-study.md). One deviation
#: stays: the σ-centre is the nominal θ, not the paper's 0; with 0
#: (``sigma_centre='zero'``) the V step's ĝ leaks to its guard and the
#: hard case stops at 67.3 s (docs/ahv-study.md): :meth:`AHVSettings.paper`.
PAPER_DESIGN = dict(
    k_h=0.39, k_V=2.0, k_Q=8.0,
    k_Vi=0.0, k_hi=0.0, delta_e_lowpass=math.inf, alpha_protection=None,
    throttle_protection=None, kappa={"V": 0.002, "gamma": 0.005,
                                     "Q": 0.005},
    kappa_entries={}, adaptation="block", sigma_centre="nominal",
    actuators="command-filters", drag_reads="delta_e")


def _filters():
    return {
        "gamma": (2.3, -np.deg2rad(3.0), np.deg2rad(3.0), np.deg2rad(1.75)),
        "alpha": (2.2, -np.deg2rad(5.0), np.deg2rad(10.0), np.deg2rad(11.0)),
        "Q": (30.0, -np.deg2rad(10.0), np.deg2rad(10.0), np.deg2rad(17.0)),
        "phi": (20.0, 0.05, 1.2, 1.0),
        # 100 rad/s, ζ = 0.5: at the 8.3 rad/s elevator crossover the
        # filter lags 4.8° instead of the earlier 35 rad/s, ζ = 1 filter's
        # 26.7°, and still |λ|·dt = 1 for the campaigns' 10 ms RK4 step
        # (150 rad/s lost the step's stability)
        "delta_e": (100.0, -np.deg2rad(30.0), np.deg2rad(30.0),
                    np.deg2rad(60.0), 0.5),
    }


def _design(design, changes):
    """Keyword arguments of a named design with `changes` on top; its
    dict values (κ, filters, entries) are copied, so that a settings
    object never shares them with the module-level design."""
    return {**{k: dict(v) if isinstance(v, dict) else v
               for k, v in design.items()}, **changes}


@dataclass(frozen=True)
class AHVSettings:
    """Settings of the AHV study (US units; angles in rad).

    The defaults are iictrl's design, the paper's structure with the
    deviations that the campaigns, the worst-case search and the margins
    measured over the ±40 % box (docs/ahv-study.md, "The paper's design
    beside the default" and "Deviations from the paper").
    :meth:`paper` gives the paper's structure as written;
    :meth:`uniform_kappa`, :meth:`previous` and the others are earlier
    designs, kept for comparison.

    Attributes
    ----------
    V0, h0 : float
        Trim condition [ft/s], [ft].
    dV, dh : float
        Manoeuvre: climb and accelerate by dV [ft/s] and dh [ft].
    V_omega, h_omega : float
        Reference prefilters (ζ = 1) [rad/s].
    horizon : float
        Simulated time [s].
    k_V, k_h, k_gamma, k_alpha, k_Q : float
        Loop gains [1/s] (k_h of the command converter).
    k_hi : float
        Integral gain of the command converter on h − h_ref [1/s²]
        (0: the static converter).
    k_Vi : float
        Integral gain on V − V_ref [1/s²] of
        :func:`~iictrl.studies.ahv_control.speed_integral` before the speed
        step (0: no integrator, the paper's speed step).
    delta_e_lowpass : float or None
        Bandwidth [rad/s] of
        :func:`~iictrl.studies.ahv_control.elevator_lowpass`, the measured
        elevator at which the γ step evaluates the elevator lift of φ_γ1;
        ``math.inf`` reads the measured δe itself, as the paper's (44)
        (no low-pass block); None freezes that entry at the nominal trim
        δe.
    alpha_protection : tuple or None
        ``(slope [rad/rad], δe_upper [rad], δe_lower [rad])`` of
        :func:`~iictrl.studies.ahv_control.alpha_protection` between the γ step
        and the α command filter, reading the measured δe; None: no limit
        beyond the α filter's.
    throttle_protection : tuple or None
        ``(slope [rad per unit φ], δe_upper [rad], δe_lower [rad])`` of
        :func:`~iictrl.studies.ahv_control.throttle_protection` between
        the speed step and the φ command filter; None: no limit beyond
        the φ filter's.
    throttle_reads : {'delta_e_cd', 'delta_e'}
        The deflection the throttle protection reads: the Q step's
        desired elevator ``delta_e_cd`` (default: it pulls the throttle
        back as soon as the pitch loop asks for more than the cap, before
        the actuator gets there) or the measured ``delta_e``.
    drag_reads : {'delta_e_lp', 'delta_e'}
        The deflection at which the speed step evaluates the elevator
        drag of φ_v1 (its −δe², −δe entries): the low-passed elevator
        ``delta_e_lp`` of the ``delta_e_lowpass`` block (default; needs a
        finite bandwidth there), so that the throttle does not answer the
        elevator's drag within the short-period cycle, or the measured
        ``delta_e`` (the paper's (37)).
    gamma_max : float
        Limit of the flight-path-angle command [rad].
    kappa, e_ref, tau : dict
        Per loop ('V', 'gamma', 'Q'): adaptation scales for
        :func:`~iictrl.studies.ahv_control.gains_from_scales` (fraction per
        second [1/s], reference error [ft/s, rad, rad/s], leakage time constant
        [s]).
    kappa_entries : dict
        κ [1/s] of single estimated parameters, by name (e.g.
        ``'q_CT_0'``, see :mod:`iictrl.plants.ahv_regressors`), in place
        of their loop's κ; σ_j = 1/(τ r_j) keeps the loop's leakage time
        constant. Empty: every entry takes its loop's κ.
    filters : dict
        Command filters: ``{name: (omega_n [rad/s], lower, upper, rate[,
        zeta])}`` for gamma, alpha, Q, phi, delta_e (units of the signal;
        damping ratio ζ [-], default 1).
    adaptation : {'per-entry', 'block'}
        'per-entry' (default): r_j and σ_j per estimated parameter from
        κ_j (:func:`~iictrl.studies.ahv_control.gains_from_scales`).
        'block': the paper's (40), (48), (59), one r per block (θ_i1,
        θ_i2), r_b = κ‖θ_b‖/(‖Φ_b‖ k e_ref) with norms over the block's
        nominal θ and |Φ| (a held e_ref moves θ̂_b by the fraction κ of
        ‖θ_b‖ per second), and one σ per loop, 1/(τ max_b r_b) (no block
        leaks faster than τ); `kappa_entries` must then be empty.
    sigma_centre : {'nominal', 'zero'}
        σ-centre θ0: the nominal θ (default) or 0, the paper's
        σ(θ̂ + β).
    actuators : {'separate', 'command-filters'}
        'separate' (default): the φ and δe command filters feed the
        actuator model (:func:`~iictrl.plants.ahv.ahv_actuators`).
        'command-filters': as the paper, the φ and δe command filters are
        the actuators (φ = φ_c, δe = δe_c); `filters` then holds the
        actuator data for them and the ``actuators`` block passes the
        commands through (no states).
    uncertainty : dict or str
        ΔC of the truth model (default the paper's hard case).
    noise_variance : float
        Variance of the process noise on V̇ [ft²/s⁴] and ḣ [ft²/s²] (Fig. 6).
    noise_dt : float
        Sample-and-hold time of the noise [s].
    rtol, atol : float
        Solver tolerances.
    """

    V0: float = NOMINAL_TRIM_V
    h0: float = NOMINAL_TRIM_H
    dV: float = 100.0
    dh: float = 1000.0
    V_omega: float = 0.1
    h_omega: float = 0.065
    horizon: float = 150.0
    k_V: float = 0.7
    k_h: float = 0.15
    k_hi: float = 0.016
    k_Vi: float = 0.035
    k_gamma: float = 0.11
    k_alpha: float = 1.4
    k_Q: float = 7.0
    delta_e_lowpass: object = 0.2
    alpha_protection: object = (6.0, np.deg2rad(28.0), np.deg2rad(-25.0))
    throttle_protection: object = (0.25, np.deg2rad(28.0), np.deg2rad(-25.0))
    throttle_reads: str = "delta_e_cd"
    drag_reads: str = "delta_e_lp"
    gamma_max: float = np.deg2rad(3.0)
    kappa: dict = field(default_factory=lambda: {"V": 0.002,
                                                 "gamma": 0.005,
                                                 "Q": 0.005})
    e_ref: dict = field(default_factory=lambda: {"V": 1.0, "gamma": 1e-3,
                                                 "Q": 1e-3})
    tau: dict = field(default_factory=lambda: {"V": 50.0, "gamma": 50.0,
                                               "Q": 50.0})
    kappa_entries: dict = field(
        default_factory=lambda: dict(DEFAULT_KAPPA_ENTRIES))
    filters: dict = field(default_factory=_filters)
    adaptation: str = "per-entry"
    sigma_centre: str = "nominal"
    actuators: str = "separate"
    uncertainty: object = "paper"
    noise_variance: float = 100.0
    noise_dt: float = 0.01
    rtol: float = 1e-7
    atol: float = 1e-9

    @classmethod
    def paper(cls, **changes):
        """The paper's design as written (:data:`PAPER_DESIGN`): the
        measured δe in φ_γ1, block-uniform r and one σ per loop, no added
        integrators or protections, the φ and δe command filters as the
        actuators; the gains the paper does not state are the default's
        (k_h, k_V, k_Q the earlier default's), and the σ-centre stays the
        nominal θ. `changes` on top."""
        return cls(**_design(PAPER_DESIGN, {
            "filters": {**_filters(), **_actuator_filters()}, **changes}))

    @classmethod
    def previous(cls, **changes):
        """The earlier design (k_Q = k_α = 2, k_γ = 0.3, faster α and Q
        command filters, h prefilter 0.1 rad/s, static converter, elevator
        lift frozen at the nominal trim δe), with `changes` on top."""
        return cls(**_design(PREVIOUS_DESIGN, changes))

    @classmethod
    def coupled_throttle(cls, **changes):
        """The default before the adverse-vertex redesign
        (:data:`COUPLED_THROTTLE_DESIGN`: the speed step's elevator drag
        at the measured δe, k_h = 0.39, k_hi = 0.032, k_V = 2, k_Vi = 0.1,
        k_Q = 8, a 0.5 rad/s elevator low-pass), with `changes` on top."""
        return cls(**_design(COUPLED_THROTTLE_DESIGN, changes))

    @classmethod
    def uniform_kappa(cls, **changes):
        """The default before the speed integral (one κ = 0.005/s for
        every entry, k_Q = 9.5, k_Vi = 0: :data:`UNIFORM_KAPPA_DESIGN`),
        with `changes` on top."""
        return cls(**_design(UNIFORM_KAPPA_DESIGN, changes))

    @classmethod
    def slow_gamma(cls, **changes):
        """uniform-kappa with a ten times slower γ-step adaptation
        (κ_γ = 0.0005/s) and k_α = 1.5, k_Q = 9, with `changes` on
        top."""
        return cls(**_design(SLOW_GAMMA_DESIGN, changes))

    @classmethod
    def slow_lift_slope(cls, **changes):
        """uniform-kappa with the γ step's C_L^α estimate adapting 3.3 times
        slower (``kappa_entries={'g_CL_alpha': 0.0015}``) and k_Q = 8,
        with `changes` on top."""
        return cls(**_design(SLOW_LIFT_SLOPE_DESIGN, changes))

    @classmethod
    def slow_thrust(cls, **changes):
        """uniform-kappa with the γ and Q steps' sixteen thrust entries
        adapting at κ = 0.001/s and the velocity step at κ = 0.003/s
        (:data:`SLOW_THRUST_DESIGN`), with `changes` on top."""
        return cls(**_design(SLOW_THRUST_DESIGN, changes))

    @classmethod
    def margin_design(cls, **changes):
        """uniform-kappa with the inner loops shaped for the margins
        at δe (k_α = 2, k_Q = 8, a 3 rad/s α command filter, κ = 0.001/s
        in the γ and Q steps), with `changes` on top."""
        return cls(**_design(MARGIN_DESIGN, {
            "filters": {**_filters(), **MARGIN_DESIGN["filters"]},
            **changes}))


def _regressor_scales(p, point):
    """|Φ_j| at an operating point, by estimated-parameter name."""
    vel, fpa, pitch = (R.VelocityRegressors(p), R.FlightPathRegressors(p),
                       R.PitchRegressors(p))
    out = {}
    out.update(zip(R.THETA_V1, np.abs(vel.phi1(point))))
    out.update(zip(R.THETA_V2, np.abs(vel.phi2(point) * point["phi"])))
    out.update(zip(R.THETA_G1, np.abs(fpa.phi1(point))))
    out.update(zip(R.THETA_G2, np.abs(fpa.phi2(point) * point["alpha"])))
    out.update(zip(R.THETA_Q1, np.abs(pitch.phi1(point))))
    out.update(zip(R.THETA_Q2, np.abs(pitch.phi2(point) * point["delta_e"])))
    return out


def _loop_gains(s, law, nominal, point, modification=None,
                estimator="ii"):
    theta0 = R.true_theta(nominal)
    scale = _regressor_scales(nominal, point)
    # theta0 holds every estimated parameter, by name
    unknown = sorted(set(s.kappa_entries) - set(theta0))
    if unknown:
        raise ValueError(f"settings.kappa_entries: no estimated parameter "
                         f"named {unknown}; the names are {tuple(theta0)}")

    def step(loop, blocks, k):
        names = [n for b in blocks for n in b]
        tau = None if law == "pure" else s.tau[loop]
        if s.adaptation == "block":
            r, sigma = _block_gains(blocks, theta0, scale, k, s.kappa[loop],
                                    s.e_ref[loop], tau)
        else:
            kappa = [s.kappa_entries.get(n, s.kappa[loop]) for n in names]
            r, sigma = gains_from_scales(names, theta0, scale, k, kappa,
                                         s.e_ref[loop], tau)
        th = [theta0[n] for n in names]
        centre = th if s.sigma_centre == "nominal" else [0.0] * len(th)
        mod = None
        if modification is not None:
            mod, sigma_factor = modification(loop, names, np.array(th),
                                             s.e_ref[loop])
            sigma = sigma * sigma_factor
        # guard: |ĝ| >= 1e-3 of the nominal ĝ's constant term (θ_j φ_j at
        # trim for the last θ_i2 entry; Φ_j = φ_j u there)
        g_min = 1e-3 * abs(theta0[names[-1]]) * scale[names[-1]] / max(
            abs(point[{"V": "phi", "gamma": "alpha",
                       "Q": "delta_e"}[loop]]), 1e-12)
        with warnings.catch_warnings():
            # law='pure' asks for σ = 0 (outside Theorem 1, on purpose)
            warnings.simplefilter("ignore", TheoremAssumptionWarning)
            return StepGains(k=k, r=r, sigma=sigma, theta_c=centre,
                             theta_hat0=th, g_min=g_min, modification=mod,
                             estimator=estimator)

    vel = [step("V", (R.THETA_V1, R.THETA_V2), s.k_V)]
    alt = [step("gamma", (R.THETA_G1, R.THETA_G2), s.k_gamma),
           StepGains(k=s.k_alpha),
           step("Q", (R.THETA_Q1, R.THETA_Q2), s.k_Q)]
    return vel, alt


def _block_gains(blocks, theta0, scale, k, kappa, e_ref, tau):
    """r and σ of the paper's block-uniform adaptation
    (``AHVSettings.adaptation='block'``): per block b (θ_i1, θ_i2)
    r_b = κ‖θ_b‖/(‖Φ_b‖ k e_ref), one σ = 1/(τ max_b r_b) for the loop
    (0 for tau None); returned per entry, in block order."""
    r, per_block = [], []
    for names in blocks:
        th = np.linalg.norm([theta0[n] for n in names])
        phi = np.linalg.norm([scale[n] for n in names])
        rb = kappa * th / (phi * k * e_ref)
        per_block.append(rb)
        r.extend([rb] * len(names))
    sigma = 0.0 if tau is None else 1.0 / (tau * max(per_block))
    return np.array(r), np.full(len(r), sigma)


#: The structural options of :class:`AHVSettings`, by field.
STRUCTURE_OPTIONS = {"adaptation": ("per-entry", "block"),
                     "throttle_reads": ("delta_e_cd", "delta_e"),
                     "drag_reads": ("delta_e_lp", "delta_e"),
                     "sigma_centre": ("nominal", "zero"),
                     "actuators": ("separate", "command-filters")}


def _check_structure(s):
    for name, allowed in STRUCTURE_OPTIONS.items():
        if getattr(s, name) not in allowed:
            raise ValueError(f"settings.{name} must be one of {allowed}, "
                             f"got {getattr(s, name)!r}")
    if s.drag_reads == "delta_e_lp" and (
            s.delta_e_lowpass is None or s.delta_e_lowpass == math.inf):
        raise ValueError(
            f"settings.drag_reads='delta_e_lp' needs the elevator low-pass "
            f"(settings.delta_e_lowpass a finite bandwidth > 0 [rad/s]), "
            f"got delta_e_lowpass={s.delta_e_lowpass!r}")
    if s.adaptation == "block" and s.kappa_entries:
        raise ValueError("settings.kappa_entries must be empty with "
                         "adaptation='block' (one r per block), got "
                         f"{sorted(s.kappa_entries)}")


def _truth_parameters(s):
    base = calibrate_flexible()
    return base, base.with_uncertainty(s.uncertainty)


def ahv_closed_loop(law="sigma", settings=AHVSettings(), plant="flexible",
                    modification=None, estimator="ii"):
    """Build the AHV flight-control loop of the paper's Fig. 4.

    ::

        V_r -> [V prefilter] -V_ref, V_ref_dot-> [speed integral] -V_refi->
           [V ctrl] -phi_cd->
           [throttle protection] -phi_cdp-> [phi filter] -phi_c->
           [actuators] -phi->
        h_r -> [h prefilter] -h_ref, h_ref_dot-> [converter] -gamma_cd->
           [gamma filter] -gamma_c, gamma_c_dot-> [altitude ctrl] -alpha_cd->
           [alpha protection] -alpha_cdp-> [alpha filter] -alpha_c->
           [altitude ctrl] -Q_cd-> [Q filter] -Q_c-> [altitude ctrl]
           -delta_e_cd-> [delta_e filter] -delta_e_c-> [actuators]
           -delta_e-> [AHV plant]
        [actuators] -delta_e-> [elevator low-pass] -delta_e_lp->
           [altitude ctrl]
        [actuators] -phi-> [throttle protection] <-delta_e_cd- [altitude ctrl]
        [actuators] -delta_e-> [alpha protection]
        [AHV plant] -> V, h, gamma, alpha, Q, gamma_dot, qbar (, eta)
           -> controllers
        w_V, w_h (process noise) -> [AHV plant]   (truth model only)

    The α and throttle protections and the elevator low-pass are there
    when ``settings.alpha_protection``, ``settings.throttle_protection``
    and ``settings.delta_e_lowpass`` are set (the default design); without
    a protection α_cd (φ_cd) feeds its filter directly. The speed
    integral (:func:`~iictrl.studies.ahv_control.speed_integral`, reading V,
    φ_cd and φ_cdp) is there when ``settings.k_Vi > 0`` (the default);
    without it the V controller tracks V_ref.

    Parameters
    ----------
    law : {'sigma', 'pure'}
        σ-modification (centre: nominal θ) or pure I&I (σ = 0).
    settings : AHVSettings, optional
    plant : {'flexible', 'rigid'}
        The truth model (with ΔC, noise inputs) or the rigid design model
        (with ΔC).
    modification : callable, optional
        Robust modifications of the adaptive law (:mod:`iictrl.adaptive`),
        per adaptive step: ``modification(loop, names, theta0, e_ref) ->
        (modification, sigma_factor)`` with `loop` in 'V', 'gamma', 'Q',
        the step's estimated parameter names, their nominal values (the
        σ-centre and θ̂(0)) and the step's reference error [unit of the
        step's state]; it returns the ``StepGains.modification`` and a
        factor on σ (e.g. 1/e_ref for e-modification). Default None.
    estimator : {'ii', 'lyapunov'}, optional
        The paper's I&I law (default) or the certainty-equivalence
        baseline.

    Returns
    -------
    OrderedInterconnectedSystem
        Inputs ``V_r`` [ft/s], ``h_r`` [ft] (raw references) and, for the
        truth model, ``w_V`` [ft/s²], ``w_h`` [ft/s].
    """
    if law not in LAWS:
        raise ValueError(f"law must be one of {LAWS}, got {law!r}")
    if plant not in ("flexible", "rigid"):
        raise ValueError(f"plant must be 'flexible' or 'rigid', got "
                         f"{plant!r}")
    s = settings
    _check_structure(s)
    nominal, truth = _truth_parameters(s)
    nominal_trim = trim(ahv_rigid(nominal), s.V0, s.h0)
    point = {**nominal_trim.states, **nominal_trim.inputs,
             "qbar": nominal.qbar_ref}
    vel_gains, alt_gains = _loop_gains(s, law, nominal, point, modification,
                                       estimator)
    v_ctrl = ii_controller(velocity_model(nominal, s.drag_reads), vel_gains,
                           reference=("V_refi" if s.k_Vi else "V_ref",
                                      "V_ref_dot"), name="vctrl")
    # where φ_γ1 reads δe: the low-passed deflection, the paper's measured
    # one (an infinite bandwidth), or frozen at the nominal trim (None)
    paper_lift = s.delta_e_lowpass == math.inf
    lowpass = s.delta_e_lowpass is not None and not paper_lift
    h_ctrl = ii_controller(altitude_model(
        nominal, "delta_e_lp" if lowpass else None if paper_lift
        else nominal_trim.inputs["delta_e"]),
                           alt_gains,
                           reference=("gamma_c", "gamma_c_dot"),
                           name="hctrl")
    protect = s.alpha_protection is not None
    throttle = s.throttle_protection is not None
    protected = {"alpha": protect, "phi": throttle}
    filt = {}
    for key in ("gamma", "alpha", "Q", "phi", "delta_e"):
        w, lo, hi, rate, *zeta = s.filters[key]
        src = f"{key}_cdp" if protected.get(key) else f"{key}_cd"
        filt[key] = command_filter(src, w, zeta[0] if zeta else 1.0, lo,
                                   hi, rate,
                                   outputs=[f"{key}_c", f"{key}_c_dot"],
                                   name=f"{key}_filter")
    body = ahv_flexible(truth) if plant == "flexible" else ahv_rigid(truth)
    speed_i = []
    if s.k_Vi:
        _, phi_lo, phi_hi, *_ = s.filters["phi"]
        speed_i = [speed_integral(s.k_Vi, s.k_V, phi_lo, phi_hi,
                                  "phi_cdp" if throttle else "phi_cd")]
    blocks = [
        reference_prefilter(s.V_omega, input="V_r",
                            outputs=["V_ref", "V_ref_dot"], name="V_pre"),
        reference_prefilter(s.h_omega, input="h_r",
                            outputs=["h_ref", "h_ref_dot"], name="h_pre"),
        command_converter(s.k_h, s.gamma_max, s.k_hi), *speed_i, v_ctrl,
        h_ctrl,
        *filt.values(),
        *([alpha_protection(*s.alpha_protection)] if protect else []),
        *([throttle_protection(*s.throttle_protection,
                               deflection=s.throttle_reads)] if throttle
          else []),
        *([elevator_lowpass(s.delta_e_lowpass)] if lowpass else []),
        ahv_actuators() if s.actuators == "separate" else
        _actuators_as_filters(), body]
    noise = ["w_V", "w_h"] if plant == "flexible" else []
    # the process noise of Fig. 6 is 0 unless given
    return closed_loop(blocks, inputs=["V_r", "h_r"] + noise,
                       defaults=dict.fromkeys(noise, 0.0),
                       name=f"ahv_{law}_{plant}")


def _actuators_as_filters():
    """The ``actuators`` block of ``actuators='command-filters'``: φ = φ_c,
    δe = δe_c and their rates, passed through (no states), so that the
    loop keeps its signal names and break points."""
    names = ("phi", "phi_dot", "delta_e", "delta_e_dot")
    ins = ("phi_c", "phi_c_dot", "delta_e_c", "delta_e_c_dot")
    return ct.ss(np.zeros((0, 0)), np.zeros((0, 4)), np.zeros((4, 0)),
                 np.eye(4), inputs=list(ins), outputs=list(names),
                 name="actuators")


#: Named designs (the ``--design`` option of ``iictrl reproduce``,
#: ``montecarlo``, ``margins`` and ``worstcase``): the default
#: :class:`AHVSettings` and the paper's design as written,
#: :meth:`AHVSettings.paper`.
DESIGNS = ("default", "paper")

#: Designs kept as history (docs/ahv-study.md measures them against the
#: default): still accepted by :func:`design_settings` and ``--design``,
#: with a FutureWarning, and leaving the option lists in 0.3; their
#: :class:`AHVSettings` class methods stay.
HISTORY_DESIGNS = ("coupled-throttle", "uniform-kappa", "previous",
                   "margins", "slow-gamma", "slow-lift-slope", "slow-thrust")


def design_settings(design="default"):
    """The :class:`AHVSettings` of a named design.

    Parameters
    ----------
    design : {'default', 'paper'}
        A name of :data:`DESIGNS`; the names of :data:`HISTORY_DESIGNS`
        still work, with a FutureWarning (use their class methods, e.g.
        :meth:`AHVSettings.uniform_kappa`).

    Returns
    -------
    AHVSettings
    """
    makers = {"default": AHVSettings, "paper": AHVSettings.paper,
              "coupled-throttle": AHVSettings.coupled_throttle,
              "uniform-kappa": AHVSettings.uniform_kappa,
              "previous": AHVSettings.previous,
              "margins": AHVSettings.margin_design,
              "slow-gamma": AHVSettings.slow_gamma,
              "slow-lift-slope": AHVSettings.slow_lift_slope,
              "slow-thrust": AHVSettings.slow_thrust}
    if design not in makers:
        raise ValueError(f"design must be one of {DESIGNS}, got {design!r}")
    if design in HISTORY_DESIGNS:
        warnings.warn(
            f"design {design!r} is kept as history and leaves the option "
            f"lists in 0.3; use AHVSettings.{makers[design].__name__}()",
            FutureWarning, stacklevel=2)
    return makers[design]()


#: Campaign and study starts: the nominal vehicle's trim (what the
#: controller believes), or each vehicle's own trim (steady flight with
#: unknown aerodynamics).
STARTS = ("truth-trim", "nominal-trim")


def _plant_block(sys):
    for blk in sys.syslist:
        if blk.name == "ahv":
            return blk
    raise ValueError(f"'{sys.name}' has no block named 'ahv'")


def ahv_start_values(settings=AHVSettings(), params=None, body=None,
                     trim_result=None):
    """The trimmed start of the plant, filters, actuators and prefilters.

    Parameters
    ----------
    settings : AHVSettings
    params : AHVParameters, optional
        The vehicle to trim (default: the nominal one).
    body : NonlinearIOSystem, optional
        The plant model to trim (default the flexible truth model).
    trim_result : TrimResult, optional
        The trim of `body` with `params` at (V0, h0), already made (for
        example by :func:`ahv_feasibility`, key ``'trims'``): used as it
        is instead of trimming again.

    Returns
    -------
    vals : dict
        ``{'block.state': value}`` for :func:`~iictrl.wiring.initial_state`.
    res : TrimResult
        The trim at (V0, h0).

    Raises
    ------
    TrimError
        The vehicle does not trim there.
    """
    s = settings
    p = _truth_parameters(s)[0] if params is None else params
    body = ahv_flexible(p) if body is None else body
    res = trim(body, s.V0, s.h0, params=p) if trim_result is None \
        else trim_result
    vals = {f"{body.name}.{k}": v for k, v in res.states.items()}
    vals.update({"V_pre.V_ref": s.V0, "h_pre.h_ref": s.h0,
                 "alpha_filter.alpha_c": res.states["alpha"],
                 "phi_filter.phi_c": res.inputs["phi"],
                 "delta_e_filter.delta_e_c": res.inputs["delta_e"]})
    if s.actuators == "separate":
        vals.update({"actuators.phi": res.inputs["phi"],
                     "actuators.delta_e": res.inputs["delta_e"]})
    if s.delta_e_lowpass is not None and s.delta_e_lowpass != math.inf:
        vals["elevator_lowpass.delta_e_lp"] = res.inputs["delta_e"]
    if s.k_Vi:
        vals["speed_integral.V_refi"] = s.V0
    return vals, res


def ahv_initial_state(sys, settings=AHVSettings(), start="nominal-trim",
                      params=None):
    """Closed-loop initial state: a trim at (V0, h0).

    ``start='nominal-trim'`` (the paper's study): the plant starts at the
    trim of the *nominal* vehicle (what the controller believes: its
    estimates start at the nominal θ), every command filter and actuator
    at rest on the nominal trim values, the prefilters at (V0, h0), ξ = 0.
    The compensated errors are then 0 and the desired commands equal the
    filter states; the truth model, with its ΔC, is not in equilibrium
    there, which is the mismatch the adaptation has to remove.

    ``start='truth-trim'``: plant, filters and actuators at the trim of the
    vehicle itself (`params`, default the loop's plant parameters), the
    estimates still at the nominal θ: a vehicle in steady flight whose
    aerodynamics the controller does not know.

    Returns
    -------
    x0 : ndarray
        By ``sys.state_labels``.
    trim_result : TrimResult
        The trim used.
    """
    if start not in STARTS:
        raise ValueError(f"start must be one of {STARTS}, got {start!r}")
    body = _plant_block(sys)
    if start == "nominal-trim":
        params = _truth_parameters(settings)[0]
    elif params is None:
        params = body.params["ahv"]
    vals, res = ahv_start_values(settings, params, body)
    return initial_state(sys, vals), res


def elevator_authority(settings=AHVSettings()):
    """The elevator range the design leaves for trim [rad].

    The actuator's range (±30°, :data:`~iictrl.plants.ahv.ACTUATOR_LIMITS`)
    narrowed to the caps of the α and throttle protections, where the
    design has them (they pull the α and throttle commands back once the
    measured δe passes their caps, so a vehicle whose trim needs more
    cannot be flown by this design). :func:`ahv_feasibility` decides
    against this range: the one authority of the design.

    Returns
    -------
    lower, upper : float
        [rad].
    """
    lim = ACTUATOR_LIMITS["delta_e"]
    lower, upper = float(lim["lower"]), float(lim["upper"])
    for prot in (settings.alpha_protection, settings.throttle_protection):
        if prot is not None:
            _, up, low = prot
            lower, upper = max(lower, float(low)), min(upper, float(up))
    return lower, upper


def _full_throttle_acceleration(body, params, res, authority):
    """The most the engine can accelerate the vehicle in level flight at
    the point of the level trim `res` [ft/s²].

    The throttle at its upper limit and the elevator re-trimmed for the
    thrust's nose-up moment (:func:`~iictrl.plants.ahv_trim.trim_at_throttle`:
    γ̇ = Q̇ = η̈ = 0, the elevator's drag included). When that trim needs
    more elevator than the design's `authority` (lower, upper) [rad]
    leaves, the throttle is lowered until the elevator sits at the limit
    (bisection, 1e-4 in φ): the throttle an elevator-limited pitch loop
    can use. None where the level trim itself needs more elevator than
    that, or no trim above its throttle exists.
    """
    from ..plants.ahv_trim import TrimError, trim_at_throttle
    V, h = res.states["V"], res.states["h"]
    guess = dict(alpha0=res.states["alpha"], delta_e0=res.inputs["delta_e"])

    def at(phi):
        try:
            return trim_at_throttle(body, V, h, phi, params=params, **guess)
        except TrimError:
            return None

    lo, hi = authority
    if not lo <= res.inputs["delta_e"] <= hi:
        return None
    top = float(ACTUATOR_LIMITS["phi"]["upper"])
    full = at(top)
    if full is not None and lo <= full.inputs["delta_e"] <= hi:
        return full.acceleration
    # the elevator runs out first: the largest throttle it still trims
    a, b, best = res.inputs["phi"], top, None
    while b - a > 1e-4:
        mid = 0.5 * (a + b)
        r = at(mid)
        if r is not None and lo <= r.inputs["delta_e"] <= hi:
            a, best = mid, r
        else:
            b = mid
    return None if best is None else best.acceleration


#: The acceptance window [s]: the Fig. 5 bounds are checked over the
#: last 30 s of the run (:func:`ahv_metrics`, the campaigns' statuses);
#: :func:`ahv_feasibility` asks that full throttle can reach the
#: commanded speed before it starts.
ACCEPTANCE_WINDOW = 30.0


#: The Fig. 5 acceptance bounds over the acceptance window: |V − V_ref|
#: [ft/s] and |h − h_ref| [ft].
ACCEPTANCE_BOUNDS = {"V": 1.0, "h": 10.0}


def _step_response(x0, dx, omega, t):
    """Value and rate of a ζ = 1 prefilter's response to a step of `dx`
    from rest at `x0` (:func:`~iictrl.filters.reference_prefilter`),
    at time `t` [s]."""
    e = math.exp(-omega * t)
    return (x0 + dx * (1.0 - (1.0 + omega * t) * e),
            dx * omega * omega * t * e)


def _speed_bound(s, accel, g, dt=0.1):
    """The fastest speed [ft/s] any controller that keeps h on h_ref can
    reach by the acceptance window, and V_ref there.

    Integrates V̇ = a(V, h_ref) − g ḣ_ref/V (full-throttle excess
    acceleration, less the climb's share) from V0, with V held to V_ref
    once it catches up (forward Euler, `dt` [s]); `accel(V, h)` [ft/s²].
    The references are the prefilters' step responses (ζ = 1).
    """
    t_w = s.horizon - ACCEPTANCE_WINDOW
    V = s.V0
    for t in np.arange(0.0, t_w, dt):
        h_ref, h_dot = _step_response(s.h0, s.dh, s.h_omega, t)
        V = V + dt * (accel(V, h_ref) - g * h_dot / V)
        V = min(V, _step_response(s.V0, s.dV, s.V_omega, t + dt)[0])
    return V, _step_response(s.V0, s.dV, s.V_omega, t_w)[0]


def _corner_accelerations(body, params, s, known, authority):
    """Full-throttle accelerations [ft/s²] at the four corners (V0 or
    V0 + dV) × (h0 or h0 + dh) (:func:`_full_throttle_acceleration`),
    ``{(i, j): a}`` with i, j in 0, 1; `known` holds those already
    computed (the start and end trims), the others are trimmed here;
    None where a corner has no level trim within the elevator
    `authority` [rad]."""
    from ..plants.ahv_trim import TrimError
    out = dict(known)
    for i, V in enumerate((s.V0, s.V0 + s.dV)):
        for j, h in enumerate((s.h0, s.h0 + s.dh)):
            if (i, j) in out:
                continue
            try:
                res = trim(body, V, h, params=params)
            except TrimError:
                return None
            out[i, j] = _full_throttle_acceleration(body, params, res,
                                                    authority)
    return None if any(a is None for a in out.values()) else out


def ahv_feasibility(params, settings=AHVSettings()):
    """Whether the design can fly a vehicle through the manoeuvre.

    Decided by trim alone (never by a simulation): the flexible truth
    model `params` must trim in level flight at the start (V0, h0) and at
    the end (V0 + dV, h0 + dh) of the manoeuvre

    - with 0.05 <= φ <= 1.2 and δe inside the design's elevator authority
      (:func:`elevator_authority`: the actuator's ±30° narrowed to the
      caps of the α and throttle protections, −25°…28° in the default
      design), and
    - with the thrust to reach the commanded speed before the
      acceptance window: the fastest speed any controller that keeps h on
      h_ref can reach, V̇ = a(V, h_ref) − g ḣ_ref/V from V0 with a the
      excess acceleration at full throttle in level, pitch-trimmed flight
      (the elevator re-trimmed for the thrust's moment, its drag
      included, within the elevator authority:
      :func:`~iictrl.plants.ahv_trim.trim_at_throttle`; bilinear between
      the four corners V0 or V0 + dV by h0 or h0 + dh), must be within
      1 ft/s
      (:data:`ACCEPTANCE_BOUNDS`) of V_ref at horizon − 30 s
      (:data:`ACCEPTANCE_WINDOW`). The engine gives less at altitude, so a
      weak engine that reaches the commanded altitude first cannot gain
      the speed afterwards.

    A vehicle outside either is one no controller of this design flies
    within the actuator: its elevator would sit on a protection cap, or
    its speed could not reach the command in time however the loop is
    tuned.

    Returns
    -------
    dict
        ``feasible`` (bool), ``reason`` ('' when feasible), and per end
        ``start``/``end``: ``{'alpha', 'delta_e' [rad], 'phi' [-],
        'acceleration' [ft/s²]}`` (None where the trim failed;
        acceleration: at full throttle, pitch-trimmed within the
        authority, None where the level trim is outside it);
        ``authority``: ``{'delta_e': (lower, upper) [rad], 'speed_short'
        [ft/s]}``, speed_short the
        fastest speed's shortfall below V_ref at the acceptance window
        (None where a trim failed);
        ``trims``: ``{'start': TrimResult, 'end': TrimResult}`` (None
        where the trim failed), the trims themselves
        (:func:`ahv_start_values` takes the start's).
    """
    from ..plants.ahv_trim import TrimError
    s = settings
    body = ahv_flexible(params)
    de_range = elevator_authority(s)
    out = {"feasible": True, "reason": "", "trims": {},
           "authority": {"delta_e": de_range, "speed_short": None}}
    limits = {"phi": (float(ACTUATOR_LIMITS["phi"]["lower"]),
                      float(ACTUATOR_LIMITS["phi"]["upper"])),
              "delta_e": de_range}
    why = []
    for key, V, h in (("start", s.V0, s.h0),
                      ("end", s.V0 + s.dV, s.h0 + s.dh)):
        try:
            res = trim(body, V, h, params=params)
        except TrimError as exc:
            out[key] = out["trims"][key] = None
            why.append(f"no trim at the {key} ({V:g} ft/s, {h:g} ft): "
                       f"{str(exc)[:80]}")
            continue
        vals = {"alpha": float(res.states["alpha"]),
                "delta_e": float(res.inputs["delta_e"]),
                "phi": float(res.inputs["phi"]),
                "acceleration": _full_throttle_acceleration(
                    body, params, res, de_range)}
        out[key], out["trims"][key] = vals, res
        for name, (lo, hi) in limits.items():
            if not lo <= vals[name] <= hi:
                unit = 1.0 if name == "phi" else 180.0 / np.pi
                what = ("the actuator's range" if name == "phi" else
                        "the design's elevator authority "
                        "(elevator_authority)")
                why.append(f"the {key} trim needs {name} = "
                           f"{vals[name] * unit:.4g}"
                           f"{'' if name == 'phi' else ' deg'}, outside "
                           f"{what} [{lo * unit:.4g}, {hi * unit:.4g}]")
    corners = None if why else _corner_accelerations(
        body, params, s, {(0, 0): out["start"]["acceleration"],
                          (1, 1): out["end"]["acceleration"]}, de_range)
    if corners is not None:
        def accel(V, h):
            x = (V - s.V0) / s.dV
            y = (h - s.h0) / s.dh
            return ((1 - x) * (1 - y) * corners[0, 0]
                    + x * (1 - y) * corners[1, 0]
                    + (1 - x) * y * corners[0, 1] + x * y * corners[1, 1])
        V, V_ref = _speed_bound(s, accel, params.g)
        short = V_ref - V
        out["authority"]["speed_short"] = short
        if short > ACCEPTANCE_BOUNDS["V"]:
            t_w = s.horizon - ACCEPTANCE_WINDOW
            why.append(
                f"full throttle reaches at most {V:.6g} ft/s by t = "
                f"{t_w:g} s on the commanded climb, {short:.3g} ft/s "
                f"short of V_ref (full-throttle accelerations "
                f"{corners[0, 0]:.3g}, {corners[1, 0]:.3g}, "
                f"{corners[0, 1]:.3g}, {corners[1, 1]:.3g} ft/s^2 at "
                f"(V0, h0), (V0 + dV, h0), (V0, h0 + dh), "
                f"(V0 + dV, h0 + dh))")
    elif not why:
        why.append("no level trim with a usable throttle above it inside "
                   "the design's elevator authority at a corner of the "
                   "manoeuvre's (V, h) box")
    if why:
        out["feasible"], out["reason"] = False, "; ".join(why)
    return out


def run_ahv(case="fig5", law="sigma", seed=0, settings=AHVSettings(),
            horizon=None, plant="flexible", dt=0.05, backend=None,
            start="nominal-trim"):
    """Simulate one case of the AHV study.

    Parameters
    ----------
    case : {'fig5', 'fig6'}
        Hard-case ΔC without noise, or with Gaussian process noise.
    law : {'sigma', 'pure'}
    seed : int
        Noise seed (fig6).
    settings : AHVSettings
    horizon : float, optional
        Override of the horizon [s].
    plant : {'flexible', 'rigid'}
    dt : float
        Output grid [s] (fig6: the noise sample time).
    backend : str, optional
        Simulation backend, see :func:`iictrl.backends.compiled.for_backend`
        (default: the interconnected system itself).
    start : {'nominal-trim', 'truth-trim'}, optional
        The paper's start at the nominal trim (default), or the vehicle's
        own trim (:func:`ahv_initial_state`).

    Returns
    -------
    TimeResponseData
    """
    if case not in CASES:
        raise ValueError(f"case must be one of {CASES}, got {case!r}")
    s = settings
    horizon = s.horizon if horizon is None else horizon
    sys = ahv_closed_loop(law, s, plant)
    x0, _ = ahv_initial_state(sys, s, start=start)
    if case == "fig6":
        dt = s.noise_dt
    T = time_grid(horizon, dt, run_signals(sys))
    n = len(T) - 1
    U = {"V_r": s.V0 + s.dV, "h_r": s.h0 + s.dh}
    hold = "linear"
    if case == "fig6":
        if plant != "flexible":
            raise ValueError("fig6 needs the flexible truth model (noise "
                             "inputs)")
        rng = np.random.default_rng(seed)
        std = np.sqrt(s.noise_variance)
        U["w_V"] = rng.normal(0.0, std, n + 1)
        U["w_h"] = rng.normal(0.0, std, n + 1)
        hold = "zoh"
    return simulate(for_backend(sys, backend), T, U, x0, hold=hold,
                    rtol=s.rtol, atol=s.atol)


def _limits(settings):
    lim = {"phi": ACTUATOR_LIMITS["phi"], "delta_e": ACTUATOR_LIMITS[
        "delta_e"]}
    return {k: dict(lower=float(v["lower"]), upper=float(v["upper"]),
                    rate=float(v["rate"])) for k, v in lim.items()}


def ahv_metrics(resp, settings=AHVSettings(), last=ACCEPTANCE_WINDOW):
    """Metrics of one AHV run.

    Returns
    -------
    dict
        ``V_error``/``h_error``: ``{'rms', 'max', 'rms_last', 'max_last'}``
        [ft/s], [ft] over the whole run and over the last `last` seconds
        against the filtered reference, and ``end_vs_command``, the
        error at the end against the commanded V0 + dV, h0 + dh;
        ``alpha_peak`` [rad] (with the α command limits);
        ``actuators``: per φ and δe, ``min``, ``max``, ``peak_rate`` beside
        the limits, and ``time_saturated`` [s] (at a magnitude limit or at
        the rate limit, within 1e-6 relative); ``eta_peak`` per mode [-];
        ``late_peak_to_peak`` of φ [-], δe, α [rad] and Q [rad/s] over the
        last 60 s (a sustained oscillation shows here); ``tv`` (total
        variation) and ``final_deviation`` ((θ̂ + β − θ0)/|θ0| at the end)
        per estimate; ``transient`` per V and h
        (:func:`~iictrl.metrics.transient_metrics` of the step from
        the initial value to the commanded one: overshoot, settling time,
        peak error).
    """
    t = resp.time
    y = {n: resp.outputs[n] for n in resp.output_labels}
    tail = t >= t[-1] - last
    out = {"last_s": last, "transient": {}}
    for sig in ("V", "h"):
        e = y[sig] - y[sig + "_ref"]
        out[f"{sig}_error"] = {
            "rms": float(np.sqrt(np.mean(e ** 2))),
            "max": float(np.max(np.abs(e))),
            "rms_last": float(np.sqrt(np.mean(e[tail] ** 2))),
            "max_last": float(np.max(np.abs(e[tail])))}
        final = (settings.V0 + settings.dV if sig == "V" else
                 settings.h0 + settings.dh)
        # against the command too: the filtered reference may not have
        # reached it by the end of the run
        out[f"{sig}_error"]["end_vs_command"] = float(y[sig][-1] - final)
        out["transient"][sig] = transient_metrics(
            t, y[sig], y[sig + "_ref"], final, start=y[sig][0])
    w, lo, hi, rate = settings.filters["alpha"][:4]
    out["alpha_peak"] = {"max": float(np.max(y["alpha"])),
                         "min": float(np.min(y["alpha"])),
                         "command_limits": [float(lo), float(hi)]}
    dt = np.diff(t, append=t[-1])
    out["actuators"] = {}
    for name, lim in _limits(settings).items():
        x, xd = y[name], y[name + "_dot"]
        span = lim["upper"] - lim["lower"]
        at_mag = (x >= lim["upper"] - 1e-6 * span) | \
            (x <= lim["lower"] + 1e-6 * span)
        at_rate = np.abs(xd) >= lim["rate"] * (1 - 1e-6)
        out["actuators"][name] = {
            "min": float(x.min()), "max": float(x.max()),
            "lower": lim["lower"], "upper": lim["upper"],
            "peak_rate": float(np.abs(xd).max()), "rate_limit": lim["rate"],
            "time_saturated": float(np.sum(dt[at_mag | at_rate])),
            "within_limits": bool(x.max() <= lim["upper"] + 1e-9 * span
                                  and x.min() >= lim["lower"] - 1e-9 * span
                                  and np.abs(xd).max()
                                  <= lim["rate"] * (1 + 1e-9))}
    out["eta_peak"] = {k: float(np.max(np.abs(y[k])))
                       for k in ("eta1", "eta2", "eta3") if k in y}
    # sustained oscillation at the end: peak-to-peak over the last 60 s
    late = t >= t[-1] - 60.0
    out["late_peak_to_peak"] = {k: float(np.ptp(y[k][late]))
                                for k in ("phi", "delta_e", "alpha", "Q")}
    nominal = R.true_theta(calibrate_flexible())
    est = [n for n in resp.output_labels if n.startswith("est_")]
    out["tv"] = {n: float(np.sum(np.abs(np.diff(y[n])))) for n in est}
    out["final_deviation"] = {
        n: float((y[n][-1] - nominal[n[4:]]) / abs(nominal[n[4:]]))
        for n in est}
    return out


def ahv_hold_check(law="sigma", settings=AHVSettings(), hold=600.0,
                   window=100.0, backend=None):
    """Estimate drift over a long hold at the final condition.

    Runs the Fig. 5 case for ``settings.horizon + hold`` seconds (the
    references stay at their final values) and reports, per estimate, how
    far it moves in the last `window` seconds as a fraction of its range
    over the whole run. `backend` as in :func:`run_ahv`.

    Returns
    -------
    dict
        ``horizon`` [s], ``worst`` fraction and its estimate name,
        ``fractions`` per estimate.
    """
    resp = run_ahv("fig5", law, settings=settings,
                   horizon=settings.horizon + hold, dt=0.5, backend=backend)
    t = resp.time
    tail = t >= t[-1] - window
    fr = {}
    for n in resp.output_labels:
        if n.startswith("est_"):
            y = resp.outputs[n]
            rng = float(y.max() - y.min())
            move = float(y[tail].max() - y[tail].min())
            fr[n] = move / rng if rng > 0 else 0.0
    worst = max(fr, key=fr.get)
    return {"horizon": float(t[-1]), "window": window, "worst": fr[worst],
            "worst_estimate": worst, "fractions": fr}


#: Loop breaks of the AHV loop: name -> (cut, injected, returned).
AHV_BREAKS = {
    "delta_e": ({"actuators.delta_e_c": "delta_e_in"}, ["delta_e_in"],
                ["delta_e_c"]),
    "phi": ({"actuators.phi_c": "phi_in"}, ["phi_in"], ["phi_c"]),
    "mimo": ({"actuators.phi_c": "phi_in",
              "actuators.delta_e_c": "delta_e_in"},
             ["phi_in", "delta_e_in"], ["phi_c", "delta_e_c"]),
}


def ahv_operating_point(law="sigma", settings=AHVSettings(), settle=300.0,
                        plant="flexible", at="settled", backend=None):
    """Closed-loop operating point at which to freeze and linearize.

    With adaptation the loop has no unique equilibrium, so the estimates
    at the point are fixed explicitly by how the point is found:

    * ``at='settled'``: the state after flying level at (V0, h0) for
      `settle` s, i.e. where the adaptive loop itself settles (for the
      hard case the plant is not trimmed at the nominal point);
    * ``at='trim'``: the nominal trim of :func:`ahv_initial_state`, with
      the estimates at the nominal θ. It is an exact equilibrium only
      when the truth model is the design model (``plant='rigid'``,
      ``settings.uncertainty={}``); the residual says how far it is.

    For a point of a simulated run use :func:`~iictrl.margins.state_at`.

    Parameters
    ----------
    law : {'sigma', 'pure'}
    settings : AHVSettings
    settle : float
        Level-flight time [s] for ``at='settled'``.
    plant : {'flexible', 'rigid'}
    at : {'settled', 'trim'}
    backend : str, optional
        Simulation backend of the settling run
        (:func:`~iictrl.backends.compiled.for_backend`; default
        python-control's machinery; ``'auto'``: numba when installed, the
        same equations integrated in compiled code).

    Returns
    -------
    sys : OrderedInterconnectedSystem
    x_op, u_op : ndarray
    residual : float
        max |ẋ| of the non-adaptive states there (how close to an
        equilibrium the point is) [state units / s].

    Raises
    ------
    SimulationError
        If the loop is lost while settling (non-finite signal, vanishing
        ĝ).
    """
    if at not in ("settled", "trim"):
        raise ValueError(f"at must be 'settled' or 'trim', got {at!r}")
    if at == "settled" and not settle > 0:
        raise ValueError(f"settle must be > 0 [s], got {settle!r}")
    sys = ahv_closed_loop(law, settings, plant)
    x0, _ = ahv_initial_state(sys, settings)
    u_op = np.zeros(sys.ninputs)
    u_op[sys.input_labels.index("V_r")] = settings.V0
    u_op[sys.input_labels.index("h_r")] = settings.h0
    if at == "trim":
        x_op = x0
    else:
        T = np.linspace(0.0, settle, int(settle / 0.5) + 1)
        resp = simulate(for_backend(sys, backend), T,
                        {"V_r": settings.V0, "h_r": settings.h0}, x0,
                        rtol=settings.rtol, atol=settings.atol)
        x_op = resp.states[:, -1]
    dx = sys.dynamics(0.0, x_op, u_op)
    keep = [j for j, n in enumerate(sys.state_labels) if "thetahat" not in n]
    return sys, x_op, u_op, float(np.max(np.abs(dx[keep])))


def ahv_margins(law="sigma", settings=AHVSettings(), freeze="integrators",
                point=None):
    """Frozen-loop margins of the AHV loop at each actuator input and MIMO.

    Parameters
    ----------
    law : {'sigma', 'pure'}
    settings : AHVSettings
        ``settings.uncertainty`` selects the case (``{}`` nominal,
        ``'paper'`` the hard case).
    freeze : {'integrators', 'estimates', 'none'}
        See :mod:`iictrl.margins` (``'none'``: the adaptive loop itself).
    point : tuple, optional
        ``(sys, x_op, u_op, residual)`` from :func:`ahv_operating_point`
        (computed if not given), or any point of `sys`, for example from
        :func:`~iictrl.margins.state_at`.

    Returns
    -------
    dict
        ``{break: margins}`` for 'delta_e', 'phi' (the other loop closed)
        and 'mimo' (see :func:`~iictrl.margins.loop_margins`), plus
        ``operating_point_residual``.
    """
    from ..margins import loop_margins
    sys, x_op, u_op, residual = point or ahv_operating_point(law, settings)
    out = {"operating_point_residual": residual, "freeze": freeze,
           "law": law}
    for name, L in ahv_loop_transfers(sys, x_op, u_op, freeze).items():
        out[name] = loop_margins(L)
    return out


def ahv_margins_along(law="sigma", settings=AHVSettings(),
                      freeze="integrators", times=None, every=0.5,
                      horizon=None, plant="flexible", backend="auto"):
    """Frozen-loop margins at instants of the Fig. 5 manoeuvre.

    The margins at a settled point miss the transient: with the
    estimates moving and φ, δe away from trim, the frozen loop can have
    less margin during the climb than after it. This flies the Fig. 5
    manoeuvre (:func:`run_ahv`, the case of ``settings.uncertainty``)
    and freezes the loop every `every` s (and at the end), with
    :func:`~iictrl.margins.margins_along` at each break of
    :data:`AHV_BREAKS`. During the climb the throttle command sits at its
    limit φ = 1.2: the δe loop is then taken as it is (φ constant), the
    φ loop has no linear loop there and is skipped at those instants
    with the reason; ``limits`` lists the active limits per instant.

    Parameters
    ----------
    law : {'sigma', 'pure'}
    settings : AHVSettings
    freeze : {'integrators', 'estimates', 'none'}
    times : sequence of float, optional
        The instants [s] (default every `every` s from `every` to the
        horizon, and the horizon).
    every : float
        Spacing of the default instants [s], > 0.
    horizon : float, optional
        Override of the horizon [s].
    plant : {'flexible', 'rigid'}
    backend : str, optional
        Backend of the run (default 'auto': numba when installed).

    Returns
    -------
    dict
        :func:`~iictrl.margins.margins_along`'s, with ``law``,
        ``freeze`` and ``horizon``.
    """
    from ..margins import margins_along
    if not every > 0:
        raise ValueError(f"every must be > 0 [s], got {every!r}")
    s = settings
    horizon = s.horizon if horizon is None else float(horizon)
    resp = run_ahv("fig5", law, settings=s, horizon=horizon, plant=plant,
                   backend=backend)
    if times is None:
        times = list(np.arange(every, horizon, every)) + [horizon]
    sys = ahv_closed_loop(law, s, plant)
    loops = {name: functools.partial(_ahv_break, sys, name, freeze)
             for name in AHV_BREAKS}
    out = margins_along(resp, times, loops,
                        limits=functools.partial(_limit_names, sys))
    return {"law": law, "freeze": freeze, "horizon": horizon, **out}


def _ahv_break(sys, name, freeze, x_op, u_op):
    """The frozen loop of one break of :data:`AHV_BREAKS` at a point; a
    saturated command filter elsewhere is allowed (its channel is then
    constant: the loop as it is there), one in the break's own path
    gives an identically zero loop, which margins_along skips."""
    from ..margins import frozen_loop, loop_transfer
    cut, inject, returned = AHV_BREAKS[name]
    fr, xo, uo = frozen_loop(sys, x_op, u_op, freeze, cut=cut)
    return loop_transfer(fr, xo, uo, inject, returned, allow_saturated=True)


def _limit_names(sys, x_op, u_op):
    from ..filters import active_limits
    return [f"{a['filter']} {a['channel']} at its {a['limit']} limit "
            f"{a['bound']:g}" for a in active_limits(sys, x_op, u_op)]


def ahv_loop_transfers(sys, x_op, u_op, freeze="integrators"):
    """Frozen loop transfers L(s) of the AHV loop at each break.

    Returns
    -------
    dict
        ``{'delta_e', 'phi', 'mimo': StateSpace}`` (see :data:`AHV_BREAKS`).
    """
    from ..margins import frozen_loop, loop_transfer
    out = {}
    for name, (cut, inject, returned) in AHV_BREAKS.items():
        fr, xo, uo = frozen_loop(sys, x_op, u_op, freeze, cut=cut)
        out[name] = loop_transfer(fr, xo, uo, inject, returned)
    return out


def scaled_adaptation(settings, sigma_scale=1.0, r_scale=1.0):
    """Settings with every adaptation gain r and every σ scaled.

    In :class:`AHVSettings` r_j ∝ κ and σ_j = 1/(τ r_j) (see
    :func:`~iictrl.studies.ahv_control.gains_from_scales`), so r → r_scale·r
    and σ → sigma_scale·σ is κ → r_scale·κ and τ → τ/(sigma_scale·r_scale).

    Parameters
    ----------
    settings : AHVSettings
    sigma_scale : float
        >= 0; 0 is σ = 0, which is the pure law (``law='pure'``, which
        ignores τ): τ is then left unchanged.
    r_scale : float
        > 0.

    Returns
    -------
    AHVSettings
    """
    import dataclasses
    if not (np.isfinite(sigma_scale) and sigma_scale >= 0):
        raise ValueError(f"sigma_scale must be finite and >= 0, got "
                         f"{sigma_scale!r}")
    if not (np.isfinite(r_scale) and r_scale > 0):
        raise ValueError(f"r_scale must be finite and > 0, got {r_scale!r}")
    kappa = {k: v * r_scale for k, v in settings.kappa.items()}
    entries = {k: v * r_scale for k, v in settings.kappa_entries.items()}
    # sigma_scale 0: τ is left as it is; the pure law does not read it
    tau = {k: (v / (sigma_scale * r_scale) if sigma_scale > 0 else v)
           for k, v in settings.tau.items()}
    return dataclasses.replace(settings, kappa=kappa, kappa_entries=entries,
                               tau=tau)


def ahv_margin_sweep(sigma_scales=(0.25, 0.5, 1.0, 2.0, 4.0),
                     r_scales=(0.5, 1.0, 2.0), settings=AHVSettings(),
                     plant="flexible", at="settled", settle=150.0,
                     freezes=("integrators", "estimates", "none"),
                     grid=False, settled_tol=1e-3, backend=None):
    """Frozen-loop margins as σ and the adaptation gains r change.

    Every configuration (σ·sigma_scale, r·r_scale; see
    :func:`scaled_adaptation`; sigma_scale 0 is the pure law) gets its
    own operating point (:func:`ahv_operating_point` with `at` and
    `settle`), then the margins of every break under every freezing.

    Parameters
    ----------
    sigma_scales, r_scales : sequence of float
    settings : AHVSettings
        The base design (and the case, ``settings.uncertainty``).
    plant : {'flexible', 'rigid'}
    at : {'settled', 'trim'}
        ``'trim'`` needs no simulation and is an exact equilibrium for
        every σ and r with ``plant='rigid'`` and ``uncertainty={}``.
    settle : float
        Level-flight time [s] for ``at='settled'``.
    freezes : sequence of str
        From :data:`~iictrl.margins.LINEARIZATIONS`.
    grid : bool
        False: one factor at a time around (1, 1); True: the full grid.
    settled_tol : float
        An operating point whose residual max |ẋ| exceeds this is
        reported with status ``'not settled'`` (the loop is still moving:
        a slow transient or a limit cycle) [state units / s].
    backend : str, optional
        Simulation backend of the settling runs, as
        :func:`ahv_operating_point` takes it.

    Returns
    -------
    list of dict
        Rows of :func:`~iictrl.margins.margins_table` with the columns
        ``sigma_scale``, ``r_scale``, ``freeze``, ``status`` ('ok', 'not
        settled' or 'lost') and ``residual``; a lost configuration (the
        run stopped while settling) has one row with loop None and the
        ``reason``.
    """
    from ..errors import SimulationError
    from ..margins import sweep_configurations, sweep_rows
    configs = sweep_configurations(sigma_scales, r_scales, freezes, grid)
    return sweep_rows(
        configs, freezes,
        lambda ss, rs: ahv_operating_point(
            "sigma" if ss > 0 else "pure",
            scaled_adaptation(settings, ss, rs), settle, plant, at,
            backend),
        lambda fz, pt: ahv_margins(freeze=fz, point=pt),
        settled_tol=settled_tol, lost=(SimulationError,))


def ahv_delayed_loop(tau, law="sigma", settings=AHVSettings(), order=3):
    """The Fig. 5 loop with an input delay of `tau` seconds at δe.

    A Padé approximation of the given order sits between the elevator
    command filter and the elevator actuator.

    Returns
    -------
    sys : OrderedInterconnectedSystem
    x0 : ndarray
        The usual initial state, the delay block at rest on δe_c(0).
    """
    if not tau > 0:
        raise ValueError(f"tau must be > 0 [s], got {tau!r}")
    base = ahv_closed_loop(law, settings)
    num, den = ct.pade(float(tau), int(order))
    delay = ct.ss(ct.tf(num, den), inputs="delta_e_c",
                  outputs="delta_e_c_delayed", name="delay")
    delay = ct.ss(delay.A, delay.B, delay.C, delay.D, inputs="delta_e_c",
                  outputs="delta_e_c_delayed",
                  states=[f"d{k}" for k in range(delay.nstates)],
                  name="delay")
    blocks = list(base.syslist)
    blocks.insert(-1, delay)
    sys = rebuild(base, blocks,
                  aliases={"actuators.delta_e_c": "delta_e_c_delayed"},
                  name=f"{base.name}_delay")
    x0_base, _ = ahv_initial_state(base, settings)
    vals = {}
    for blk, so in zip(base.syslist, base.state_offset):
        for k, st in enumerate(blk.state_labels):
            vals[f"{blk.name}.{st}"] = x0_base[so + k]
    xd = rest_state(delay, vals["delta_e_filter.delta_e_c"])
    for k in range(delay.nstates):
        vals[f"delay.d{k}"] = xd[k]
    return sys, initial_state(sys, vals)


def ahv_pitch_recovery(params, settings=AHVSettings(), reaction=0.0,
                       phi=None, horizon=3.0, alpha_limit=np.deg2rad(10.0)):
    """Whether full nose-down elevator arrests a vehicle's pitch-up from
    the nominal trim: an upper bound on what any controller can do.

    The truth model `params` with its actuators, open loop, starts at the
    nominal vehicle's trim (plant and actuators, as ``start='nominal-trim'``).
    The elevator command stays at the nominal trim deflection for
    `reaction` seconds, then goes to the actuator's upper limit (+30°,
    full nose-down, through the 60°/s rate limit); the throttle command is
    held at `phi`. The short-period pair is cooperative (∂α̇/∂Q = 1 and
    ∂Q̇/∂α ∝ ∂C_M/∂α > 0 on this statically unstable airframe; a larger δe
    lowers Q̇ and raises the lift), so no elevator history gives a lower
    α(t) than this one over the few seconds considered (the speed, γ and
    flexible states move little then): when it does not arrest the
    pitch-up, no controller with this actuator can.

    Parameters
    ----------
    params : AHVParameters
        The truth vehicle (ΔC applied).
    settings : AHVSettings, optional
        V0 and h0 of the trim.
    reaction : float, optional
        Delay before the elevator command goes to its limit [s], >= 0.
    phi : float, optional
        Throttle command held throughout [-], within the actuator's
        [0.05, 1.2] (default the nominal trim's).
    horizon : float, optional
        Simulated time [s], > reaction.
    alpha_limit : float, optional
        The pitch-up counts as arrested when Q turns negative before α
        exceeds this [rad], > 0 (default 10°, the α command limit).

    Returns
    -------
    dict
        ``arrested`` (bool), ``t_arrest`` [s] (None when not arrested),
        ``alpha_peak`` [rad] (up to the arrest, or over the run),
        ``reaction`` [s] and ``phi`` [-]; ``departed`` True when the
        solver stopped on a departed vehicle (then judged on the first
        half of the run, recursively).
    """
    reaction = float(nonnegative(reaction, "reaction [s]"))
    horizon = float(positive(horizon, "horizon [s]"))
    if not horizon > reaction:
        raise ValueError(f"horizon must exceed reaction ({reaction:g} s), "
                         f"got {horizon:g} s")
    alpha_limit = float(positive(alpha_limit, "alpha_limit [rad]"))
    lim = ACTUATOR_LIMITS["phi"]
    if phi is not None and not lim["lower"] <= phi <= lim["upper"]:
        raise ValueError(f"phi must be within the actuator's "
                         f"[{lim['lower']:g}, {lim['upper']:g}], got {phi!r}")
    # the nominal-trim start of the closed loop, plant and actuators only
    vals, start = ahv_start_values(settings)
    phi = start.inputs["phi"] if phi is None else float(phi)
    body = ahv_flexible(params)
    ol = ct.interconnect(
        [body, ahv_actuators()],
        inplist=["actuators.phi_c", "actuators.delta_e_c"],
        inputs=["phi_c", "delta_e_c"],
        outlist=["ahv.alpha", "ahv.Q"], outputs=["alpha", "Q"],
        connections=[["ahv.phi", "actuators.phi"],
                     ["ahv.delta_e", "actuators.delta_e"]],
        check_unused=False)
    # the actuators at rest on the trim deflections, whatever the design
    # models them as (the paper's design has no actuators block states)
    x0 = initial_state(ol, {**{k: v for k, v in vals.items()
                               if k.split(".")[0] == "ahv"},
                            "actuators.phi": start.inputs["phi"],
                            "actuators.delta_e": start.inputs["delta_e"]})
    T = np.linspace(0.0, horizon, int(round(horizon / 0.005)) + 1)
    up = ACTUATOR_LIMITS["delta_e"]["upper"]
    U = np.vstack([np.full_like(T, phi),
                   np.where(T < reaction, start.inputs["delta_e"], up)])
    try:
        resp = ct.input_output_response(
            ol, T, U, x0, solve_ivp_kwargs=dict(rtol=1e-8, atol=1e-10,
                                                max_step=0.005))
    except RuntimeError as exc:
        # the solver stops once the open-loop vehicle has departed far
        # beyond the α limit (α of 100s of degrees); the first half of
        # the run tells whether the pitch-up was arrested before that
        if horizon / 2.0 <= reaction + 0.05:
            raise RuntimeError(f"ahv_pitch_recovery: the open-loop run "
                               f"failed before the pitch-up could be "
                               f"judged: {exc}") from exc
        out = ahv_pitch_recovery(params, settings, reaction, phi,
                                 horizon / 2.0, alpha_limit)
        if not out["arrested"]:
            out["departed"] = True
        return out
    alpha, Q = resp.outputs
    down = np.flatnonzero((T > reaction) & (Q < 0.0))
    end = down[0] + 1 if len(down) else len(T)
    peak = float(alpha[:end].max())
    arrested = bool(len(down) and peak < alpha_limit)
    return {"arrested": arrested,
            "t_arrest": float(T[down[0]]) if arrested else None,
            "alpha_peak": peak, "reaction": reaction, "phi": phi}


def ahv_unrecoverable(params, settings=AHVSettings()):
    """Why no controller with this actuator holds a vehicle started at
    the nominal trim, or None.

    :func:`ahv_pitch_recovery` with the best any controller could do:
    the elevator command at its nose-down limit and the throttle command
    at its minimum from t = 0 (through the actuators' dynamics and rate
    limits). When even that does not arrest the pitch-up, the vehicle is
    lost from this start whatever the loop.

    Returns
    -------
    str or None
        The reason (with the α peak reached), or None when the pitch-up
        can be arrested.
    """
    lower = float(ACTUATOR_LIMITS["phi"]["lower"])
    out = ahv_pitch_recovery(params, settings, reaction=0.0, phi=lower)
    if out["arrested"]:
        return None
    return (f"from the nominal trim, full nose-down elevator and minimum "
            f"throttle at t = 0 do not arrest the pitch-up (alpha reaches "
            f"{np.rad2deg(out['alpha_peak']):.3g} deg"
            f"{', the vehicle departs' if out.get('departed') else ''}): "
            f"no controller with this actuator holds it")


def ahv_delay_margin_by_simulation(law="sigma", settings=AHVSettings(),
                                   tau_max=0.2, iterations=7, order=3,
                                   method="LSODA"):
    """Largest δe input delay the nonlinear Fig. 5 run tolerates.

    Bisection on τ in (0, tau_max]: a run "keeps stability" when it
    finishes (no non-finite signal, no vanishing ĝ), its errors over the
    last 30 s stay within 10x the undelayed run's bounds (1 ft/s and
    10 ft, the acceptance values) and δe does not oscillate (peak to peak
    over the last 60 s below 1 deg).

    The Padé poles (about 2·order/τ) make the loop stiff for small τ,
    hence the default LSODA.

    Returns
    -------
    dict
        ``stable_up_to`` and ``unstable_from`` [s] (the bracket), the
        ``runs`` (τ, verdict, reason), the Padé ``order``.
    """
    import warnings

    def verdict(tau):
        sys, x0 = ahv_delayed_loop(tau, law, settings, order)
        T = np.arange(0, settings.horizon + 1e-9, 0.05)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                resp = simulate(sys, T, {"V_r": settings.V0 + settings.dV,
                                         "h_r": settings.h0 + settings.dh},
                                x0, method=method, rtol=settings.rtol,
                                atol=settings.atol)
        except Exception as exc:          # a lost loop stops the run
            return False, f"{type(exc).__name__}: {str(exc)[:120]}"
        m = ahv_metrics(resp, settings)
        ok = (m["V_error"]["max_last"] < 10.0
              and m["h_error"]["max_last"] < 100.0
              and m["late_peak_to_peak"]["delta_e"] < np.deg2rad(1.0))
        return ok, (f"last 30 s max |dV| {m['V_error']['max_last']:.3g}, "
                    f"|dh| {m['h_error']['max_last']:.3g}, δe p-p "
                    f"{np.degrees(m['late_peak_to_peak']['delta_e']):.3g} "
                    f"deg")

    runs = []
    ok, why = verdict(tau_max)
    runs.append((tau_max, ok, why))
    if ok:
        return {"stable_up_to": tau_max, "unstable_from": None,
                "runs": runs, "order": order}
    lo, hi = 0.0, tau_max
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        ok, why = verdict(mid)
        runs.append((mid, ok, why))
        lo, hi = (mid, hi) if ok else (lo, mid)
    return {"stable_up_to": lo, "unstable_from": hi, "runs": runs,
            "order": order}
