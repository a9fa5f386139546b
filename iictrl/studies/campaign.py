"""Monte Carlo robustness campaigns over the AHV aerodynamic uncertainty.

A campaign flies one scenario (the Fig. 5 manoeuvre, optionally with the Fig. 6
process noise) for N cases. Case k draws every aerodynamic and thrust
coefficient's ΔC_j independently and uniformly in ±`spread` (default ±40 %, the
paper's robustness claim; the thrust β_j through C_T = β/(q̄0 S)), from its own
generator ``default_rng([seed, k])``, so a case's draw and result do not depend
on how cases are chunked or which worker runs them; ``ahv-corners`` flies fixed
cases instead (:func:`corner_draws`). Each case starts at its own vehicle's
trim (``start='truth-trim'``, the default: the estimates at nominal) or at the
nominal trim (``'nominal-trim'``, the paper's study). Cases run in chunks
through :func:`~iictrl.backends.compiled.simulate_batch` (fixed-step RK4, 0.01
s) on any `concurrent.futures.Executor` (default: local processes; a
dask.distributed ``Client`` works through its ``get_executor()``), and each
finished chunk is written to an SQLite store in one transaction: an interrupted
campaign resumes (``resume=True``) without losing or duplicating a case.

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

import concurrent.futures as cf
import logging
import math
import os
import signal
import sys
import threading
import time

import numpy as np

from .._limits import grid_size, rk4_steps, run_signals, time_grid
from .store import CampaignStore, StoreError, StoreLockedError

_LOG = logging.getLogger("iictrl")

__all__ = ["SCENARIOS", "draw_uncertainty", "run_chunk", "CampaignStore",
           "StoreError", "StoreLockedError", "CampaignInterrupted",
           "run_campaign", "summarize", "METRICS", "Progress"]

#: Scenarios: name -> (process noise on, output grid [s], fault or None): the
#: Fig. 5 manoeuvre, with the Fig. 6 noise, and each fault of
#: :data:`iictrl.studies.faults.FAULTS` as ``ahv-<fault>``; ``ahv-corners``
#: flies the Fig. 5 manoeuvre over the deterministic cases of
#: :func:`corner_draws` instead of random draws.
SCENARIOS = {"ahv-fig5": (False, 0.05, None), "ahv-fig6": (True, 0.01, None),
             "ahv-corners": (False, 0.05, None),
             **{f"ahv-{f}": (False, 0.01 if f == "sensor-noise" else 0.05,
                             f)
                for f in ("elevator-loss", "actuator-rate-half",
                          "input-delay", "sensor-noise", "thrust-loss",
                          "elevator-stuck")}}

#: Flat metrics stored per case (units in :func:`_case_metrics`).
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
    """The :class:`~iictrl.studies.store.RowRules` of a campaign's store
    (from its meta: n cases, the draws' coefficient names)."""
    from .store import RowRules
    names = tuple(case_draw(meta["scenario"], meta.get("seed", 0), 0,
                            meta.get("spread", 0.4)))
    return RowRules(n=int(meta["n"]), metrics=STATUS_METRICS,
                    draw_keys=names)


#: The outputs the campaign metrics read (recording only these keeps a
#: 150 s case at 0.4 MB).
_RECORDED = ("V", "V_ref", "h", "h_ref", "alpha", "Q", "phi", "phi_dot",
             "delta_e", "delta_e_dot", "eta1", "eta2", "eta3")
_CACHE = {}

#: The batch paths of :func:`run_campaign` ('auto' picks one of the others).
CAMPAIGN_BACKENDS = ("auto", "numpy", "numba")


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


def _coefficients():
    """The coefficients a campaign draws: all but the canard's (0
    nominally)."""
    from ..plants.ahv_params import AHVParameters
    return [n for n in AHVParameters.coefficient_names()
            if not n.endswith("_dc") and not n.endswith("_dc2")]


def case_draw(scenario, seed, case, spread=0.4):
    """The ΔC of case `case` of a campaign: :func:`corner_draws` for
    ``ahv-corners``, else :func:`draw_uncertainty`."""
    if scenario == "ahv-corners":
        corners = corner_draws(spread)
        if not 0 <= int(case) < len(corners):
            raise ValueError(f"case must be in [0, {len(corners)}) for "
                             f"ahv-corners, got {case!r}")
        return corners[int(case)]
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
        warnings.simplefilter("ignore", TheoremAssumptionWarning)
        s = study.design_settings(design)
        noise, grid, fault = SCENARIOS[scenario]
        if fault is None:
            sys_ = ahv_law_loop(law, s)
            x0, _ = study.ahv_initial_state(sys_, s)
        else:
            from .faults import fault_loop
            sys_, x0 = fault_loop(fault, law, s)
        T = time_grid(horizon, grid, run_signals(sys_))
        _CACHE.clear()
        _CACHE[key] = (s, sys_, compile_system(sys_, backend=backend), x0,
                       T, (noise, fault), calibrate_flexible())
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
    s, sys_, cs, x0, T, (noise, fault), base = _setup(scenario, horizon,
                                                      law, design, backend)
    t0 = time.perf_counter()
    rows_infeasible = []
    keep, draws, X0 = [], [], []
    for c in [int(c) for c in cases]:
        d = case_draw(scenario, seed, c, spread)
        p = base.with_uncertainty(d)
        feas = study.ahv_feasibility(p, s)
        if not feas["feasible"]:
            rows_infeasible.append(dict(
                case=c, draw=d, status="infeasible", reason=feas["reason"],
                metrics={"feasible": 0.0, "trim_start": feas["start"],
                         "trim_end": feas["end"]}))
            continue
        keep.append(c)
        draws.append(d)
        X0.append(_start_state(sys_, study.ahv_start_values(
            s, p, trim_result=feas["trims"]["start"])[0])
                  if start == "truth-trim" else x0)
    rows = _run_feasible(s, cs, T, noise, fault, base, seed, keep, draws,
                         np.array(X0), dt, threads) if keep else []
    rows = sorted(rows + rows_infeasible, key=lambda r: r["case"])
    per = (time.perf_counter() - t0) / max(len(rows), 1)
    for r in rows:
        r["elapsed"] = per
    return rows


def _run_feasible(s, cs, T, noise, fault, base, seed, cases, draws, X0, dt,
                  threads=None):
    """Simulate the feasible cases of a chunk in one batch; rows without
    ``elapsed``."""
    from ..backends.compiled import simulate_batch
    U = {"V_r": s.V0 + s.dV, "h_r": s.h0 + s.dh}
    if noise:
        std = math.sqrt(s.noise_variance)
        wv, wh = [], []
        for c in cases:
            rng = np.random.default_rng([int(seed), c, 1])
            wv.append(rng.normal(0.0, std, len(T)))
            wh.append(rng.normal(0.0, std, len(T)))
        U["w_V"], U["w_h"] = np.array(wv), np.array(wh)
    if fault is not None:
        from .faults import fault_inputs
        per = [fault_inputs(fault, T, np.random.default_rng(
            [int(seed), c, 2])) for c in cases]
        for name in per[0]:
            U[name] = np.array([p[name] for p in per])
    res = simulate_batch(cs, T, U, X0, n=len(cases), dt=dt,
                         record_states=False, outputs=_RECORDED, params={
                             "ahv": {"ahv": base.with_uncertainty_batch(
                                 draws)}}, threads=threads)
    rows = []
    for k, c in enumerate(cases):
        if res.status[k] != "ok":
            exc = res.errors[k]
            # the time of the failure is kept (the case re-simulates
            # bit-identically from its draw for the trajectory itself)
            rows.append(dict(case=c, draw=draws[k], status="diverged",
                             reason=f"{type(exc).__name__}: {exc}",
                             metrics={"t_fail": float(res.failed_at[k]),
                                      "feasible": 1.0}))
            continue
        metrics, within = _case_metrics(res.response(k), s)
        metrics["feasible"] = 1.0
        status, reason = "ok", ""
        if metrics["V_err_max_last"] > 100 or \
                metrics["h_err_max_last"] > 1000:
            status = "diverged"
            reason = (f"lost track: last-30-s max |dV| "
                      f"{metrics['V_err_max_last']:.3g} ft/s, |dh| "
                      f"{metrics['h_err_max_last']:.3g} ft")
        elif not within:
            status, reason = "limit violated", "an actuator left its limits"
        rows.append(dict(case=c, draw=draws[k], status=status, reason=reason,
                         metrics=metrics))
    return rows


class Progress:
    """Progress of a campaign, reported as its chunks are stored.

    On a terminal, a bar with the rate and the time left: tqdm's when tqdm
    is installed (optional extra ``iictrl[progress]``), else a plain one.
    Elsewhere (a log file, CI, a notebook), one line ``done/total cases,
    rate, ETA`` on the ``iictrl`` logger every `every` seconds and at the
    end. The unit of progress is the chunk (the cases of a chunk finish
    together in one worker).

    Parameters
    ----------
    total : int
        Cases to run.
    mode : {'bar', 'log', None}
        None reports nothing.
    every : float, optional
        Seconds between log lines (default 10).
    stream : file, optional
        Where the bar goes (default sys.stderr).
    """

    def __init__(self, total, mode, every=10.0, stream=None):
        self.total, self.mode, self.every = int(total), mode, float(every)
        self.stream = sys.stderr if stream is None else stream
        self.t0 = self.last = time.perf_counter()
        self.done = 0
        self._bar = None
        if mode == "bar":
            try:
                from tqdm import tqdm
            except ImportError:
                pass
            else:
                self._bar = tqdm(total=self.total, unit="case",
                                 file=self.stream, dynamic_ncols=True)

    def line(self):
        """``'done/total cases, rate/s, ETA s'`` now."""
        rate = self.done / max(time.perf_counter() - self.t0, 1e-9)
        eta = (self.total - self.done) / rate if rate > 0 else float("inf")
        return (f"{self.done}/{self.total} cases, {rate:.2f}/s, ETA "
                f"{eta:.0f} s")

    def update(self, done):
        """`done` cases are finished (stored or recorded as failed)."""
        step, self.done = done - self.done, done
        now = time.perf_counter()
        if self.mode == "log":
            if now - self.last >= self.every or done >= self.total:
                _LOG.info("campaign: %s", self.line())
                self.last = now
        elif self._bar is not None:
            self._bar.update(step)
        elif self.mode == "bar":
            width = 30
            fill = int(width * done / max(self.total, 1))
            self.stream.write(f"\r[{'#' * fill}{' ' * (width - fill)}] "
                              f"{self.line()} ")
            self.stream.flush()

    def close(self):
        if self._bar is not None:
            self._bar.close()
        elif self.mode == "bar" and self.done:
            self.stream.write("\n")
            self.stream.flush()


def _progress_mode(progress):
    """'bar' on a terminal, 'log' elsewhere (progress None), 'bar' for
    True, None for False."""
    if progress is None:
        return "bar" if sys.stderr.isatty() else "log"
    return "bar" if progress else None


class CampaignInterrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM stopped a campaign; every finished chunk is stored.

    Attributes
    ----------
    stored : int
        Cases in the store (``failed`` ones excluded: resume retries them).
    n : int
        Cases of the campaign.
    signum : int
        The signal (``signal.SIGINT`` or ``signal.SIGTERM``).
    """

    def __init__(self, stored, n, signum):
        super().__init__(f"interrupted: {stored} of {n} cases stored; resume "
                         f"with --resume")
        self.stored, self.n, self.signum = stored, n, signum


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like SIGINT's KeyboardInterrupt."""

    signum = signal.SIGTERM


def _on_sigterm(signum, frame):
    raise _Terminated()


def _watch_parent(parent):
    """Worker initializer: leave SIGINT to the parent (it stops the pool)
    and exit within 0.5 s once the parent process is gone (killed,
    SIGKILL or the OOM killer included), instead of lingering re-parented
    to init."""
    import threading
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # a forked worker inherits the parent's SIGTERM handler: the pool's
    # terminate() must end it
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    # forked with the stop signals blocked (_ForkGuard): deliver them now
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)
    ppid = os.getppid()

    def watch():
        while True:
            try:
                os.kill(parent, 0)
                alive = os.getppid() == ppid
            except ProcessLookupError:
                alive = False
            except PermissionError:         # exists, owned by someone else
                alive = os.getppid() == ppid
            if not alive:
                os._exit(1)
            time.sleep(0.5)
    threading.Thread(target=watch, name="iictrl-parent-watch",
                     daemon=True).start()


