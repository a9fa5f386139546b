"""The mass-damper-spring study of the paper's §4.1 (Figs. 2 and 3).

Every setting is the one fixed in docs/method.md ("The mass-damper-spring
study: the settings"); the paper itself does not state the constraint
values, filter and prefilter settings or the noise sample time.

The loop is drawn in :func:`mds_closed_loop`.
"""

import warnings
from dataclasses import dataclass, asdict

import numpy as np

from .._limits import run_signals, time_grid
from ..adaptive import StepGains, TheoremAssumptionWarning
from ..backstepping import ii_controller
from ..backends.compiled import for_backend
from ..filters import command_filter, reference_prefilter
from ..metrics import transient_metrics
from ..plants.mds import mds_plant, mds_strict_feedback_model, \
    mds_true_parameters
from ..simulation import simulate
from ..wiring import closed_loop, initial_state

__all__ = ["MDSSettings", "LAWS", "CASES", "mds_closed_loop", "mds_noise",
           "run_mds", "mds_metrics", "ESTIMATES", "mds_seed_study",
           "summarize_metrics", "mds_operating_point", "mds_loop_transfer",
           "mds_margins", "mds_margin_sweep", "transient_metrics"]

#: The two adaptive laws compared in the paper.
LAWS = ("sigma", "pure")
#: The two cases: Fig. 2 (Δ = 0) and Fig. 3 (Gaussian noise Δ).
CASES = ("fig2", "fig3")
#: Names of the estimate outputs, θ_1 (3 entries) then θ_2.
ESTIMATES = ("est_kp_m", "est_kv_m", "est_d_m", "est_inv_m")


@dataclass(frozen=True)
class MDSSettings:
    """Settings of the MDS study (docs/method.md); units SI.

    Attributes
    ----------
    m, k_p, k_v, d : float
        Plant (30): mass [kg], stiffness [N/m], damping [N·s/m],
        disturbance force [N].
    theta_hat0 : tuple
        θ̂(0) for [k_p/m, k_v/m, d/m, 1/m].
    k1, k2 : float
        Backstepping gains [1/s].
    r : tuple
        Diagonal of the adaptation gain over the 4 estimates.
    sigma : tuple
        σ per estimate for the σ-modification law (the pure law uses 0).
    theta_c : tuple
        σ-centre θ0 (paper: 0).
    reference : float
        Unit step amplitude [m].
    prefilter_omega, prefilter_zeta : float
        Reference prefilter [rad/s], [-].
    x2_omega, x2_zeta, x2_limit, x2_rate : float
        Command filter of x_2c: [rad/s], [-], |x_2c| <= [m/s],
        |ẋ_2c| <= [m/s²].
    u_omega, u_zeta, u_limit, u_rate : float
        Command filter of u_c: [rad/s], [-], |u_c| <= [N], |u̇_c| <= [N/s].
    horizon : float
        Simulated time [s].
    noise_variance : float
        Variance of Δ in the Fig. 3 case [N²].
    noise_dt : float
        Sample-and-hold time of Δ [s]; also the output grid.
    g_min : float
        Guard |ĝ_2| >= g_min [1/kg] (the true 1/m is 0.2).
    rtol, atol : float
        Solver tolerances (RK45).
    """

    m: float = 5.0
    k_p: float = 1.0
    k_v: float = 1.0
    d: float = 1.0
    theta_hat0: tuple = (1.0, 1.0, 1.0, 2.0)
    k1: float = 10.0
    k2: float = 5.0
    r: tuple = (0.1, 0.1, 0.1, 0.01)
    sigma: tuple = (2.0, 2.0, 2.0, 0.1)
    theta_c: tuple = (0.0, 0.0, 0.0, 0.0)
    reference: float = 1.0
    prefilter_omega: float = 2.0
    prefilter_zeta: float = 1.0
    x2_omega: float = 40.0
    x2_zeta: float = 1.0
    x2_limit: float = 0.8
    x2_rate: float = 5.0
    u_omega: float = 40.0
    u_zeta: float = 1.0
    u_limit: float = 3.0
    u_rate: float = 30.0
    horizon: float = 30.0
    noise_variance: float = 500.0
    noise_dt: float = 1e-3
    g_min: float = 1e-3
    rtol: float = 1e-8
    atol: float = 1e-10

    def limits(self):
        """``{signal: limit}`` of the constrained signals."""
        return {"x2_c": self.x2_limit, "x2_c_dot": self.x2_rate,
                "u_c": self.u_limit, "u_c_dot": self.u_rate}

    def true_parameters(self):
        """True θ by estimate output name."""
        theta = mds_true_parameters(self.m, self.k_p, self.k_v, self.d)
        return {f"est_{p}": val for p, val in theta.items()}

    def to_dict(self):
        """Plain-dict form (for JSON)."""
        return asdict(self)


