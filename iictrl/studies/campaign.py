"""Monte Carlo robustness campaigns over the AHV aerodynamic uncertainty.

A campaign flies one scenario (the Fig. 5 manoeuvre, optionally with the Fig. 6
process noise) for N cases. Case k draws every aerodynamic and thrust
coefficient's ΔC_j independently and uniformly in ±`spread` (default ±40 %, the
paper's robustness claim; the thrust β_j through C_T = β/(q̄0 S)), from its own
generator ``default_rng([seed, k])``, so a case's draw and result do not depend
on how cases are chunked or which worker runs them; ``ahv-corners`` and
``ahv-vertices`` fly fixed cases instead (:func:`corner_draws`,
:func:`vertex_draws`). Each case starts at its own vehicle's
trim (``start='truth-trim'``, the default: the estimates at nominal) or at the
nominal trim (``'nominal-trim'``, the paper's study). Cases run in chunks
through :func:`~iictrl.backends.compiled.simulate_batch` (fixed-step RK4, 0.01
s) on any `concurrent.futures.Executor` (default: local processes; a
dask.distributed ``Client`` works through its ``get_executor()``), and each
finished chunk is written to an SQLite store in one transaction: an interrupted
campaign resumes (``resume=True``) without losing or duplicating a case.

A scenario is an :class:`AHVCampaign`, a :class:`~iictrl.montecarlo.Campaign`
whose draws, starts, inputs and metrics are the vehicle's: the store, the
workers, the progress and resume are those of every campaign
(:mod:`iictrl.montecarlo`).

Statuses: ``infeasible`` (the vehicle does not trim within the actuator
limits at the start or the end of the manoeuvre; decided by trim alone,
not simulated; the summary's rates are over the other cases); ``ok``;
``diverged`` (a guard stopped the run: non-finite
signal, vanishing ĝ; or the last-30-s error exceeds 100 ft/s or 1000 ft);
``limit violated`` (an actuator left its magnitude or rate limits);
``failed`` (not an outcome of the simulation: the worker raised, or its
chunk exceeded the timeout; retried by ``resume``). The
``tracks`` metric says whether the Fig. 5 acceptance bounds (last 30 s:
|V − V_ref| <= 1 ft/s, |h − h_ref| <= 10 ft) hold.
"""

import logging
import math
import os

import numpy as np

from .._limits import grid_size, rk4_steps, run_signals, time_grid
from ..montecarlo import (  # noqa: F401  (the names of this module's API)
    CAMPAIGN_BACKENDS, Campaign, CampaignInterrupted, Progress,
    RUN_BYTES_PER_CASE, STORE_BYTES_PER_CASE, _check_resume,
    check_execution, execute, generic_rules, stored_backend)
from ..montecarlo import summarize as _generic_summary
from ..store import CampaignStore, StoreError, StoreLockedError

_LOG = logging.getLogger("iictrl")

__all__ = ["SCENARIOS", "draw_uncertainty", "run_chunk", "CampaignStore",
           "StoreError", "StoreLockedError", "CampaignInterrupted",
           "run_campaign", "summarize", "METRICS", "Progress",
           "AHVCampaign"]

#: Scenarios: name -> (process noise on, output grid [s], fault or None): the
#: Fig. 5 manoeuvre, with the Fig. 6 noise, and each fault of
#: :data:`iictrl.studies.faults.FAULTS` as ``ahv-<fault>``; ``ahv-corners``
#: and ``ahv-vertices`` fly the Fig. 5 manoeuvre over the deterministic
#: cases of :func:`corner_draws` and :func:`vertex_draws` instead of random
#: draws.
SCENARIOS = {"ahv-fig5": (False, 0.05, None), "ahv-fig6": (True, 0.01, None),
             "ahv-corners": (False, 0.05, None),
             "ahv-vertices": (False, 0.05, None),
             **{f"ahv-{f}": (False, 0.01 if f == "sensor-noise" else 0.05,
                             f)
                for f in ("elevator-loss", "actuator-rate-half",
                          "input-delay", "sensor-noise", "thrust-loss",
                          "elevator-stuck")}}

#: Flat metrics stored per case (units in ``_case_metrics``).
METRICS = ("V_err_rms", "V_err_max_last", "h_err_rms", "h_err_max_last",
           "alpha_max_deg", "alpha_min_deg", "delta_e_peak_rate_deg_s",
           "phi_peak_rate", "delta_e_time_saturated", "delta_e_late_pp_deg",
           "eta1_peak", "tracks")

