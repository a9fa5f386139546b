"""Monte Carlo campaigns of any loop, into a resumable SQLite store.

A :class:`Campaign` describes what a case is: a loop made by
:func:`~iictrl.wiring.closed_loop` (or a function that builds one), an
:class:`~iictrl.uncertainty.Uncertainty` over named block parameters, the
loop's inputs, the horizon and RK4 step, the initial state, an optional
feasibility test, and the metrics of a run (:class:`~iictrl.metrics.Tracking`,
:class:`~iictrl.metrics.Peak`, :class:`~iictrl.metrics.TimeAtLimits`, or a
function of your own). :func:`run_campaign` runs N cases of it:

* case k of seed s draws its parameters from its own generator
  (``default_rng([s, k])``; random inputs from ``default_rng([s, k, 1])``),
  so a case's draw and result do not depend on how the cases are chunked
  or which worker runs them;
* cases run in chunks through :func:`~iictrl.backends.compiled.simulate_batch`
  (fixed-step RK4; the numba backend's lockstep batches or the numpy
  batch path) on any `concurrent.futures.Executor` (default: local
  processes; a dask.distributed ``Client`` works through its
  ``get_executor()``);
* each finished chunk is written to a :class:`~iictrl.store.CampaignStore`
  in one transaction (one writer, checked rows): an interrupted campaign
  resumes (``resume=True``) without losing or duplicating a case, and
  gives the bytes of an uninterrupted one (the wall times aside).

Statuses: ``ok``; ``diverged`` (a guard stopped the run: a non-finite
signal, a vanishing estimate; its time is kept as ``t_fail``; or a
:class:`~iictrl.metrics.Tracking` metric with ``lost=`` says the run lost
track, ``t_fail`` NaN);
``infeasible`` (the campaign's feasibility test refused the draw; not
simulated); ``failed`` (not an outcome of the simulation: the worker
raised, or its chunk exceeded the timeout; retried by ``resume``).

The paper's AHV campaigns (:mod:`iictrl.studies.campaign`) are one user
of this machinery: a :class:`Campaign` whose draws, starts, inputs and
metrics are the vehicle's.
"""

import concurrent.futures as cf
import copy
import hashlib
import json
import logging
import math
import os
import pickle
import signal
import threading
import time
from collections.abc import Mapping

import numpy as np

from ._limits import grid_size, rk4_steps, run_signals, time_grid
from ._progress import Progress, progress_mode as _progress_mode
from .store import CampaignStore, RowRules, StoreError

_LOG = logging.getLogger("iictrl")

__all__ = ["Campaign", "run_campaign", "summarize", "run_cases",
           "CampaignInterrupted", "Progress", "CAMPAIGN_BACKENDS"]

#: The batch paths of :func:`run_campaign` ('auto' picks one of the others).
CAMPAIGN_BACKENDS = ("auto", "numpy", "numba")

#: The statuses of a case of a :class:`Campaign`, each with the metrics a
#: stored case of it records beyond the campaign's own (an ok case: every
#: metric name of the campaign).
_GENERIC_STATUSES = ("ok", "diverged", "infeasible", "failed")

_SETUPS = {}          # per process: (campaign token, backend) -> _Setup


def _describe(value):
    """A JSON-able description of an input value or initial state (a
    store's identity): numbers as numbers, arrays by a digest, functions
    by their qualified name."""
    if value is None:
        return None
    if callable(value):
        return (f"function {getattr(value, '__module__', '?')}."
                f"{getattr(value, '__qualname__', repr(value))}")
    if isinstance(value, Mapping):
        return {str(k): _describe(v) for k, v in value.items()}
    a = np.asarray(value, float)
    if a.ndim == 0:
        return float(a)
    return "array " + hashlib.sha256(
        np.ascontiguousarray(a).tobytes()).hexdigest()[:16] + \
        f" {list(a.shape)}"