def _pool(workers):
    return cf.ProcessPoolExecutor(workers, initializer=_watch_parent,
                                  initargs=(os.getpid(),))


_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class _ForkGuard:
    """Block SIGINT and SIGTERM in the main thread while the pool forks.

    The pool forks its workers inside ``submit``. A stop signal handled
    around that moment was measured to reach a worker before it had reset
    the inherited handlers (2 of 3 signal tests of one suite run: the
    campaign ran to its end, or hung on a worker that ignored
    ``terminate()``). With the signals blocked, a signal stays pending for
    the campaign's process and is handled there right after the fork; the
    workers start with the signals blocked and unblock them in
    :func:`_watch_parent`, after resetting the handlers. Outside the main
    thread (no handlers there) it does nothing.
    """

    def __init__(self, active):
        self.active = active and hasattr(signal, "pthread_sigmask")

    def __enter__(self):
        if self.active:
            signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)

    def __exit__(self, *exc):
        if self.active:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)
        return False


def _terminate(ex):
    """Stop the worker processes of a ProcessPoolExecutor at once."""
    for proc in list(getattr(ex, "_processes", {}).values()):
        proc.terminate()
    for proc in list(getattr(ex, "_processes", {}).values()):
        proc.join(5)
    ex.shutdown(wait=False, cancel_futures=True)