def mds_closed_loop(law="sigma", settings=MDSSettings(), modification=None,
                    estimator="ii"):
    """Build the closed MDS loop of Fig. 2/3 for one adaptive law.

    The loop, built only from the generic blocks::

                  +-----------+  x_d, x_d_dot  +--------------------------+
         r ------>| prefilter |--------------->|                          |
                  +-----------+                |   ctrl  (ii_controller)  |
                                       x2_c,   |   states θ̂ (4), ξ1, ξ2   |
               +-----------+  x2_c_dot         |                          |
         +---->| x2_filter |------------------>|                          |
         |     +-----------+                   |                          |
         +------------------------------ x2_cd-|                          |
         |     +-----------+   u_c             |                          |
         +---->| u_filter  |--------+--------->|                          |
         |     +-----------+        |          +--------------------------+
         +----------------------------------------- u_cd       ^   ^
                                    |                          |   |
                                    v u      +-----+   x1, x2  |   |
                         Delta ------------->| mds |-----------+---+
                                             +-----+

    (the filter inputs x2_cd and u_cd come from the controller; u = u_c.)

    Parameters
    ----------
    law : {'sigma', 'pure'}
        σ-modification (settings.sigma) or pure I&I (σ = 0).
    settings : MDSSettings, optional

    modification, estimator : optional
        Robust modification and estimator of the adaptive step (see
        :class:`~iictrl.adaptive.StepGains`; default the paper's law).

    Returns
    -------
    OrderedInterconnectedSystem
        Inputs ``r`` [m] (raw reference) and ``Delta`` [N]; outputs every
        block's signals (``x1``, ``x2``, ``x_d``, ``x2_c``, ``u_c``,
        estimates, ...).
    """
    if law not in LAWS:
        raise ValueError(f"law must be one of {LAWS}, got {law!r}")
    s = settings
    sigma = s.sigma if law == "sigma" else 0.0
    with warnings.catch_warnings():
        # law='pure' asks for σ = 0, the paper's comparison outside
        # Theorem 1: not repeated as a warning
        warnings.simplefilter("ignore", TheoremAssumptionWarning)
        gains = [StepGains(k=s.k1),
                 StepGains(k=s.k2, r=s.r, sigma=sigma, theta_c=s.theta_c,
                           theta_hat0=s.theta_hat0, g_min=s.g_min,
                           modification=modification, estimator=estimator)]
    ctrl = ii_controller(mds_strict_feedback_model(), gains, name="ctrl")
    blocks = [
        reference_prefilter(s.prefilter_omega, s.prefilter_zeta),
        ctrl,
        command_filter("x2_cd", s.x2_omega, s.x2_zeta, -s.x2_limit,
                       s.x2_limit, s.x2_rate),
        command_filter("u_cd", s.u_omega, s.u_zeta, -s.u_limit, s.u_limit,
                       s.u_rate),
        mds_plant(s.m, s.k_p, s.k_v, s.d),
    ]
    # Δ = 0 unless given: the Fig. 2 case
    return closed_loop(blocks, aliases={"mds.u": "u_c"}, inputs=["r", "Delta"],
                       defaults={"Delta": 0.0}, name=f"mds_{law}")