#: The metrics a stored case of each status records (the rows of a store
#: are checked against them, :class:`~iictrl.studies.store.RowRules`):
#: an ok case (or one whose actuators left their limits) all of
#: :data:`METRICS`; a diverged, infeasible or failed case what it has.
STATUS_METRICS = {"ok": METRICS, "limit violated": METRICS,
                  "diverged": (), "infeasible": (), "failed": ()}


def store_rules(meta):
    """The :class:`~iictrl.store.RowRules` of a campaign's store (from its
    meta: n cases, the draws' coefficient names); a store of a
    :class:`~iictrl.montecarlo.Campaign` of any loop gets its own."""
    from ..store import RowRules
    if meta.get("kind") == "loop":
        return generic_rules(meta)
    names = tuple(case_draw(meta["scenario"], meta.get("seed", 0), 0,
                            meta.get("spread", 0.4)))
    return RowRules(n=int(meta["n"]), metrics=STATUS_METRICS,
                    draw_keys=names)


#: The outputs the campaign metrics read (recording only these keeps a
#: 150 s case at 0.4 MB).
_RECORDED = ("V", "V_ref", "h", "h_ref", "alpha", "Q", "phi", "phi_dot",
             "delta_e", "delta_e_dot", "eta1", "eta2", "eta3")
_CACHE = {}


def draw_uncertainty(seed, case, spread=0.4):
    """The ΔC draw of one case: ``{coefficient: ΔC}``, each uniform in
    [−spread, spread] (the canard coefficients, 0 nominally, are left
    out)."""
    if not (isinstance(seed, (int, np.integer)) and seed >= 0):
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if not 0 <= spread < 1:
        raise ValueError(f"spread must be in [0, 1), got {spread!r}")
    names = _coefficients()
    rng = np.random.default_rng([int(seed), int(case)])
    return {n: float(v) for n, v in zip(names, rng.uniform(
        -spread, spread, len(names)))}


def corner_draws(spread=0.4):
    """The deterministic cases of ``ahv-corners``, as ΔC draws.

    First the 16 corners of the four families (ΔC_L, ΔC_D, ΔC_M, ΔC_T
    each at ±`spread`, every coefficient of a family alike), then every
    single coefficient alone at −`spread` and at +`spread` with the others
    nominal (the canard coefficients, 0 nominally, are left out).

    Returns
    -------
    list of dict
        ``{coefficient: ΔC}`` per case, in case order.
    """
    import itertools
    from ..plants.ahv_params import COEFFICIENT_FAMILIES
    names = _coefficients()
    out = []
    for signs in itertools.product((-1.0, 1.0), repeat=4):
        draw = {}
        for fam, sg in zip("LDMT", signs):
            for n in COEFFICIENT_FAMILIES[fam]:
                if n in names:
                    draw[n] = sg * spread
        out.append({n: draw[n] for n in names})
    for n in names:
        for sg in (-1.0, 1.0):
            out.append({m: (sg * spread if m == n else 0.0) for m in names})
    return out


def vertex_draws(spread=0.4):
    """The deterministic cases of ``ahv-vertices``, as ΔC draws.

    The pitching-moment coefficients (C_M^α², C_M^α, C_M^0, C_M^δe; the
    canard's left out) each at ±`spread` independently — a weak elevator
    with a destabilizing moment among them, which ``ahv-corners``, moving
    a family together, never flies — crossed with the lift, drag and
    thrust families each at −`spread`, 0 and +`spread` (every coefficient
    of a family alike): 16 × 27 = 432 cases, the moment signs varying
    slowest.

    Returns
    -------
    list of dict
        ``{coefficient: ΔC}`` per case, in case order.
    """
    import itertools
    from ..plants.ahv_params import COEFFICIENT_FAMILIES
    names = _coefficients()
    moment = [n for n in COEFFICIENT_FAMILIES["M"] if n in names]
    out = []
    for signs in itertools.product((-1.0, 1.0), repeat=len(moment)):
        for levels in itertools.product((-1.0, 0.0, 1.0), repeat=3):
            draw = dict(zip(moment, (sg * spread for sg in signs)))
            for fam, lv in zip("LDT", levels):
                for n in COEFFICIENT_FAMILIES[fam]:
                    if n in names:
                        draw[n] = lv * spread
            out.append({n: draw[n] for n in names})
    return out