#: Bytes a case takes in the store (1000 Fig. 5 cases: 1.14 MB measured,
#: pages included; rounded up).
STORE_BYTES_PER_CASE = 2048
#: Bytes a case of a chunk needs while it runs (the 150 s run records
#: 13 outputs at 0.05 s: about 0.4 MB, plus the solver's state arrays).
RUN_BYTES_PER_CASE = 1 << 20


def _check_sizes(store, n_todo, chunk, window, horizon, dt, own):
    """Refuse a campaign that cannot fit before anything is allocated."""
    import shutil
    from .._limits import available_memory, format_bytes
    folder = os.path.dirname(os.path.abspath(store))
    need = n_todo * STORE_BYTES_PER_CASE
    try:
        free = shutil.disk_usage(folder).free
    except OSError:
        free = None
    if free is not None and need > free:
        raise ValueError(f"n: {n_todo} cases need about {format_bytes(need)} "
                         f"in the store, and the disk holding {folder!r} has "
                         f"{format_bytes(free)} free; run fewer cases")
    mem = available_memory()
    # the case list of this process, and the chunks in flight locally
    steps = horizon / dt
    per_case = RUN_BYTES_PER_CASE * max(steps / 15000.0, 1.0)
    need = 64 * n_todo + (chunk * window * per_case if own else 0)
    if mem is not None and need > mem:
        raise ValueError(f"the campaign needs about {format_bytes(need)} of "
                         f"memory ({n_todo} cases, {window} chunk(s) of "
                         f"{chunk} in flight), {format_bytes(mem)} is "
                         f"available; lower n, chunk or workers")