def mds_noise(seed, settings=MDSSettings(), horizon=None):
    """Samples of Δ for the Fig. 3 case, reproducible from `seed`.

    Zero-mean Gaussian, variance ``settings.noise_variance`` [N²], one
    sample per ``settings.noise_dt`` held constant (zero-order hold).

    Returns
    -------
    T : ndarray
        Sample times 0, dt, ..., horizon [s].
    Delta : ndarray
        Δ(T[k]) [N], held on [T[k], T[k+1]).
    """
    horizon = settings.horizon if horizon is None else horizon
    T = time_grid(horizon, settings.noise_dt, 2)
    rng = np.random.default_rng(seed)
    return T, rng.normal(0.0, np.sqrt(settings.noise_variance), len(T))


def run_mds(case="fig2", law="sigma", seed=0, settings=MDSSettings(),
            horizon=None, backend=None):
    """Simulate one case of the MDS study.

    Parameters
    ----------
    case : {'fig2', 'fig3'}
        Δ = 0, or Gaussian noise (:func:`mds_noise`).
    law : {'sigma', 'pure'}
    seed : int, optional
        Noise seed (Fig. 3 case only).
    settings : MDSSettings, optional
    horizon : float, optional
        Override of ``settings.horizon`` [s].
    backend : str, optional
        Simulation backend, see :func:`iictrl.backends.compiled.for_backend`
        (default: the interconnected system itself).

    Returns
    -------
    TimeResponseData
        On the grid 0, noise_dt, ..., horizon.
    """
    if case not in CASES:
        raise ValueError(f"case must be one of {CASES}, got {case!r}")
    sys = mds_closed_loop(law, settings)
    # the run's arrays, checked before the grid is made
    time_grid(settings.horizon if horizon is None else horizon,
              settings.noise_dt, run_signals(sys))
    T, noise = mds_noise(seed, settings, horizon)
    if case == "fig2":
        U = {"r": settings.reference}
        hold = "linear"           # inputs constant: one solver run
    else:
        U = {"r": settings.reference, "Delta": noise}
        hold = "zoh"
    return simulate(for_backend(sys, backend), T, U, initial_state(sys),
                    hold=hold, rtol=settings.rtol, atol=settings.atol)


def _total_variation(y):
    return float(np.sum(np.abs(np.diff(y))))


def mds_metrics(resp, settings=MDSSettings(), t_settle=5.0):
    """Metrics of one MDS run.

    Parameters
    ----------
    resp : TimeResponseData
        A run of :func:`run_mds`.
    settings : MDSSettings, optional
        Gives the limits.
    t_settle : float, optional
        Start of the error window [s] (default 5); a run shorter than
        2·t_settle uses its second half instead (reported as
        ``t_settle``).

    Returns
    -------
    dict
        ``rms_error``, ``max_error`` (of x1 − x_d for t >= `t_settle` [m]),
        ``tv_u_c`` (total variation of u_c on the output grid [N]),
        ``tv`` per estimate, ``final`` estimate values, ``limits``:
        ``{signal: {'max_abs', 'limit', 'respected'}}`` for x2_c, ẋ2_c,
        u_c, u̇_c, and ``transient``
        (:func:`~iictrl.metrics.transient_metrics` of x1 against the
        reference step: overshoot, settling time, peak error over the
        whole run).
    """
    t = resp.time
    t_settle = min(float(t_settle), float(t[-1]) / 2)
    y = {name: resp.outputs[name] for name in resp.output_labels}
    after = t >= t_settle
    err = (y["x1"] - y["x_d"])[after]
    out = {
        "t_settle": t_settle,
        "rms_error": float(np.sqrt(np.mean(err ** 2))),
        "max_error": float(np.max(np.abs(err))),
        "tv_u_c": _total_variation(y["u_c"]),
        "tv": {p: _total_variation(y[p]) for p in ESTIMATES},
        "final": {p: float(y[p][-1]) for p in ESTIMATES},
        "x1_final": float(y["x1"][-1]),
        "limits": {},
    }
    for sig, lim in settings.limits().items():
        m = float(np.max(np.abs(y[sig])))
        out["limits"][sig] = {"max_abs": m, "limit": lim,
                              "respected": bool(m <= lim * (1 + 1e-9))}
    out["transient"] = transient_metrics(t, y["x1"], y["x_d"],
                                         settings.reference)
    return out