#: The scenarios of fixed cases, and their draws.
FIXED_CASES = {"ahv-corners": corner_draws, "ahv-vertices": vertex_draws}


def _coefficients():
    """The coefficients a campaign draws: all but the canard's (0
    nominally)."""
    from ..plants.ahv_params import AHVParameters
    return [n for n in AHVParameters.coefficient_names()
            if not n.endswith("_dc") and not n.endswith("_dc2")]


def case_draw(scenario, seed, case, spread=0.4):
    """The ΔC of case `case` of a campaign: the fixed cases of
    ``ahv-corners`` and ``ahv-vertices`` (:data:`FIXED_CASES`), else
    :func:`draw_uncertainty`."""
    if scenario in FIXED_CASES:
        cases = FIXED_CASES[scenario](spread)
        if not 0 <= int(case) < len(cases):
            raise ValueError(f"case must be in [0, {len(cases)}) for "
                             f"{scenario}, got {case!r}")
        return cases[int(case)]
    return draw_uncertainty(seed, case, spread)


def _start_state(sys_, vals):
    """The initial state of `sys_` at the trimmed start `vals`
    ({'block.state': value}), every linear block fed by δe_c (a delay) at
    rest on its δe_c."""
    import control as ct
    from ..wiring import initial_state, rest_state
    x = initial_state(sys_, vals)
    for blk, so in zip(sys_.syslist, sys_.state_offset):
        if isinstance(blk, ct.StateSpace) and blk.nstates and \
                blk.input_labels == ["delta_e_c"]:
            x[so:so + blk.nstates] = rest_state(
                blk, vals["delta_e_filter.delta_e_c"])
    return x


def _setup(scenario, horizon, law="ii-sigma", design="default",
           backend="numpy"):
    """Loop, time grid and inputs of a scenario (cached per process)."""
    key = (scenario, horizon, law, design, backend)
    if key not in _CACHE:
        import warnings
        from ..adaptive import TheoremAssumptionWarning
        from .laws import ahv_law_loop
        from ..backends.compiled import compile_system
        from ..plants.ahv import calibrate_flexible
        from . import ahv as study
        with warnings.catch_warnings():
            # σ = 0 of the pure law, outside Theorem 1 on purpose; a
            # history design was warned about when the campaign started
            warnings.simplefilter("ignore", TheoremAssumptionWarning)
            warnings.simplefilter("ignore", FutureWarning)
            s = study.design_settings(design)
            noise, grid, fault = SCENARIOS[scenario]
            if fault is None:
                sys_ = ahv_law_loop(law, s)
                x0, _ = study.ahv_initial_state(sys_, s)
            else:
                from .faults import fault_loop
                sys_, x0 = fault_loop(fault, law, s)
            compiled = compile_system(sys_, backend=backend)
        T = time_grid(horizon, grid, run_signals(sys_))
        _CACHE.clear()
        _CACHE[key] = (s, sys_, compiled, x0, T, (noise, fault),
                       calibrate_flexible())
    return _CACHE[key]


def _case_metrics(resp, settings):
    """Flat metrics of one run: errors [ft/s, ft], α [deg], rates [deg/s,
    1/s], saturation time [s], late δe peak-to-peak [deg], η1 peak [-],
    tracks (1/0)."""
    from .ahv import ahv_metrics
    m = ahv_metrics(resp, settings)
    act = m["actuators"]
    return {
        "V_err_rms": m["V_error"]["rms"],
        "V_err_max_last": m["V_error"]["max_last"],
        "h_err_rms": m["h_error"]["rms"],
        "h_err_max_last": m["h_error"]["max_last"],
        "alpha_max_deg": math.degrees(m["alpha_peak"]["max"]),
        "alpha_min_deg": math.degrees(m["alpha_peak"]["min"]),
        "delta_e_peak_rate_deg_s": math.degrees(act["delta_e"]["peak_rate"]),
        "phi_peak_rate": act["phi"]["peak_rate"],
        "delta_e_time_saturated": act["delta_e"]["time_saturated"],
        "delta_e_late_pp_deg": math.degrees(
            m["late_peak_to_peak"]["delta_e"]),
        "eta1_peak": m["eta_peak"].get("eta1", float("nan")),
        "tracks": float(m["V_error"]["max_last"] <= 1.0
                        and m["h_error"]["max_last"] <= 10.0),
    }, all(a["within_limits"] for a in act.values())