def run_campaign(store, scenario="ahv-fig5", n=1000, seed=0, workers=None,
                 executor=None, chunk=None, resume=False, horizon=150.0,
                 spread=0.4, dt=0.01, progress=None, law="ii-sigma",
                 timeout=None, oversubscribe=False, start="truth-trim",
                 design="default", backend="auto"):
    """Run (or resume) a Monte Carlo campaign into an SQLite store.

    The store has one writer at a time
    (:class:`~iictrl.studies.store.CampaignStore` holds its lock for the whole
    run); every argument is checked, and the store opened for writing, before
    anything is computed or written.

    Parameters
    ----------
    store : str
        SQLite file.
    scenario : str
        A name of :data:`SCENARIOS`.
    n : int or None
        Number of cases (>= 1; the store must fit on its disk). For
        ``ahv-corners``, None (or the number of :func:`corner_draws`).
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
        Simulated time [s] (> 60), ΔC half-width [-] (in [0, 1)), RK4 step
        [s] (in (0, 0.05]).
    progress : bool, optional
        True: a progress bar on stderr (tqdm's with ``iictrl[progress]``);
        False: none; default None: the bar on a terminal, else a line
        (done/total, rate, ETA) on the ``iictrl`` logger every 10 s
        (:class:`Progress`).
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
        Each case starts trimmed for its own ΔC (plant, filters,
        actuators; the estimates at nominal), or every case at the nominal
        trim (the paper's study). Part of the campaign's identity
        (recorded when not 'nominal-trim', so stores made before the
        option stay valid).
    design : str
        One of :data:`iictrl.studies.ahv.DESIGNS`, the AHV design
        (:func:`iictrl.studies.ahv.design_settings`); part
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
    iictrl.studies.store.StoreError
        The store is another campaign's, not a store, read-only, full, or
        (:class:`~iictrl.studies.store.StoreLockedError`) in use by another
        run.
    CampaignInterrupted
        SIGINT or SIGTERM (in the main thread): the pool is stopped, every
        finished chunk is kept; its message says how many and how to
        resume.
    """
    n, horizon, spread, dt, workers = _check_campaign(
        scenario, n, seed, workers, executor, chunk, horizon, spread, dt,
        law, timeout, oversubscribe, start, design, backend)
    _check_resume(store, resume)
    backend = _campaign_backend(backend, store, scenario, horizon, law,
                                design)
    meta = _campaign_meta(scenario, n, seed, spread, horizon, dt, law, start,
                          design, backend)
    t0 = time.perf_counter()
    n_todo, out = _stored_state(store, meta, n, resume)
    if out is not None:                 # finished: nothing to run
        out["wall_time"] = time.perf_counter() - t0
        out["ran"] = 0
        return out
    window = max(1, int(workers))
    if chunk is None:
        # large batches amortize numpy's per-operation overhead (a
        # right-hand side costs 1.2 ms for 256 cases, 1.9 ms for 1000)
        chunk = int(min(512, max(8, math.ceil(n_todo / workers))))
    _check_sizes(store, n_todo, min(chunk, n_todo), window, horizon, dt,
                 executor is None)
    # a step the loop's fastest linear block makes unstable would report
    # every case as diverged: refuse it before the store is touched
    from ..backends.compiled import _check_rk4_step
    _check_rk4_step(_setup(scenario, horizon, law, design, backend)[2], dt)
    with CampaignStore(store, meta, rules=store_rules) as st:
        done = st.done()
        # infrastructure failures are retried on resume
        done = done - st.failed() if resume else done
        todo = [c for c in range(n) if c not in done]
        chunks = [todo[i:i + chunk] for i in range(0, len(todo), chunk)]
        ran = _run_chunks(st, chunks, meta, law, start, design, executor,
                          workers, window, timeout, progress, n, backend)
        out = summarize(st)
    out["wall_time"] = time.perf_counter() - t0
    out["ran"] = ran
    return out