def _fingerprint(loop):
    """A digest of what makes `loop` the loop it is: its blocks (names,
    kinds, signals, numeric parameters) and its right-hand side and
    outputs at the initial state and at a fixed point near it (so a
    changed gain that lives outside ``params`` shows too), to 10
    significant digits."""
    from .wiring import initial_state
    parts = [loop.name, list(loop.state_labels), list(loop.input_labels),
             list(loop.output_labels)]
    for blk in loop.syslist:
        params = {k: (f"{float(v):.10g}" if np.ndim(v) == 0 and
                      isinstance(v, (int, float, np.number)) else
                      type(v).__name__)
                  for k, v in sorted((getattr(blk, "params", None)
                                      or {}).items())}
        parts.append([blk.name, type(blk).__name__, blk.nstates,
                      list(blk.input_labels), list(blk.output_labels),
                      params])
    try:
        x0 = initial_state(loop)
        defaults = (loop.wiring or {}).get("defaults") or {}
        u0 = np.array([float(defaults.get(n, 0.0))
                       for n in loop.input_labels])
        # at the initial state and near it (at rest, a gain multiplies
        # zero errors); the offsets are fixed, small and distinct
        nudge = 1e-3 * (1.0 + np.arange(loop.nstates) % 7) / 7.0
        with np.errstate(all="ignore"):
            for x in (x0, x0 + nudge * (1.0 + np.abs(x0))):
                dx = loop.dynamics(0.0, x, u0)
                y = loop.output(0.0, x, u0)
                parts.append([f"{v:.10g}" for v in np.concatenate([dx, y])])
    except Exception as exc:        # a guard at the initial state
        parts.append(f"not evaluated: {type(exc).__name__}")
    return hashlib.sha256(json.dumps(parts).encode()).hexdigest()[:24]


class _Setup:
    """What a process builds once per campaign and backend: the loop, its
    compiled form, the output grid, the recorded outputs."""

    def __init__(self, campaign, backend):
        from .backends.compiled import compile_system
        self.loop = campaign.loop
        self.compiled = compile_system(self.loop, backend=backend)
        self.T = time_grid(campaign.horizon, campaign.grid,
                           run_signals(self.loop))
        self.outputs = campaign.recorded_outputs()