class _AHVSetup:
    """A scenario's loop as a process builds it once (:func:`_setup`)."""

    def __init__(self, scenario, horizon, law, design, backend):
        (self.settings, self.loop, self.compiled, self.x0, self.T,
         (self.noise, self.fault), self.base) = _setup(
            scenario, horizon, law, design, backend)
        self.outputs = _RECORDED


class AHVCampaign(Campaign):
    """A scenario of :data:`SCENARIOS` as a campaign of the toolbox.

    A :class:`~iictrl.montecarlo.Campaign` whose pieces are the AHV's.

    Its cases draw ΔC (:func:`case_draw`), are refused as ``infeasible``
    when the vehicle cannot trim within the actuator limits
    (:func:`~iictrl.studies.ahv.ahv_feasibility`), start from their own
    trim or the nominal one (`start`), fly the Fig. 5 commands (with the
    scenario's noise or fault inputs) and record :data:`METRICS`; the
    store's identity is the scenario's (``_campaign_meta``), so stores
    made before the generic campaign existed resume unchanged.

    Parameters
    ----------
    scenario : str
        A name of :data:`SCENARIOS`.
    horizon, spread, dt : float
        Simulated time [s], ΔC half-width [-], RK4 step [s].
    law, start, design : str
        As in :func:`run_campaign`.
    """

    def __init__(self, scenario="ahv-fig5", horizon=150.0, spread=0.4,
                 dt=0.01, law="ii-sigma", start="truth-trim",
                 design="default"):
        # the arguments are checked by _check_campaign; nothing is built
        # until a process needs the loop
        self.scenario, self.horizon, self.spread, self.dt = (
            scenario, float(horizon), float(spread), float(dt))
        self.law, self.start_mode, self.design = law, start, design

    # -- identity ---------------------------------------------------------
    @property
    def loop(self):
        return self.setup("numpy").loop

    def meta(self, n, seed, backend):
        return _campaign_meta(self.scenario, n, seed, self.spread,
                              self.horizon, self.dt, self.law,
                              self.start_mode, self.design, backend)

    def rules(self, meta):
        return store_rules(meta)

    def summarize(self, store, worst=5):
        return summarize(store, worst)

    def pick_backend(self, backend):
        return _campaign_backend(backend, None, self.scenario, self.horizon,
                                 self.law, self.design)

    def setup(self, backend):
        return _AHVSetup(self.scenario, self.horizon, self.law, self.design,
                         backend)

    def box(self):
        """The ΔC box: every drawn coefficient in ±`spread`."""
        names = _coefficients()
        return (names, np.full(len(names), -self.spread),
                np.full(len(names), self.spread))

    # -- one case ---------------------------------------------------------
    def draw(self, seed, case):
        return case_draw(self.scenario, seed, case, self.spread)

    def start(self, setup, seed, case, draw):
        from . import ahv as study
        p = setup.base.with_uncertainty(draw)
        feas = study.ahv_feasibility(p, setup.settings)
        if not feas["feasible"]:
            return None, feas["reason"], {"feasible": 0.0,
                                          "trim_start": feas["start"],
                                          "trim_end": feas["end"]}
        if self.start_mode == "truth-trim":
            x0 = _start_state(setup.loop, study.ahv_start_values(
                setup.settings, p, trim_result=feas["trims"]["start"])[0])
        else:
            x0 = setup.x0
        return x0, None, {"feasible": 1.0}

    def unrecoverable(self, setup, seed, case, draw):
        """From the nominal trim (``start='nominal-trim'``): a vehicle
        whose pitch-up full nose-down elevator at t = 0, with the
        throttle commanded to its minimum, does not arrest
        (:func:`~iictrl.studies.ahv.ahv_pitch_recovery`, a bound on any
        controller with this actuator) is infeasible from that start.
        None from the vehicle's own trim (an equilibrium)."""
        if self.start_mode != "nominal-trim" or setup.fault is not None:
            return None
        from . import ahv as study
        return study.ahv_unrecoverable(
            setup.base.with_uncertainty(draw), setup.settings)

    def case_inputs(self, setup, seed, cases):
        s, T = setup.settings, setup.T
        U = {"V_r": s.V0 + s.dV, "h_r": s.h0 + s.dh}
        if setup.noise:
            std = math.sqrt(s.noise_variance)
            wv, wh = [], []
            for c in cases:
                rng = np.random.default_rng([int(seed), c, 1])
                wv.append(rng.normal(0.0, std, len(T)))
                wh.append(rng.normal(0.0, std, len(T)))
            U["w_V"], U["w_h"] = np.array(wv), np.array(wh)
        if setup.fault is not None:
            from .faults import fault_inputs
            per = [fault_inputs(setup.fault, T, np.random.default_rng(
                [int(seed), c, 2])) for c in cases]
            for name in per[0]:
                U[name] = np.array([p[name] for p in per])
        return U

    def case_params(self, setup, draws):
        return {"ahv": {"ahv": setup.base.with_uncertainty_batch(draws)}}

    def evaluate(self, setup, resp, extra):
        metrics, within = _case_metrics(resp, setup.settings)
        metrics.update(extra)
        status, reason = "ok", ""
        if metrics["V_err_max_last"] > 100 or \
                metrics["h_err_max_last"] > 1000:
            status = "diverged"
            reason = (f"lost track: last-30-s max |dV| "
                      f"{metrics['V_err_max_last']:.3g} ft/s, |dh| "
                      f"{metrics['h_err_max_last']:.3g} ft")
        elif not within:
            status, reason = "limit violated", "an actuator left its limits"
        return metrics, status, reason