def _seed_metrics(args):
    law, seed, settings, horizon, backend = args
    resp = run_mds("fig3", law, seed=seed, settings=settings, horizon=horizon,
                   backend=backend)
    return law, seed, mds_metrics(resp, settings)


def mds_seed_study(seeds, laws=LAWS, settings=MDSSettings(), horizon=None,
                   workers=None, backend=None):
    """Fig. 3 case over several noise seeds, for each law.

    Parameters
    ----------
    seeds : sequence of int
        Noise seeds.
    laws : sequence of str, optional
        Laws to run (default both).
    settings : MDSSettings, optional
    horizon : float, optional
        Override of the horizon [s].
    workers : int, optional
        Worker processes (default: the number of CPUs; 1 runs in this
        process).
    backend : str, optional
        Simulation backend of each run, as :func:`run_mds` takes it
        (default the loop as built; ``'auto'``: numba when installed).

    Returns
    -------
    dict
        ``{law: [metrics per seed, in seed order]}`` (see
        :func:`mds_metrics`).
    """
    import os
    jobs = [(law, int(seed), settings, horizon, backend) for law in laws
            for seed in seeds]
    workers = (os.cpu_count() or 1) if workers is None else int(workers)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if workers == 1:
        results = [_seed_metrics(job) for job in jobs]
    else:
        from concurrent.futures import ProcessPoolExecutor
        with ProcessPoolExecutor(max_workers=workers) as pool:
            results = list(pool.map(_seed_metrics, jobs))
    out = {law: [] for law in laws}
    for law, seed, metrics in results:
        metrics["seed"] = seed
        out[law].append(metrics)
    return out


def summarize_metrics(runs):
    """Median, 10th and 90th percentile, min and max of scalar metrics.

    Parameters
    ----------
    runs : list of dict
        Metrics of several runs (from :func:`mds_metrics`).

    Returns
    -------
    dict
        ``{metric: {'median', 'p10', 'p90', 'min', 'max'}}`` for
        ``rms_error``, ``max_error``, ``tv_u_c``, ``tv_<estimate>`` and
        ``max_abs_<constrained signal>``.
    """
    rows = {}
    for m in runs:
        flat = {"rms_error": m["rms_error"], "max_error": m["max_error"],
                "tv_u_c": m["tv_u_c"]}
        flat.update({f"tv_{p}": val for p, val in m["tv"].items()})
        flat.update({f"max_abs_{s}": val["max_abs"]
                     for s, val in m["limits"].items()})
        for key, val in flat.items():
            rows.setdefault(key, []).append(val)
    return {key: {"median": float(np.median(v)),
                  "p10": float(np.percentile(v, 10)),
                  "p90": float(np.percentile(v, 90)),
                  "min": float(np.min(v)), "max": float(np.max(v))}
            for key, v in rows.items()}