class Campaign:
    """A Monte Carlo campaign of one loop (what its cases are).

    Parameters
    ----------
    loop : InterconnectedSystem or callable
        A loop made by :func:`~iictrl.wiring.closed_loop`, or a function
        of no argument returning one (a module-level function: the
        workers then build the loop themselves instead of receiving it).
    uncertainty : Uncertainty or mapping, optional
        Distributions of block parameters, ``{'block.param':
        distribution}`` (:class:`~iictrl.uncertainty.Uncertainty`); each
        name must be a scalar parameter of a block of the loop. Default:
        none (every case is the nominal loop; random inputs still differ).
    inputs : mapping, optional
        ``{input name: value}``: a number, an array over the output grid,
        or a function ``f(T, rng)`` of the grid [s] and the case's
        generator returning an array over it (noise; a module-level
        function). Inputs left out take their declared defaults.
    horizon : float
        Simulated time [s] (> 0; default 10).
    dt : float
        RK4 step [s] (in (0, horizon]; default 0.01).
    grid : float, optional
        Output step [s] the metrics see (default the larger of `dt` and
        horizon/2000).
    x0 : array_like, mapping or callable, optional
        Initial state: the loop's :func:`~iictrl.wiring.initial_state`
        (default), a state vector, ``{'block.state': value}`` (the rest
        at their initial values), or ``f(loop, draw)`` returning a state
        vector per case.
    metrics : sequence, optional
        Metrics of a run: :class:`~iictrl.metrics.Tracking`,
        :class:`~iictrl.metrics.Peak`, :class:`~iictrl.metrics.TimeAtLimits`,
        :class:`~iictrl.metrics.Metric`, or plain functions ``f(resp)``
        returning a float (the metric takes the function's name).
    feasible : callable, optional
        ``feasible(draw)`` returning True, or False or a reason (str) when
        the case should not be simulated (status ``infeasible``).
    name : str, optional
        The campaign's name in its store (default the loop's name).

    Examples
    --------
    >>> camp = iictrl.Campaign(loop, {"plant.a": (-0.3, -0.1)},
    ...                        inputs={"r": 1.0}, horizon=10.0,
    ...                        metrics=[iictrl.Tracking("v", "x_d", tol=0.05)])
    ... # doctest: +SKIP
    >>> out = iictrl.run_campaign("v.sqlite", camp, n=64)   # doctest: +SKIP
    """

    def __init__(self, loop, uncertainty=None, inputs=None, horizon=10.0,
                 dt=0.01, grid=None, x0=None, metrics=(), feasible=None,
                 name=None):
        from ._validate import real_scalar
        from .metrics import campaign_metric
        from .uncertainty import Uncertainty
        self._build = loop if callable(loop) and not hasattr(
            loop, "syslist") else None
        built = self._built_loop() if self._build is not None else loop
        if getattr(built, "wiring", None) is None:
            raise TypeError(f"loop must be a loop made by iictrl.closed_loop "
                            f"(or a function returning one), got "
                            f"{type(built).__name__}")
        self._loop = built
        self.horizon = real_scalar(horizon, "horizon [s]", low=0,
                                   low_open=True)
        self.dt = real_scalar(dt, "dt [s]", low=0, high=self.horizon,
                              low_open=True)
        self.grid = real_scalar(
            max(self.dt, self.horizon / 2000.0) if grid is None else grid,
            "grid [s]", low=0, high=self.horizon, low_open=True)
        self.uncertainty = Uncertainty(uncertainty or {})
        self.uncertainty.check_loop(built)
        self.inputs = self._check_inputs(built, inputs)
        self.x0 = x0
        if x0 is not None and not callable(x0):
            self._fixed_x0(built)          # checked now, not per case
        if feasible is not None and not callable(feasible):
            raise TypeError(f"feasible must be a function of the draw, got "
                            f"{feasible!r}")
        self.feasible = feasible
        if isinstance(metrics, (str, bytes)) or callable(metrics):
            metrics = (metrics,)
        self.metrics = tuple(copy.copy(campaign_metric(m)).bind(
            built, self.horizon) for m in metrics)
        names = [n for m in self.metrics for n in m.names]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"metrics: the names {dup} are given twice")
        reserved = sorted(set(names) & {"t_fail"})
        if reserved:
            raise ValueError(f"metrics: {reserved} is the name of a "
                             f"diverged case's failure time")
        self.metric_names = tuple(names)
        self.name = built.name if name is None else str(name)
        self.fingerprint = _fingerprint(built)
        # sizes before anything is allocated: a case's recorded outputs
        # on the grid, and its RK4 steps
        grid_size(self.horizon, self.grid, len(self.recorded_outputs()) + 1)
        rk4_steps(np.array([0.0, self.horizon]), self.dt)

    # -- the loop ---------------------------------------------------------
    def _built_loop(self):
        try:
            return self._build()
        except Exception as exc:
            raise ValueError(f"loop: building it raised "
                             f"{type(exc).__name__}: {exc}") from exc

    @property
    def loop(self):
        """The campaign's loop (built again in a worker from `loop`'s
        function, when one was given)."""
        if self._loop is None:
            self._loop = self._built_loop()
        return self._loop

    def __getstate__(self):
        state = dict(self.__dict__)
        if getattr(self, "_build", None) is not None:
            state["_loop"] = None          # the worker builds it
        return state

    @staticmethod
    def _check_inputs(loop, inputs):
        out = {}
        for name, value in dict(inputs or {}).items():
            if name not in loop.input_labels:
                raise ValueError(f"inputs: {name!r} is not an input of the "
                                 f"loop (inputs: {loop.input_labels})")
            if callable(value):
                out[name] = value
                continue
            a = np.asarray(value, float)
            if a.ndim > 1 or not np.isfinite(a).all():
                raise ValueError(f"inputs[{name!r}] must be a finite number, "
                                 f"an array over the output grid or a "
                                 f"function f(T, rng)")
            out[name] = float(a) if a.ndim == 0 else a
        return out

    def _fixed_x0(self, loop):
        from .wiring import initial_state
        if isinstance(self.x0, Mapping):
            return initial_state(loop, dict(self.x0))
        x = np.asarray(self.x0, float)
        if x.shape != (loop.nstates,) or not np.isfinite(x).all():
            raise ValueError(f"x0 must be {loop.nstates} finite states, a "
                             f"mapping {{'block.state': value}} or a "
                             f"function f(loop, draw), got shape {x.shape}")
        return x

    def recorded_outputs(self):
        """The outputs the metrics read (every output when one of them
        does not say)."""
        if any(m.signals is None for m in self.metrics):
            return list(self.loop.output_labels)
        want = {s for m in self.metrics for s in m.signals}
        return [n for n in self.loop.output_labels if n in want] or \
            list(self.loop.output_labels[:1])

    # -- identity ---------------------------------------------------------
    @property
    def token(self):
        """What the per-process setup cache knows this campaign by."""
        return json.dumps([self.fingerprint, self.identity()],
                          sort_keys=True)

    def identity(self):
        """The campaign's identity, as its store records it (without n,
        seed and backend)."""
        return {"kind": "loop", "campaign": self.name,
                "loop": self.fingerprint, "horizon": self.horizon,
                "dt": self.dt, "grid": self.grid,
                "uncertainty": self.uncertainty.describe(),
                "inputs": _describe(self.inputs),
                "x0": _describe(self.x0),
                "feasible": _describe(self.feasible),
                "metrics": [m.describe() for m in self.metrics],
                "metric_names": list(self.metric_names)}

    def meta(self, n, seed, backend):
        """The store's meta of `n` cases of seed `seed` on `backend`."""
        return {**self.identity(), "n": int(n), "seed": int(seed),
                "backend": backend}

    def rules(self, meta):
        """The :class:`~iictrl.store.RowRules` of a store of this kind."""
        return generic_rules(meta)

    def summarize(self, store, worst=5):
        """:func:`summarize` of a store of this campaign."""
        return summarize(store, worst)

    def box(self):
        """The campaign's box for a worst-case search
        (:func:`~iictrl.worstcase.worst_case`): ``(names, low, high)``, one
        entry per uncertain parameter; every one must be a Uniform range
        (ValueError otherwise)."""
        from .uncertainty import Uniform
        spec = self.uncertainty.spec
        if not spec:
            raise ValueError("campaign: the search needs an uncertainty box "
                             "(its uncertainty is empty)")
        bad = [n for n, d in spec.items() if not isinstance(d, Uniform)]
        if bad:
            raise ValueError(f"campaign: every uncertain parameter must be "
                             f"a Uniform range for a box search, not {bad}")
        names = list(spec)
        return (names, np.array([spec[n].low for n in names], float),
                np.array([spec[n].high for n in names], float))

    def check_args(self, n):
        """`n` as used (ValueError naming it)."""
        if isinstance(n, bool) or not (isinstance(n, (int, np.integer))
                                       and n >= 1):
            raise ValueError(f"n must be an integer >= 1, got {n!r}")
        return int(n)

    def pick_backend(self, backend):
        """The backend 'auto' means for this campaign: numba when it is
        installed and the loop compiles on it, else numpy (the reason
        logged)."""
        from .backends.fused import numba_available
        if backend != "auto":
            return backend
        if not numba_available():
            _LOG.info("backend='auto': numba is not installed; the campaign "
                      "runs on the numpy batch path")
            return "numpy"
        try:
            self.setup("numba")
        except ValueError as exc:          # a block without a numba kernel
            _LOG.info("backend='auto': %s; the campaign runs on the numpy "
                      "batch path", exc)
            return "numpy"
        return "numba"

    def setup(self, backend):
        """The per-process ``_Setup`` (built at the first use)."""
        key = (self.token, backend)
        if key not in _SETUPS:
            _SETUPS.clear()
            _SETUPS[key] = _Setup(self, backend)
        return _SETUPS[key]

    def check_step(self, backend):
        """Refuse an RK4 step the loop's fastest linear block makes
        unstable (every case would be reported as diverged)."""
        from .backends.compiled import _check_rk4_step
        _check_rk4_step(self.setup(backend).compiled, self.dt)

    # -- one case ---------------------------------------------------------
    def draw(self, seed, case):
        """The parameters of case `case`: ``{'block.param': value}``."""
        return self.uncertainty.draw(seed, case)

    def start(self, setup, seed, case, draw):
        """The case's initial state, or ``(None, reason, metrics)`` when
        it is infeasible; else ``(x0, None, metrics)`` with the metrics
        every simulated case records beyond the campaign's."""
        if self.feasible is not None:
            verdict = self.feasible(draw)
            if verdict is not True:
                reason = verdict if isinstance(verdict, str) and verdict \
                    else "the feasibility test refused the draw"
                return None, reason, {}
        if self.x0 is None:
            from .wiring import initial_state
            return initial_state(setup.loop), None, {}
        if callable(self.x0):
            x = np.asarray(self.x0(setup.loop, draw), float)
            if x.shape != (setup.loop.nstates,):
                raise ValueError(f"x0({draw}) returned shape {x.shape}, "
                                 f"expected ({setup.loop.nstates},)")
            return x, None, {}
        return self._fixed_x0(setup.loop), None, {}

    def unrecoverable(self, setup, seed, case, draw):
        """Why a lost case was beyond any controller, or None.

        Called only for cases the loop lost (status ``diverged``); a
        reason turns the case ``infeasible``. The test must not depend on
        the controller (a bound on what any controller could do), so that
        testing only the lost cases is the same as testing every case: a
        case it refuses cannot have been kept. The generic campaign has
        none (None)."""
        return None

    def case_inputs(self, setup, seed, cases):
        """The inputs of `cases` for :func:`simulate_batch`: fixed values
        shared, functions of (T, rng) called per case with
        ``default_rng([seed, case, 1])``."""
        T = setup.T
        U, random = {}, [n for n, v in self.inputs.items() if callable(v)]
        for name, value in self.inputs.items():
            if callable(value):
                continue
            if np.ndim(value) == 1 and len(value) != len(T):
                raise ValueError(f"inputs[{name!r}] has {len(value)} "
                                 f"samples, the output grid {len(T)}")
            U[name] = value
        if random:
            per = {n: [] for n in random}
            for c in cases:
                rng = np.random.default_rng([int(seed), int(c), 1])
                for n in random:
                    a = np.asarray(self.inputs[n](T, rng), float)
                    if a.shape != T.shape:
                        raise ValueError(f"inputs[{n!r}](T, rng) returned "
                                         f"shape {a.shape}, expected "
                                         f"{T.shape}")
                    per[n].append(a)
            U.update({n: np.array(v) for n, v in per.items()})
        return U

    def case_params(self, setup, draws):
        """Per-case block parameters of `draws` for :func:`simulate_batch`."""
        return self.uncertainty.batch_params(draws)

    def evaluate(self, setup, resp, extra):
        """Metrics, status and reason of a finished run: ``diverged``
        when a metric's verdict says it lost track (``t_fail`` NaN: no
        guard stopped it), else ``ok``."""
        metrics = dict(extra)
        for m in self.metrics:
            metrics.update(m(resp))
        for m in self.metrics:
            why = m.verdict(metrics) if hasattr(m, "verdict") else None
            if why:
                metrics["t_fail"] = float("nan")
                return metrics, "diverged", why
        return metrics, "ok", ""

    def run_cases(self, seed, cases, backend="numpy", threads=None):
        """Run some cases together (what a worker executes).

        Returns
        -------
        list of dict
            Per case, by case id: ``case``, ``draw``, ``status``,
            ``reason``, ``metrics``, ``elapsed`` [s] (the chunk's wall
            time divided by its size).
        """
        from .backends.compiled import simulate_batch
        setup = self.setup(backend)
        t0 = time.perf_counter()
        rows, keep, draws, X0, extras = [], [], [], [], []
        for c in [int(c) for c in cases]:
            d = self.draw(seed, c)
            x0, why, extra = self.start(setup, seed, c, d)
            if x0 is None:
                rows.append(dict(case=c, draw=d, status="infeasible",
                                 reason=why, metrics=extra))
                continue
            keep.append(c)
            draws.append(d)
            X0.append(x0)
            extras.append(extra)
        if keep:
            res = simulate_batch(
                setup.compiled, setup.T, self.case_inputs(setup, seed, keep),
                np.array(X0), n=len(keep), dt=self.dt, record_states=False,
                outputs=setup.outputs, params=self.case_params(setup, draws),
                threads=threads, progress=False)   # the campaign reports
            for k, c in enumerate(keep):
                if res.status[k] != "ok":
                    exc = res.errors[k]
                    # the time of the failure is kept (the case
                    # re-simulates bit-identically from its draw)
                    rows.append(dict(
                        case=c, draw=draws[k], status="diverged",
                        reason=f"{type(exc).__name__}: {exc}",
                        metrics={"t_fail": float(res.failed_at[k]),
                                 **extras[k]}))
                    continue
                metrics, status, reason = self.evaluate(
                    setup, res.response(k), extras[k])
                rows.append(dict(case=c, draw=draws[k], status=status,
                                 reason=reason, metrics=metrics))
        for r in rows:
            if r["status"] == "diverged":
                why = self.unrecoverable(setup, seed, r["case"], r["draw"])
                if why:
                    r["status"] = "infeasible"
                    r["reason"] = f"{why} (the loop lost it: {r['reason']})"
                    if "feasible" in r["metrics"]:
                        r["metrics"]["feasible"] = 0.0
        rows.sort(key=lambda r: r["case"])
        per = (time.perf_counter() - t0) / max(len(rows), 1)
        for r in rows:
            r["elapsed"] = per
        return rows