def run_chunk(scenario, seed, cases, horizon=150.0, spread=0.4, dt=0.01,
              law="ii-sigma", start="truth-trim", design="default",
              backend="numpy", threads=None):
    """Run some cases of a campaign together (what a worker executes).

    `law` is a name of :data:`iictrl.studies.laws.LAWS` (the adaptive law of
    both controllers; default the paper's σ-modification); `start` one of
    :data:`iictrl.studies.ahv.STARTS` (default 'truth-trim': each case
    starts trimmed for its own ΔC, the estimates at nominal); `design` one
    of :data:`iictrl.studies.ahv.DESIGNS` (default the default design);
    `backend` the batch path, 'numpy' (default) or 'numba' (compiled
    code, on `threads` threads, default one per CPU; the cases of a thread
    in lockstep from 16 of them, see
    :func:`~iictrl.backends.compiled.simulate_batch`).

    A case whose vehicle cannot fly the manoeuvre within the actuator
    limits (:func:`~iictrl.studies.ahv.ahv_feasibility`, by trim alone) is
    not simulated: its status is ``infeasible``, with the reason.

    Returns
    -------
    list of dict
        Per case: ``case``, ``draw``, ``status``, ``reason``, ``metrics``
        (with ``feasible`` 1/0), ``elapsed`` [s] (the chunk's wall time
        divided by its size).
    """
    from . import ahv as study
    if start not in study.STARTS:
        raise ValueError(f"start must be one of {study.STARTS}, got "
                         f"{start!r}")
    return AHVCampaign(scenario, horizon, spread, dt, law, start,
                       design).run_cases(seed, cases, backend, threads)


_AHV_ONLY = ("horizon", "spread", "dt", "law", "start", "design")