def _check_campaign(scenario, n, seed, workers, executor, chunk, horizon,
                    spread, dt, law, timeout, oversubscribe, start, design,
                    backend):
    """The arguments of :func:`run_campaign`, checked (ValueError naming
    the argument and its range); returns n, horizon, spread, dt and
    workers as used."""
    from .._validate import real_scalar
    from .laws import LAWS
    from .ahv import DESIGNS, STARTS
    if start not in STARTS:
        raise ValueError(f"start must be one of {STARTS}, got {start!r}")
    if design not in DESIGNS:
        raise ValueError(f"design must be one of {DESIGNS}, got "
                         f"{design!r}")
    if scenario == "ahv-corners":
        m = len(corner_draws())     # the same count for any spread
        if n is None:
            n = m
        elif n != m:
            raise ValueError(f"n: ahv-corners has {m} cases, got n = {n!r} "
                             f"(leave it out)")
    if law not in LAWS:
        raise ValueError(f"law must be one of {LAWS}, got {law!r}")
    if timeout is not None and not timeout > 0:
        raise ValueError(f"timeout must be > 0 [s] or None, got {timeout!r}")
    if scenario not in SCENARIOS:
        raise ValueError(f"scenario must be one of {sorted(SCENARIOS)}, got "
                         f"{scenario!r}")
    if not (isinstance(n, (int, np.integer)) and n >= 1):
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    if not (isinstance(seed, (int, np.integer)) and seed >= 0):
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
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
    ncpu = os.cpu_count() or 1
    workers = ncpu if workers is None else workers
    if not (isinstance(workers, (int, np.integer)) and workers >= 1):
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    if executor is None and workers > ncpu and not oversubscribe:
        raise ValueError(f"workers must be <= the CPU count ({ncpu}) for "
                         f"local processes, got {workers}; pass "
                         f"oversubscribe=True (--oversubscribe) to allow "
                         f"more")
    if chunk is not None and not (isinstance(chunk, (int, np.integer))
                                  and chunk >= 1):
        raise ValueError(f"chunk must be an integer >= 1, got {chunk!r}")
    if backend not in CAMPAIGN_BACKENDS:
        raise ValueError(f"backend must be one of {CAMPAIGN_BACKENDS}, got "
                         f"{backend!r}")
    return n, horizon, spread, dt, workers