def run_cases(campaign, seed, cases, backend="numpy", threads=None):
    """What a worker runs: :meth:`Campaign.run_cases`."""
    return campaign.run_cases(seed, cases, backend, threads)


def generic_rules(meta):
    """The :class:`~iictrl.store.RowRules` of a :class:`Campaign` store
    (from its meta: n cases, the metric and draw names)."""
    names = tuple(meta["metric_names"])
    return RowRules(n=int(meta["n"]),
                    metrics={"ok": names, "diverged": ("t_fail",),
                             "infeasible": (), "failed": ()},
                    draw_keys=tuple(u[0] for u in meta["uncertainty"]))


def run_campaign(store: str | os.PathLike, campaign: "Campaign", n: int,
                 seed: int = 0, workers: int | None = None,
                 executor: cf.Executor | None = None,
                 chunk: int | None = None, resume: bool = False,
                 progress: bool | None = None,
                 timeout: float | None = None,
                 oversubscribe: bool = False,
                 backend: str = "auto") -> dict:
    """Run (or resume) `n` cases of a campaign into an SQLite store.

    The store has one writer at a time (:class:`~iictrl.store.CampaignStore`
    holds its lock for the whole run); every argument is checked, and the
    store opened for writing, before anything is computed or written.

    Parameters
    ----------
    store : str
        SQLite file.
    campaign : Campaign
        What a case is.
    n : int
        Number of cases (>= 1; the store must fit on its disk).
    seed : int
        Campaign seed (>= 0).
    workers : int, optional
        Local worker processes (default: the CPU count; at most the CPU
        count unless `oversubscribe`); with `executor`, the number of
        chunks kept in flight.
    executor : concurrent.futures.Executor or dask Client, optional
        Where chunks run (default a local ProcessPoolExecutor, whose
        workers exit when this process dies). The campaign is sent to
        the workers by pickle: its loop (or the function that builds
        it), inputs and metrics must pickle (checked before the store
        is written, for the local pool, a ProcessPoolExecutor and dask;
        a TypeError says what did not pickle).
    chunk : int, optional
        Cases per chunk (default n / workers, 8..512).
    resume : bool
        Continue a store that already holds cases of this campaign: the
        missing cases run, and so do the cases recorded as ``failed``.
        Without it, a non-empty store is an error; with it, a store that
        does not exist is an error. A finished store is only read.
    progress : bool, optional
        True: a progress bar on stderr (tqdm's when installed); False:
        none; default None: the bar on a terminal, else a line on the
        ``iictrl`` logger every 10 s (``iictrl._progress.Progress``).
    timeout : float, optional
        Wall-clock limit per chunk [s]; a chunk over it has its cases
        recorded as ``failed`` and the campaign goes on.
    oversubscribe : bool
        Allow more local workers than CPUs.
    backend : {'auto', 'numpy', 'numba'}, optional
        The batch path; 'auto' (default): the one an existing store
        records, else numba when installed and the loop compiles on it,
        else numpy. Recorded in the store.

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
    TypeError
        `campaign` is not a :class:`Campaign`, or does not pickle for
        worker processes (nothing is written).
    iictrl.store.StoreError
        The store is another campaign's, not a store, read-only, full, or
        in use by another run.
    CampaignInterrupted
        SIGINT or SIGTERM (in the main thread): every finished chunk is
        kept; the message says how many and how to resume.
    """
    if not isinstance(campaign, Campaign):
        raise TypeError(f"campaign must be an iictrl.Campaign, got "
                        f"{type(campaign).__name__} (the paper's AHV "
                        f"scenarios run through "
                        f"iictrl.studies.campaign.run_campaign)")
    n = campaign.check_args(n)
    workers = check_execution(seed, workers, executor, chunk, timeout,
                              oversubscribe, backend)
    _check_resume(store, resume)
    backend = stored_backend(store, campaign.rules) if backend == "auto" \
        and _has_store(store) else campaign.pick_backend(backend)
    return execute(store, campaign, campaign.meta(n, seed, backend), n,
                   seed, workers, executor, chunk, resume, progress,
                   timeout, backend)