def run_campaign(store, scenario="ahv-fig5", n=1000, seed=0, workers=None,
                 executor=None, chunk=None, resume=False, horizon=None,
                 spread=None, dt=None, progress=None, law=None,
                 timeout=None, oversubscribe=False, start=None,
                 design=None, backend="auto"):
    """Run (or resume) a Monte Carlo campaign into an SQLite store.

    The store has one writer at a time
    (:class:`~iictrl.store.CampaignStore` holds its lock for the whole
    run); every argument is checked, and the store opened for writing, before
    anything is computed or written.

    Parameters
    ----------
    store : str
        SQLite file.
    scenario : str or Campaign
        A name of :data:`SCENARIOS`, or a
        :class:`~iictrl.montecarlo.Campaign` of any loop (then the
        arguments of the AHV scenarios, `horizon`, `spread`, `dt`, `law`,
        `start` and `design`, are the campaign's and must be left out:
        :func:`iictrl.montecarlo.run_campaign`).
    n : int or None
        Number of cases (>= 1; the store must fit on its disk). For
        ``ahv-corners`` and ``ahv-vertices``, None (or the number of their
        fixed cases, :data:`FIXED_CASES`).
    seed : int
        Campaign seed (>= 0).
    workers : int, optional
        Local worker processes (default: the CPU count; at most the CPU
        count unless `oversubscribe`); with `executor`, the number of
        chunks kept in flight (pass the cluster's worker count for a dask
        cluster).
    executor : concurrent.futures.Executor or dask Client, optional
        Where chunks run (default a local ProcessPoolExecutor, whose
        workers exit when this process dies).
    chunk : int, optional
        Cases per chunk (default: n / workers, 8..512; about 0.4 MB per
        case for the 150 s Fig. 5 run). Larger chunks run faster per case;
        smaller ones lose less work to an interruption.
    resume : bool
        Continue a store that already holds cases of this campaign: the
        missing cases run, and so do the cases recorded as ``failed`` (a
        worker error or a timeout, not an outcome of the simulation).
        Without it, a non-empty store is an error: nothing is overwritten;
        with it, a store that does not exist is an error (nothing to
        resume). A finished store is only read (it may be read-only).
    horizon, spread, dt : float
        Simulated time [s] (> 60, default 150), ΔC half-width [-] (in
        [0, 1), default 0.4), RK4 step [s] (in (0, 0.05], default 0.01).
    progress : bool, optional
        True: a progress bar on stderr (tqdm's with ``iictrl[progress]``);
        False: none; default None: the bar on a terminal, else a line
        (done/total, rate, ETA) on the ``iictrl`` logger every 10 s
        (``iictrl._progress.Progress``).
    timeout : float, optional
        Wall-clock limit per chunk [s], counted from its submission (at
        most `workers` chunks are in flight). A chunk that exceeds it has
        its cases recorded as ``failed`` with the reason, and the campaign
        goes on; with the default local pool its worker processes are
        stopped and a new pool takes the remaining chunks (a hung worker
        cannot be cancelled otherwise). Default None: no limit.
    law : str, optional
        Adaptive law of both controllers, a name of
        :data:`iictrl.studies.laws.LAWS` (default 'ii-sigma', the paper's). It
        is part of the campaign's identity in the store (recorded when
        not the default, so stores of the default law made before the
        option existed stay valid).
    oversubscribe : bool
        Allow more local workers than CPUs.
    start : {'truth-trim', 'nominal-trim'}
        Default 'truth-trim': each case starts trimmed for its own ΔC
        (plant, filters, actuators; the estimates at nominal), or every
        case at the nominal trim (the paper's study). Part of the
        campaign's identity (recorded when not 'nominal-trim', so stores
        made before the option stay valid).
    design : str
        Default 'default'; one of :data:`iictrl.studies.ahv.DESIGNS`, the
        AHV design (:func:`iictrl.studies.ahv.design_settings`); part
        of the campaign's identity, always recorded: a store of the
        earlier default design (now 'uniform-kappa'), which recorded no
        design, is refused rather than resumed with the new default.
    backend : {'auto', 'numpy', 'numba'}, optional
        The batch path (:func:`~iictrl.backends.compiled.simulate_batch`):
        'numpy' (vectorized over a chunk's cases) or 'numba' (compiled
        code, the CPUs shared among the chunks in flight, the cases of
        each thread in lockstep from 16 of them; extra ``iictrl[fast]``;
        4.6x to 6.9x faster on 1000 cases, measured). 'auto' (default): the
        backend an existing `store` records (a campaign resumes as it
        began; a store without one is numpy's), else 'numba' when numba is
        installed and the scenario's loop compiles on it, else 'numpy'
        (the reason logged; decided in this process: the workers of a
        dask cluster need numba too). 'numba' is recorded in the store;
        the two agree to rounding, not to the bit.

    Returns
    -------
    dict
        :func:`summarize` of the store, with ``wall_time`` [s] and ``ran``
        (cases run now).

    Raises
    ------
    ValueError
        A bad argument, or a campaign that would not fit in memory or on
        disk (nothing is written).
    iictrl.store.StoreError
        The store is another campaign's, not a store, read-only, full, or
        (:class:`~iictrl.store.StoreLockedError`) in use by another
        run.
    CampaignInterrupted
        SIGINT or SIGTERM (in the main thread): the pool is stopped, every
        finished chunk is kept; its message says how many and how to
        resume.
    """
    if isinstance(scenario, Campaign) and not isinstance(scenario,
                                                         AHVCampaign):
        given = [k for k, v in zip(_AHV_ONLY, (horizon, spread, dt, law,
                                               start, design))
                 if v is not None]
        if given:
            raise ValueError(f"{given}: a Campaign has its own horizon and "
                             f"step; leave the AHV scenarios' arguments out")
        from ..montecarlo import run_campaign as generic
        return generic(store, scenario, n, seed, workers=workers,
                       executor=executor, chunk=chunk, resume=resume,
                       progress=progress, timeout=timeout,
                       oversubscribe=oversubscribe, backend=backend)
    horizon = 150.0 if horizon is None else horizon
    spread = 0.4 if spread is None else spread
    dt = 0.01 if dt is None else dt
    law = "ii-sigma" if law is None else law
    start = "truth-trim" if start is None else start
    design = "default" if design is None else design
    n, horizon, spread, dt, workers = _check_campaign(
        scenario, n, seed, workers, executor, chunk, horizon, spread, dt,
        law, timeout, oversubscribe, start, design, backend)
    _check_resume(store, resume)
    backend = _campaign_backend(backend, store, scenario, horizon, law,
                                design)
    campaign = AHVCampaign(scenario, horizon, spread, dt, law, start, design)
    return execute(store, campaign, campaign.meta(n, seed, backend), n,
                   seed, workers, executor, chunk, resume, progress,
                   timeout, backend)