def _check_resume(store, resume):
    """Refuse to resume a store that does not exist."""
    if resume and not os.path.exists(store):
        raise ValueError(f"store {store!r} does not exist: nothing to "
                         f"resume (check the path, or drop --resume to "
                         f"start the campaign)")


def _campaign_backend(backend, store, scenario, horizon, law, design):
    """The batch path a campaign runs: `backend`, or for 'auto' the one
    the existing `store` records, else 'numba' when the scenario's loop
    compiles on it, else 'numpy'."""
    if backend != "auto":
        return backend
    if os.path.exists(store) and os.path.getsize(store) > 0:
        # a campaign goes on as it began (a file that is not a store
        # raises StoreError here, before any loop is built)
        with CampaignStore(store, None, mode="r", rules=store_rules) as st:
            return st.meta.get("backend", "numpy")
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
    if backend != "numpy":
        # a store of the numpy path has no 'backend' (it was the only one)
        meta["backend"] = backend
    return meta


def _stored_state(store, meta, n, resume):
    """Cases still to run in an existing store (all n for a new one), and
    the summary when it is already finished (else None)."""
    if not os.path.exists(store):
        return n, None
    # read first: a finished store needs no lock and no write access
    with CampaignStore(store, meta, mode="r", rules=store_rules) as st:
        done = st.done()
        failed = st.failed()
        if done and not resume:
            raise ValueError(f"store {store!r} already holds "
                             f"{len(done)} cases of this campaign; pass "
                             f"resume=True (--resume) to continue it")
        if not set(range(n)) - (done - failed):
            return 0, summarize(st)
    return n - len(done - failed), None