def check_execution(seed, workers, executor, chunk, timeout, oversubscribe,
                    backend):
    """The execution arguments of a campaign, checked (ValueError naming
    the argument and its range); returns the workers as used."""
    if isinstance(seed, bool) or not (isinstance(seed, (int, np.integer))
                                      and seed >= 0):
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if timeout is not None and not timeout > 0:
        raise ValueError(f"timeout must be > 0 [s] or None, got {timeout!r}")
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
    return workers


def _has_store(store):
    return os.path.exists(store) and os.path.getsize(store) > 0


def stored_backend(store, rules):
    """The backend an existing store records (a campaign goes on as it
    began; a store without one is numpy's). A file that is not a store
    raises StoreError here, before any loop is built."""
    with CampaignStore(store, None, mode="r", rules=rules) as st:
        return st.meta.get("backend", "numpy")


def execute(store, campaign, meta, n, seed, workers, executor, chunk,
            resume, progress, timeout, backend):
    """Run the missing cases of a checked campaign into `store` (the
    common part of every campaign's ``run_campaign``)."""
    t0 = time.perf_counter()
    n_todo, finished = _stored_state(store, meta, n, resume, campaign.rules)
    if finished:                        # nothing to run
        out = campaign.summarize(store)
        out["wall_time"] = time.perf_counter() - t0
        out["ran"] = 0
        return out
    window = max(1, int(workers))
    if chunk is None:
        # large batches amortize numpy's per-operation overhead (a
        # right-hand side costs 1.2 ms for 256 cases, 1.9 ms for 1000)
        chunk = int(min(512, max(8, math.ceil(n_todo / workers))))
    _check_sizes(store, n_todo, min(chunk, n_todo), window,
                 campaign.horizon, campaign.dt, executor is None)
    campaign.check_step(backend)
    if executor is None or isinstance(executor, cf.ProcessPoolExecutor) \
            or hasattr(executor, "get_executor"):     # processes, dask
        _check_picklable(campaign)
    with CampaignStore(store, meta, rules=campaign.rules) as st:
        done = st.done()
        # infrastructure failures are retried on resume
        done = done - st.failed() if resume else done
        todo = [c for c in range(n) if c not in done]
        chunks = [todo[i:i + chunk] for i in range(0, len(todo), chunk)]
        ran = _run_chunks(st, chunks, campaign, seed, executor, workers,
                          window, timeout, progress, n, backend)
        out = campaign.summarize(st)
    out["wall_time"] = time.perf_counter() - t0
    out["ran"] = ran
    return out