def mds_operating_point(law="sigma", settings=MDSSettings(), t=None):
    """Closed-loop point at which to freeze and linearize the MDS loop.

    The state of the Fig. 2 run (Δ = 0, unit step) at time `t` (default
    the end of the horizon). It is not an exact equilibrium of the
    adaptive loop: θ̂ still moves slowly, and with the paper's θ0 = 0 the
    σ-law's own equilibrium would have ĝ_2 = 0 (see the tests); the
    residual reports max |ẋ| of the non-adaptive states.

    Returns
    -------
    sys : OrderedInterconnectedSystem
    x_op, u_op : ndarray
    residual : float
        [state units / s].
    """
    from ..margins import state_at
    s = settings
    t = s.horizon if t is None else float(t)
    if not 0 < t <= s.horizon:
        raise ValueError(f"t must lie in (0, {s.horizon:g}] s (the "
                         f"horizon), got {t!r}")
    sys = mds_closed_loop(law, s)
    resp = simulate(sys, np.linspace(0.0, t, max(int(t * 10), 2) + 1),
                    {"r": s.reference}, rtol=s.rtol, atol=s.atol)
    x_op, _ = state_at(resp, t)
    u_op = np.zeros(sys.ninputs)
    u_op[sys.input_labels.index("r")] = s.reference
    dx = sys.dynamics(t, x_op, u_op)
    keep = [j for j, n in enumerate(sys.state_labels) if "thetahat" not in n]
    return sys, x_op, u_op, float(np.max(np.abs(dx[keep])))


def mds_loop_transfer(sys, x_op, u_op, freeze="integrators"):
    """Frozen loop transfer L(s) of the MDS loop broken at the plant input u.

    Returns
    -------
    StateSpace
        Input ``u_in`` (injected at u), output ``u_c`` (what the loop
        would have applied), L = −G.
    """
    from ..margins import frozen_loop, loop_transfer
    fr, xo, uo = frozen_loop(sys, x_op, u_op, freeze, cut={"mds.u": "u_in"})
    return loop_transfer(fr, xo, uo, ["u_in"], ["u_c"])


def mds_margins(law="sigma", settings=MDSSettings(), freeze="integrators",
                point=None):
    """Frozen-loop margins of the MDS loop broken at u.

    Parameters
    ----------
    law : {'sigma', 'pure'}
    settings : MDSSettings
    freeze : {'integrators', 'estimates', 'none'}
    point : tuple, optional
        ``(sys, x_op, u_op, residual)`` (default
        :func:`mds_operating_point`).

    Returns
    -------
    dict
        ``{'u': margins}`` (:func:`~iictrl.margins.loop_margins`), plus
        ``operating_point_residual``, ``freeze`` and ``law``.
    """
    from ..margins import loop_margins
    sys, x_op, u_op, residual = point or mds_operating_point(law, settings)
    return {"operating_point_residual": residual, "freeze": freeze,
            "law": law, "u": loop_margins(mds_loop_transfer(
                sys, x_op, u_op, freeze))}


def mds_margin_sweep(sigma_scales=(0.0, 0.25, 1.0, 4.0),
                     r_scales=(0.25, 1.0, 4.0), settings=MDSSettings(),
                     freezes=("integrators", "estimates"), grid=False):
    """MDS frozen-loop margins as σ and r are scaled.

    Each configuration (σ·sigma_scale, r·r_scale, every entry; 0 is the
    pure law) is flown through Fig. 2 and frozen at its end
    (:func:`mds_operating_point`). Arguments as
    :func:`~iictrl.margins.sweep_configurations`.

    Returns
    -------
    list of dict
        Rows of :func:`~iictrl.margins.margins_table` with the columns
        ``sigma_scale``, ``r_scale``, ``freeze`` and ``residual``.
    """
    import dataclasses
    from ..margins import sweep_configurations, sweep_rows
    configs = sweep_configurations(sigma_scales, r_scales, freezes, grid)

    def point(ss, rs):
        s2 = dataclasses.replace(
            settings, r=tuple(v * rs for v in settings.r),
            sigma=tuple(v * ss for v in settings.sigma))
        return mds_operating_point("sigma" if ss > 0 else "pure", s2)
    return sweep_rows(configs, freezes, point,
                      lambda fz, pt: mds_margins(freeze=fz, point=pt))