def _run_chunks(st, chunks, meta, law, start, design, executor, workers,
                window, timeout, progress, n, backend="numpy"):
    """Run `chunks` through the executor into the store `st`; returns the
    number of cases run."""
    scenario, seed, spread = meta["scenario"], meta["seed"], meta["spread"]
    horizon, dt = meta["horizon"], meta["dt"]
    total = sum(len(c) for c in chunks)
    report = Progress(total, _progress_mode(progress))
    own = executor is None
    # numba batches: the CPUs shared among the chunks in flight (fewer
    # chunks than the window share them among themselves: one chunk of 8
    # cases with 2 workers runs on both CPUs, not on one)
    threads = max(1, (os.cpu_count() or 1) // max(1, min(window,
                                                          len(chunks))))
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if main else None
    ex = None
    count = 0
    pending = list(chunks)
    inflight = {}                 # future -> (chunk, submitted at)

    def record_failure(c, why):
        st.write([dict(case=k, draw=case_draw(scenario, seed, k, spread),
                       status="failed", reason=why, metrics={},
                       elapsed=0.0) for k in c])
    try:
        ex = _pool(min(workers, len(chunks) or 1)) if own else (
            executor.get_executor() if hasattr(executor, "get_executor")
            else executor)
        while pending or inflight:
            while pending and len(inflight) < window:
                c = pending.pop(0)
                with _ForkGuard(main and own):   # submit forks workers
                    fut = ex.submit(run_chunk, scenario, seed, c, horizon,
                                    spread, dt, law, start, design, backend,
                                    threads)
                inflight[fut] = (c, time.perf_counter())
            finished, _ = cf.wait(list(inflight), timeout=0.2,
                                  return_when=cf.FIRST_COMPLETED)
            # in submission order (cf.wait returns a set): chunks done
            # together are stored in the same order on every run
            for fut in [f for f in inflight if f in finished]:
                c, _ = inflight.pop(fut)
                try:
                    rows = fut.result()
                except Exception as exc:   # the worker, not the case
                    record_failure(c, f"worker error: "
                                      f"{type(exc).__name__}: {exc}")
                else:
                    st.write(rows)
                count += len(c)
                report.update(count)
            now = time.perf_counter()
            late = [f for f, (_, t_sub) in inflight.items()
                    if timeout is not None and now - t_sub > timeout]
            for fut in late:
                c, _ = inflight.pop(fut)
                fut.cancel()
                record_failure(c, f"timeout: the chunk of {len(c)} "
                                  f"case(s) did not finish within "
                                  f"{timeout:g} s")
                count += len(c)
                report.update(count)
            if late and own:
                # a hung worker cannot be cancelled: stop the pool's
                # processes and start a new pool for the rest; the
                # other chunks in flight are submitted again
                _terminate(ex)
                ex = _pool(workers)
                pending = [c for c, _ in inflight.values()] + pending
                inflight = {}
    except StoreError as exc:
        # a write failed (disk full, ...): stop computing cases that could
        # not be stored; every earlier chunk is in the store
        if own and ex is not None:
            _terminate(ex)
        stored = len(st.done() - st.failed())
        raise StoreError(f"{exc}; {stored} of {n} cases are stored: fix "
                         f"the cause, then resume with --resume") from None
    except KeyboardInterrupt as exc:
        if own and ex is not None:
            _terminate(ex)
        else:
            for fut in inflight:
                fut.cancel()
        report.close()
        stored = len(st.done() - st.failed())
        raise CampaignInterrupted(stored, n, getattr(
            exc, "signum", signal.SIGINT)) from None
    finally:
        if main:
            signal.signal(signal.SIGTERM, previous)
        if own and ex is not None:
            ex.shutdown(cancel_futures=True)
    report.close()
    return count


def summarize(store, worst=5):
    """Success rate, metric percentiles and the worst cases of a store.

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