def _check_picklable(campaign):
    """Every chunk reaches its worker by pickle: a campaign that does not
    pickle is refused before the store is written (each case would
    otherwise be recorded as a worker error)."""
    try:
        pickle.dumps(campaign)
    except Exception as exc:
        raise TypeError(
            f"campaign must pickle to reach the worker processes, but "
            f"{type(exc).__name__}: {exc}. Define the loop (or the "
            f"function that builds it), the input functions and the "
            f"metric functions at the top level of a module the workers "
            f"can import (a .py file, or the script run as __main__), not "
            f"as lambdas or in code run by exec") from None


def summarize(store, worst=5):
    """Status counts, tracking shares, metric percentiles and the worst
    cases of a :class:`Campaign` store.

    Parameters
    ----------
    store : CampaignStore or str
    worst : int
        How many worst cases to list (by the first tracking metric's
        final-window error, else not ranked).

    Returns
    -------
    dict
        ``meta``, ``cases``, ``status`` counts, ``infeasible`` and
        ``feasible`` counts; over the feasible cases ``success_rate``
        (status ok) and ``tracking``: per :class:`~iictrl.metrics.Tracking`
        pair ``'output:reference'``, ``tol``, ``window`` [s] and
        ``share`` (ok cases whose final-window max ``|error|`` <= tol, over
        the feasible cases; NaN without a tol); ``percentiles``
        {metric: {p5, p50, p95, max}} over ok cases; ``worst`` and
        ``failed`` (the non-ok cases with their reasons).
    """
    own = isinstance(store, (str, os.PathLike))
    st = CampaignStore(store, mode="r", rules=_summary_rules) if own \
        else store
    try:
        rows = st.rows()
        meta = dict(st.meta)
    finally:
        if own:
            st.close()
    if meta.get("kind") != "loop":
        raise ValueError(f"store {getattr(st, 'path', store)!r} is not a "
                         f"store of an iictrl.Campaign (its meta has no "
                         f"kind 'loop'); the AHV scenarios' stores are "
                         f"read by iictrl.studies.campaign.summarize")
    counts = {}
    for r in rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    ok = [r for r in rows if r["status"] == "ok"]
    infeasible = counts.get("infeasible", 0)
    nf = len(rows) - infeasible
    pct = {}
    for m in meta["metric_names"]:
        vals = np.array([r["metrics"][m] for r in ok], float)
        if vals.size:
            pct[m] = {"p5": float(np.percentile(vals, 5)),
                      "p50": float(np.percentile(vals, 50)),
                      "p95": float(np.percentile(vals, 95)),
                      "max": float(np.max(vals))}
    tracking = {}
    for d in meta["metrics"]:
        if d[0] != "tracking":
            continue
        out, ref, window, tol = d[1:5]
        key = f"{out}_err_max_last"
        share = float("nan") if tol is None or not nf else sum(
            r["metrics"][key] <= tol for r in ok) / nf
        tracking[f"{out}:{ref}"] = {"tol": tol, "window": window,
                                    "share": share}
    ranked = ok
    first = next((d for d in meta["metrics"] if d[0] == "tracking"), None)
    if first is not None:
        ranked = sorted(ok, key=lambda r: -r["metrics"][
            f"{first[1]}_err_max_last"])
    return {"meta": meta, "cases": len(rows), "status": counts,
            "infeasible": infeasible, "feasible": nf,
            "success_rate": len(ok) / nf if nf else float("nan"),
            "tracking": tracking, "percentiles": pct,
            "worst": [{k: r[k] for k in ("case", "status", "metrics",
                                         "draw")} for r in ranked[:worst]],
            "failed": [{k: r[k] for k in ("case", "status", "reason",
                                          "draw")}
                       for r in rows if r["status"] != "ok"]}