def _check_campaign(scenario, n, seed, workers, executor, chunk, horizon,
                    spread, dt, law, timeout, oversubscribe, start, design,
                    backend):
    """The arguments of :func:`run_campaign`, checked (ValueError naming
    the argument and its range); returns n, horizon, spread, dt and
    workers as used."""
    from .._validate import real_scalar
    from .laws import LAWS
    from .ahv import DESIGNS, HISTORY_DESIGNS, STARTS
    if start not in STARTS:
        raise ValueError(f"start must be one of {STARTS}, got {start!r}")
    if design not in DESIGNS + HISTORY_DESIGNS:
        raise ValueError(f"design must be one of {DESIGNS}, got "
                         f"{design!r}")
    if design in HISTORY_DESIGNS:
        from .ahv import design_settings
        design_settings(design)          # its FutureWarning, once
    if scenario in FIXED_CASES:
        m = len(FIXED_CASES[scenario]())   # the same count for any spread
        if n is None:
            n = m
        elif n != m:
            raise ValueError(f"n: {scenario} has {m} cases, got n = {n!r} "
                             f"(leave it out)")
    if law not in LAWS:
        raise ValueError(f"law must be one of {LAWS}, got {law!r}")
    if scenario not in SCENARIOS:
        raise ValueError(f"scenario must be one of {sorted(SCENARIOS)}, got "
                         f"{scenario!r}")
    if not (isinstance(n, (int, np.integer)) and n >= 1):
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    horizon = real_scalar(horizon, "horizon [s]")
    if not horizon > 60:
        raise ValueError(f"horizon must be > 60 s (the metrics use the last "
                         f"60 s), got {horizon!r}")
    spread = real_scalar(spread, "spread", low=0, high=1, high_open=True)
    dt = real_scalar(dt, "dt [s]", low=0, high=0.05, low_open=True)
    # sizes before anything is built or allocated: a case's recorded
    # outputs on the scenario's grid, and its RK4 steps
    grid_size(horizon, SCENARIOS[scenario][1], len(_RECORDED) + 1)
    rk4_steps(np.array([0.0, horizon]), dt)
    workers = check_execution(seed, workers, executor, chunk, timeout,
                              oversubscribe, backend)
    return n, horizon, spread, dt, workers


def _campaign_backend(backend, store, scenario, horizon, law, design):
    """The batch path a campaign runs: `backend`, or for 'auto' the one
    the existing `store` records, else 'numba' when the scenario's loop
    compiles on it, else 'numpy'."""
    if backend != "auto":
        return backend
    if store is not None and os.path.exists(store) and \
            os.path.getsize(store) > 0:
        # a campaign goes on as it began
        return stored_backend(store, store_rules)
    from ..backends.fused import numba_available
    if not numba_available():
        _LOG.info("backend='auto': numba is not installed; the campaign "
                  "runs on the numpy batch path")
        return "numpy"
    try:
        _setup(scenario, horizon, law, design, "numba")
    except ValueError as exc:          # a block without a numba kernel
        _LOG.info("backend='auto': %s; the campaign runs on the numpy "
                  "batch path", exc)
        return "numpy"
    return "numba"