def _summary_rules(meta):
    """Rules of a store summarize opens: a Campaign store's, else none
    (the message then says whose store it is)."""
    return generic_rules(meta) if meta.get("kind") == "loop" else None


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
    from ._limits import available_memory, format_bytes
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


def _check_resume(store, resume):
    """Refuse to resume a store that does not exist."""
    if resume and not os.path.exists(store):
        raise ValueError(f"store {store!r} does not exist: nothing to "
                         f"resume (check the path, or drop --resume to "
                         f"start the campaign)")


def _stored_state(store, meta, n, resume, rules):
    """Cases still to run in an existing store (all n for a new one), and
    whether it is finished."""
    if not os.path.exists(store):
        return n, False
    # read first: a finished store needs no lock and no write access
    with CampaignStore(store, meta, mode="r", rules=rules) as st:
        done = st.done()
        failed = st.failed()
        if done and not resume:
            raise ValueError(f"store {store!r} already holds "
                             f"{len(done)} cases of this campaign; pass "
                             f"resume=True (--resume) to continue it")
        if not set(range(n)) - (done - failed):
            return 0, True
    return n - len(done - failed), False


def _run_chunks(st, chunks, campaign, seed, executor, workers, window,
                timeout, progress, n, backend="numpy"):
    """Run `chunks` of `campaign` through the executor into the store
    `st`; returns the number of cases run."""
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
        st.write([dict(case=k, draw=campaign.draw(seed, k),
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
                    fut = ex.submit(run_cases, campaign, seed, c, backend,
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