def design_fingerprint(design):
    """A short digest [hex] of a named design's settings (every field of
    its :class:`~iictrl.studies.ahv.AHVSettings`): the same name with
    other numbers gives another fingerprint."""
    import dataclasses
    import hashlib
    import json
    import warnings
    from ..margins import jsonable
    from . import ahv as study
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        fields = dataclasses.asdict(study.design_settings(design))
    text = json.dumps(jsonable(fields), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _campaign_meta(scenario, n, seed, spread, horizon, dt, law, start,
                   design, backend):
    """The campaign's identity, as its store records it."""
    meta = dict(scenario=scenario, n=int(n), seed=int(seed),
                spread=float(spread), horizon=float(horizon), dt=float(dt))
    if law != "ii-sigma":
        meta["law"] = law
    if start != "nominal-trim":
        meta["start"] = start
    # always recorded: the default design changed with the speed integral
    # (a store of the earlier default has no 'design' and is not resumed
    # with the new one; that design is now 'uniform-kappa')
    meta["design"] = design
    # and the design's settings, by fingerprint: a store of a default
    # that has changed since (0.2: one authority) is not resumed either
    meta["settings"] = design_fingerprint(design)
    if backend != "numpy":
        # a store of the numpy path has no 'backend' (it was the only one)
        meta["backend"] = backend
    return meta


def summarize(store, worst=5):
    """Success rate, metric percentiles and the worst cases of a store.

    A store of a :class:`~iictrl.montecarlo.Campaign` of any loop gets
    :func:`iictrl.montecarlo.summarize`; an AHV scenario's store this
    summary:

    Parameters
    ----------
    store : CampaignStore or str
    worst : int
        How many worst cases (by last-30-s altitude error) to list.

    Returns
    -------
    dict
        ``meta``, ``cases``, ``status`` counts, ``infeasible`` and
        ``feasible`` counts (:func:`~iictrl.studies.ahv.ahv_feasibility`);
        over the feasible cases: ``success_rate`` (status ok),
        ``tracking_rate`` (ok and within the Fig. 5 bounds),
        ``steady_rate`` (ok and δe peak-to-peak over the last 60 s below
        1 deg: no sustained oscillation); ``percentiles`` {metric: {p5,
        p50, p95, max}} over ok cases, ``worst`` (case, status, reason,
        metrics, draw) and ``failed`` (the non-ok cases with their
        reasons).
    """
    own = isinstance(store, (str, os.PathLike))
    meta = store.meta if not own else None
    if own:
        with CampaignStore(store, mode="r") as probe:
            meta = probe.meta
    if meta.get("kind") == "loop":          # a Campaign of any loop
        return _generic_summary(store, worst)
    # a path is opened read-only: no lock, and a store on a read-only
    # medium (or one another run is writing) can be summarized
    st = CampaignStore(store, mode="r", rules=store_rules) if own \
        else store
    try:
        rows = st.rows()
        meta = dict(st.meta)
    finally:
        if own:
            st.close()
    counts = {}
    for r in rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    ok = [r for r in rows if r["status"] == "ok"]
    pct = {}
    for m in METRICS:
        vals = np.array([r["metrics"][m] for r in ok], float)
        if vals.size:
            pct[m] = {"p5": float(np.percentile(vals, 5)),
                      "p50": float(np.percentile(vals, 50)),
                      "p95": float(np.percentile(vals, 95)),
                      "max": float(np.max(vals))}
    ranked = sorted(ok, key=lambda r: -r["metrics"]["h_err_max_last"])
    n = len(rows)
    infeasible = counts.get("infeasible", 0)
    nf = n - infeasible

    def rate(k):
        return k / nf if nf else float("nan")
    return {"meta": meta, "cases": n, "status": counts,
            "infeasible": infeasible, "feasible": nf,
            "success_rate": rate(len(ok)),
            "tracking_rate": rate(sum(r["metrics"]["tracks"] for r in ok)),
            "steady_rate": rate(sum(
                r["metrics"]["delta_e_late_pp_deg"] < 1.0 for r in ok)),
            "percentiles": pct,
            "worst": [{k: r[k] for k in ("case", "status", "metrics",
                                         "draw")} for r in ranked[:worst]],
            "failed": [{k: r[k] for k in ("case", "status", "reason",
                                          "draw")}
                       for r in rows if r["status"] != "ok"]}
