"""Comparison of adaptive laws on the mass-damper-spring study (issue 7).

Every law is the same controller
(:func:`~iictrl.studies.mds.mds_closed_loop`) with another option of the
one adaptive law (:class:`~iictrl.adaptive.StepGains`
``modification``/``estimator``); σ, r, θ0 and θ̂(0) are the study's
(docs/method.md). The laws, in :data:`LAWS`:

======================  ====================================================
``ii-sigma``            the paper: I&I with σ-modification
``ii-pure``             I&I, σ = 0
``ii-switching``        I&I, switching σ, M0 = 2 per entry
``ii-emod``             I&I, e-modification with σ_e = σ / 0.05 m (so the
                        leakage equals the σ-law's at |x̄_2| = 0.05 m/s)
``ii-deadzone``         I&I with σ and a dead zone e0 = 0.005 m/s
``ii-projection``       I&I with σ and projection of θ̂ onto
                        [−2, 2]³ × [0.05, 3] (1/m kept positive)
``lyap-sigma``          certainty-equivalence (Lyapunov) law with σ
``lyap-pure``           certainty-equivalence law, σ = 0
======================  ====================================================

The runs are batched over the noise seeds (RK4 at 1 ms, the noise sample
time; 2.9e-5 of range from the adaptive solver on a 5 s Fig. 3 run).
"""

import functools

import numpy as np

from .._limits import run_signals, time_grid
from ..backends.compiled import for_backend
from ..metrics import Metric
from ..montecarlo import Campaign, run_campaign
# the law registry (re-exported: iictrl.studies.compare.LAWS and the loops
# stay)
from .laws import LAWS, ahv_law_loop, mds_law_loop
from .mds import ESTIMATES, MDSSettings, mds_closed_loop, mds_noise

__all__ = ["LAWS", "mds_law_loop", "ahv_law_loop", "compare_mds",
           "MDSNoiseCampaign",
           "disturbance_mds", "compare_mds_disturbance", "compare_ahv",
           "format_comparison", "theorem1_mds"]


def _tv(y):
    return float(np.sum(np.abs(np.diff(y))))


class _NoiseMetrics:
    """The per-seed metrics of :func:`compare_mds` (a campaign metric:
    module level, so it pickles; its repr is its identity in a store)."""

    def __init__(self, t_settle):
        self.t_settle = float(t_settle)

    def __repr__(self):
        return f"_NoiseMetrics(t_settle={self.t_settle!r})"

    def __call__(self, resp):
        T = resp.time
        y = {n: np.asarray(resp.outputs[n]) for n in _NOISE_SIGNALS}
        after = T >= self.t_settle
        half = T >= T[-1] / 2
        e = (y["x1"] - y["x_d"])[after]
        mid = int(np.argmax(half))
        out = {"rms_error": float(np.sqrt(np.mean(e ** 2))),
               "max_error": float(np.max(np.abs(e))),
               "tv_u_c": _tv(y["u_c"]),
               "tv_estimates": sum(_tv(y[p]) for p in ESTIMATES),
               "drift": max(float(np.max(np.abs(y[p][half] - y[p][mid])))
                            for p in ESTIMATES)}
        out.update({f"final_{p}": float(y[p][-1]) for p in ESTIMATES})
        return out


_NOISE_SIGNALS = ("x1", "x_d", "u_c") + tuple(ESTIMATES)
_NOISE_METRICS = ("rms_error", "max_error", "tv_u_c", "tv_estimates",
                  "drift")


class MDSNoiseCampaign(Campaign):
    """The Fig. 3 noise runs of one law as a campaign: case k is noise
    seed k, Δ = :func:`~iictrl.studies.mds.mds_noise` (k) × `noise_scale`
    [N], the reference step of the study; RK4 at `dt` [s] on the noise's
    grid (``settings.noise_dt``). Metrics per case: ``rms_error``,
    ``max_error`` [m] (x1 − x_d for t >= `t_settle`), ``tv_u_c`` [N],
    ``tv_estimates``, ``drift`` and ``final_<estimate>``
    (:func:`compare_mds`)."""

    def __init__(self, law, settings=MDSSettings(), horizon=30.0, dt=1e-3,
                 noise_scale=1.0, t_settle=5.0):
        self.settings = settings
        self.noise_scale = float(noise_scale)
        super().__init__(
            functools.partial(mds_law_loop, law, settings),
            inputs={"r": settings.reference}, horizon=horizon, dt=dt,
            grid=settings.noise_dt,
            metrics=[Metric(_NoiseMetrics(t_settle),
                            names=_NOISE_METRICS + tuple(
                                f"final_{p}" for p in ESTIMATES),
                            signals=_NOISE_SIGNALS)],
            name=f"mds-noise-{law}")

    def case_inputs(self, setup, seed, cases):
        U = super().case_inputs(setup, seed, cases)
        U["Delta"] = np.array([mds_noise(int(c), self.settings,
                                         horizon=self.horizon)[1]
                               for c in cases]) * self.noise_scale
        return U

    def meta(self, n, seed, backend):
        out = super().meta(n, seed, backend)
        out["noise"] = {"scale": self.noise_scale,
                        "variance": self.settings.noise_variance,
                        "dt": self.settings.noise_dt}
        return out


def compare_mds(laws=LAWS, seeds=20, horizon=30.0, settings=MDSSettings(),
                noise_scale=1.0, dt=1e-3, t_settle=5.0, backend="numpy",
                store_dir=None):
    """Fig. 3 noise runs of every law over the same seeds.

    Each law is an :class:`MDSNoiseCampaign` of `seeds` cases, run in
    this process on the campaign machinery (:func:`iictrl.run_campaign`)
    into a store per law.

    Parameters
    ----------
    laws : sequence of str
        From :data:`LAWS`.
    seeds : int
        Noise seeds 0..seeds−1 (>= 2).
    horizon : float
        Simulated time [s] (> 2 t_settle).
    noise_scale : float
        Factor on the noise standard deviation (1: the paper's variance).
    dt : float
        RK4 step [s].
    t_settle : float
        Start of the error metrics [s].
    backend : {'numpy', 'numba', 'auto'}
        Path of the batch (:func:`~iictrl.backends.compiled.for_backend`;
        'auto': numba when installed). Every path gives a seed the same
        run to rounding.
    store_dir : path, optional
        Keep the stores there, ``mds-noise-<law>.sqlite`` (default: a
        temporary folder, removed); a store already there is read (and
        continued if it was interrupted) instead of run again.

    Returns
    -------
    dict
        Per law: ``lost`` (seeds whose run a guard stopped) and, over the
        other seeds, median and 90th percentile of ``rms_error`` and
        ``max_error`` (x1 − x_d for t >= t_settle [m]), ``tv_u_c`` [N],
        ``tv_estimates`` (sum over the four estimates), ``drift`` (max
        over estimates of max |θ̂(t) − θ̂(T/2)| in the second half), and
        ``final_spread`` (max over estimates of the standard deviation of
        the final estimate across seeds).
    """
    import concurrent.futures as cf
    import os
    import shutil
    import tempfile
    from ..store import CampaignStore
    if not (isinstance(seeds, int) and seeds >= 2):
        raise ValueError(f"seeds must be an integer >= 2, got {seeds!r}")
    if not horizon > 2 * t_settle:
        raise ValueError(f"horizon must be > {2 * t_settle:g} s, got "
                         f"{horizon!r}")
    # every seed's run at once: seeds x signals per sample
    loop = mds_closed_loop("sigma", settings)
    time_grid(horizon, settings.noise_dt, seeds * run_signals(loop))
    out = {"seeds": seeds, "horizon": horizon, "noise_scale": noise_scale,
           "laws": {}}
    folder = tempfile.mkdtemp(prefix="iictrl-mds-") if store_dir is None \
        else os.fspath(store_dir)
    try:
        for name in laws:
            camp = MDSNoiseCampaign(name, settings, horizon, dt,
                                    noise_scale, t_settle)
            path = os.path.join(folder, f"mds-noise-{name}.sqlite")
            # one chunk of every seed, in this process (a thread)
            with cf.ThreadPoolExecutor(1) as ex:
                run_campaign(path, camp, seeds, seed=0, executor=ex,
                             workers=1, chunk=seeds, progress=False,
                             resume=os.path.exists(path),
                             backend="numba" if backend == "numba" else
                             "numpy" if backend == "numpy" else "auto")
            with CampaignStore(path, mode="r") as st:
                rows = sorted(st.rows(), key=lambda r: r["case"])
            ok = [r for r in rows if r["status"] == "ok"]
            per = {m: [r["metrics"][m] for r in ok] for m in _NOISE_METRICS}
            summary = {m: {"median": float(np.median(v)),
                           "p90": float(np.percentile(v, 90))}
                       for m, v in per.items() if v}
            finals = [[r["metrics"][f"final_{p}"] for p in ESTIMATES]
                      for r in ok]
            summary["final_spread"] = float(np.max(np.std(
                finals, axis=0))) if len(finals) > 1 else float("nan")
            summary["lost"] = [r["case"] for r in rows
                               if r["status"] != "ok"]
            out["laws"][name] = summary
    finally:
        if store_dir is None:
            shutil.rmtree(folder, ignore_errors=True)
    return out


def disturbance_mds(law, settings=MDSSettings(), amplitude=2.0, offset=0.5,
                    omega=0.5, horizon=3000.0, dt=0.25, rtol=1e-6,
                    atol=1e-8, backend="auto", keep_every=20):
    """One long MDS run of law `law` under a bounded disturbance.

    Δ(t) = offset + amplitude·sin(ω t) [N], sampled every `dt` s and
    interpolated linearly (so |Δ| <= |offset| + amplitude), with the
    constant reference of Fig. 2: after the transient the regressor is
    not persistently exciting, the setting in which a pure adaptive law's
    estimates can drift under a bounded disturbance (Ioannou & Kokotović
    1983).

    Parameters
    ----------
    law : str
        From :data:`LAWS`.
    settings : MDSSettings, optional
    amplitude, offset : float, optional
        [N] (defaults 2 and 0.5).
    omega : float, optional
        [rad/s] (default 0.5).
    horizon : float, optional
        [s] (default 3000).
    dt : float, optional
        Input and output grid [s] (default 0.25).
    rtol, atol : float, optional
        Solver tolerances (default 1e-6, 1e-8: the drift rate of the pure
        law changes by < 1e-3 relative against the study's 1e-8/1e-10).
    backend : str, optional
        :func:`~iictrl.backends.compiled.for_backend` (default 'auto').
    keep_every : int, optional
        Thinning of the returned trajectories (default every 20th sample).

    Returns
    -------
    dict
        ``status`` ('ok' or the error's class) and ``reason``; ``t_end``
        [s]; per estimate (:data:`~iictrl.studies.mds.ESTIMATES`) the
        ``final`` value, ``max_abs`` |θ̂ + β| and ``slope`` over the second
        half (least squares, [unit/s]); ``drift`` (max |θ̂(t) − θ̂(T/2)|
        over the second half, worst estimate), ``max_slope`` (worst
        |slope|), ``min_ghat`` (smallest ĝ_2 = estimate of 1/m),
        ``rms_error`` of x1 − x_d over the second half [m]; and the thinned
        ``time``, ``estimates``.
    """
    from ..simulation import simulate
    from ..errors import IictrlError
    s = settings
    loop = mds_law_loop(law, s)
    T = time_grid(horizon, dt, run_signals(loop), what="disturbance horizon")
    D = offset + amplitude * np.sin(omega * T)
    out = {"law": law, "amplitude": amplitude, "offset": offset,
           "omega": omega, "horizon": horizon, "status": "ok",
           "reason": None}
    try:
        r = simulate(for_backend(loop, backend), T,
                     {"r": s.reference, "Delta": D}, rtol=rtol, atol=atol)
    except IictrlError as exc:
        out.update(status=type(exc).__name__, reason=str(exc),
                   t_end=getattr(exc, "t", None))
        return out
    # plain arrays (python-control's NamedSignal loses its labels when
    # sliced)
    y = {n: np.asarray(r.outputs[n]) for n in r.output_labels}
    half = T >= T[-1] / 2
    mid = int(np.argmax(half))
    per = {}
    for p in ESTIMATES:
        slope = float(np.polyfit(T[half], y[p][half], 1)[0])
        per[p] = {"final": float(y[p][-1]),
                  "max_abs": float(np.max(np.abs(y[p]))),
                  "slope": slope}
    e = (y["x1"] - y["x_d"])[half]
    out.update(
        t_end=float(T[-1]), estimates_summary=per,
        drift=max(float(np.max(np.abs(y[p][half] - y[p][mid])))
                  for p in ESTIMATES),
        max_slope=max(abs(v["slope"]) for v in per.values()),
        min_ghat=float(np.min(y["ghat_x2"])),
        rms_error=float(np.sqrt(np.mean(e ** 2))),
        time=T[::keep_every],
        estimates={p: y[p][::keep_every] for p in ESTIMATES})
    return out


def compare_mds_disturbance(laws=LAWS, executor=None, workers=None,
                            **kwargs):
    """:func:`disturbance_mds` for every law, in parallel.

    Parameters
    ----------
    laws : sequence of str
        From :data:`LAWS`.
    executor : concurrent.futures.Executor, optional
        Default: local processes (`workers`, default the CPU count).
    **kwargs
        Passed to :func:`disturbance_mds` (amplitude, offset, omega,
        horizon, ...).

    Returns
    -------
    dict
        ``laws``: law -> the dict of :func:`disturbance_mds`; and the
        disturbance settings.
    """
    from concurrent.futures import ProcessPoolExecutor
    for name in laws:
        if name not in LAWS:
            raise ValueError(f"law must be one of {LAWS}, got {name!r}")
    own = executor is None
    if own:
        executor = ProcessPoolExecutor(max_workers=workers)
    try:
        futures = {name: executor.submit(disturbance_mds, name, **kwargs)
                   for name in laws}
        res = {name: f.result() for name, f in futures.items()}
    finally:
        if own:
            executor.shutdown()
    first = next(iter(res.values()))
    return {k: first[k] for k in ("amplitude", "offset", "omega",
                                  "horizon")} | {"laws": res}


#: Metrics of the per-law AHV table (campaign metric names).
AHV_COLUMNS = ("V_err_max_last", "h_err_max_last", "V_err_rms", "h_err_rms",
               "delta_e_late_pp_deg")


def compare_ahv(laws=LAWS, n=200, seed=0, scenario="ahv-fig6",
                horizon=150.0, store_dir=None, workers=None, executor=None,
                resume=False, progress=False, dt=0.01, backend="auto"):
    """Monte Carlo over ΔC (±40 %,
    :func:`~iictrl.studies.campaign.draw_uncertainty`) for every law: one
    campaign per law on the same draws and noise.

    Parameters
    ----------
    laws : sequence of str
        From :data:`LAWS`.
    n, seed : int
        Cases per law and campaign seed: every law sees the same ΔC draws
        and the same Fig. 6 noise realizations.
    scenario : {'ahv-fig6', 'ahv-fig5'}
        With the Fig. 6 process noise (default) or without.
    horizon : float
        [s], > 60 (default 150).
    store_dir : str, optional
        Folder of the stores ``<law>.sqlite`` (kept, resumable with
        `resume`); default a temporary folder, removed afterwards.
    workers, executor, resume, progress, dt, backend
        As in :func:`~iictrl.studies.campaign.run_campaign` (`dt`: the RK4 step
        [s], default the campaigns' 10 ms; `backend`: the batch path,
        'auto' (default), 'numpy' or 'numba').

    Returns
    -------
    dict
        ``laws``: law -> ``success_rate``, ``tracking_rate``, ``status``
        counts, ``reasons`` (count per first word of the failure reason
        and block), ``percentiles`` of the campaign metrics over ok cases,
        and ``wall_time`` [s].
    """
    import os
    import tempfile
    from .campaign import run_campaign
    for name in laws:
        if name not in LAWS:
            raise ValueError(f"law must be one of {LAWS}, got {name!r}")
    tmp = None
    if store_dir is None:
        tmp = tempfile.TemporaryDirectory()
        store_dir = tmp.name
    os.makedirs(store_dir, exist_ok=True)
    out = {"n": n, "seed": seed, "scenario": scenario, "horizon": horizon,
           "dt": dt, "laws": {}}
    try:
        for name in laws:
            path = os.path.join(store_dir, f"{name}.sqlite")
            # a law not reached before the interruption starts afresh
            res = run_campaign(path, scenario, n, seed, workers=workers,
                               executor=executor,
                               resume=resume and os.path.exists(path),
                               horizon=horizon, dt=dt, progress=progress,
                               law=name, backend=backend)
            reasons = {}
            for f in res["failed"]:
                key = _reason_key(f["reason"])
                reasons[key] = reasons.get(key, 0) + 1
            out["laws"][name] = {
                k: res[k] for k in ("success_rate", "tracking_rate",
                                    "status", "percentiles", "wall_time")}
            out["laws"][name]["reasons"] = reasons
    finally:
        if tmp is not None:
            tmp.cleanup()
    return out


def _reason_key(reason):
    """A short class of a failure reason: the error type and, for a
    guard, the block and signal it names."""
    import re
    head = reason.split(":", 1)[0]
    m = re.search(r"'([\w]+)'", reason)
    sig = re.search(r"'((?:est|thetahat|ghat)_\w+)'", reason)
    parts = [head]
    if m:
        parts.append(m.group(1))
    if sig:
        parts.append(sig.group(1))
    return " ".join(parts)


def format_comparison(out):
    """Text tables of a comparison (what ``iictrl compare`` prints).

    Parameters
    ----------
    out : dict
        With any of the keys ``noise`` (:func:`compare_mds`),
        ``disturbance`` (:func:`compare_mds_disturbance`) and
        ``montecarlo`` (:func:`compare_ahv`).

    Returns
    -------
    list of str
    """
    lines = []
    if "noise" in out:
        n = out["noise"]
        lines.append(f"MDS, Fig. 3 noise, {n['seeds']} seeds, "
                     f"{n['horizon']:g} s (median / 90th percentile over "
                     f"seeds)")
        cols = ("rms_error", "max_error", "tv_u_c", "tv_estimates", "drift")
        lines.append(f"{'law':14s} " + " ".join(f"{c:>19s}" for c in cols)
                     + f" {'final_spread':>12s} lost")
        for name, m in n["laws"].items():
            cells = [f"{m[c]['median']:9.4g}/{m[c]['p90']:<9.4g}" if c in m
                     else f"{'-':>19s}" for c in cols]
            lines.append(f"{name:14s} " + " ".join(cells)
                         + f" {m['final_spread']:12.4g} {len(m['lost'])}")
    if "disturbance" in out:
        d = out["disturbance"]
        lines.append("")
        lines.append(f"MDS, bounded disturbance Δ = {d['offset']:g} + "
                     f"{d['amplitude']:g} sin({d['omega']:g} t) N, "
                     f"{d['horizon']:g} s (second half: drift, worst |slope|"
                     f", RMS error)")
        lines.append(f"{'law':14s} {'status':>8s} {'drift':>8s} "
                     f"{'|slope| 1/s':>11s} {'min ghat':>9s} "
                     f"{'rms [m]':>9s}  final estimates")
        for name, m in d["laws"].items():
            if m["status"] != "ok":
                lines.append(f"{name:14s} {m['status']}: {m['reason']}")
                continue
            fin = ", ".join(f"{p[4:]}={v['final']:.3g}" for p, v in
                            m["estimates_summary"].items())
            lines.append(f"{name:14s} {'ok':>8s} {m['drift']:8.3g} "
                         f"{m['max_slope']:11.2e} {m['min_ghat']:9.3g} "
                         f"{m['rms_error']:9.2e}  {fin}")
    if "montecarlo" in out:
        mc = out["montecarlo"]
        lines.append("")
        lines.append(f"AHV, {mc['scenario']}, {mc['n']} ΔC draws per law "
                     f"(±40 %, seed {mc['seed']}), {mc['horizon']:g} s; "
                     f"percentiles over ok cases (p50 / p95)")
        lines.append(f"{'law':14s} {'ok':>6s} {'tracks':>6s} "
                     + " ".join(f"{c:>21s}" for c in AHV_COLUMNS)
                     + "  failures")
        for name, m in mc["laws"].items():
            pc = m["percentiles"]
            cells = [f"{pc[c]['p50']:10.3g}/{pc[c]['p95']:<10.3g}" if c in pc
                     else f"{'-':>21s}" for c in AHV_COLUMNS]
            fails = "; ".join(f"{k} x{v}" for k, v in
                              sorted(m["reasons"].items(),
                                     key=lambda kv: -kv[1]))
            lines.append(f"{name:14s} {m['success_rate']:6.3f} "
                         f"{m['tracking_rate']:6.3f} " + " ".join(cells)
                         + f"  {fails}")
    return lines


def theorem1_mds(settings=MDSSettings(), amplitude=1.0, offset=0.5,
                 omega=2.0, horizon=60.0, dt_out=0.01, bound="paper"):
    """Theorem 1 along a simulated MDS run with a bounded disturbance.

    Δ(t) = offset + amplitude·sin(ω t) [N], so |Δ_2| = |Δ|/m <= η_2 =
    (|offset| + amplitude)/m and η_1 = 0. Along the run (σ law, the study's
    gains), the proof's function

        W = ½ Σ_j x̄_j² + ½ Σ_j k_j⁻¹ θ̃_jᵀ r_j⁻¹ θ̃_j,   θ̃ = θ − (θ̂ + β)

    (the paper writes x̃_j in W; its derivative uses x̄_j, as here) is
    compared with the ultimate bound of (29), W0 = M/α with
    M = ½ Σ k_j⁻¹ Σ_l σ_l (θ_l − θ0_l)² + ½ Σ (k_j⁻¹ + 1) η_j² and
    α = min(k_j − 1, min_l σ_l r_l) (σ/λ_max(r⁻¹) per entry), and the
    inequality Ẇ <= −αW + M is checked at every sample (Ẇ by central
    differences). The proof's error dynamics (26) leave out the term
    rΦ̇x̄ of dβ/dt, and the filters' limits, so (29) can fail for a while.

    ``bound='weighted'`` uses the re-derived constants instead, which
    hold for every k_j > 0 (the paper's k_j > 1 comes from the unweighted
    Young bounds of (27); see :class:`~iictrl.adaptive.StepGains`):
    α = min(k_j/2, min_l σ_l r_l) and M = ½ Σ k_j⁻¹ Σ_l σ_l (θ_l − θ0_l)²
    + 2 Σ k_j⁻¹ η_j².

    Returns
    -------
    dict
        ``W0``, ``M``, ``alpha``, ``W_initial``, ``W_max``, ``W_final``,
        ``enters_at`` [s] (first time W <= W0; 0 if it starts below),
        ``stays_below`` (W <= W0 from then on), ``violation_fraction`` of
        samples where Ẇ > −αW + M, ``violation_max`` (largest excess) and
        ``violation_last_time`` [s].
    """
    from ..simulation import simulate
    s = settings
    loop = mds_closed_loop("sigma", s)
    T = time_grid(horizon, dt_out, run_signals(loop))
    D = offset + amplitude * np.sin(omega * T)
    r = simulate(loop, T, {"r": s.reference, "Delta": D}, rtol=s.rtol,
                 atol=s.atol)
    y = {n: r.outputs[n] for n in r.output_labels}
    truth = s.true_parameters()
    theta = np.array([truth[p] for p in ESTIMATES])
    est = np.array([y[p] for p in ESTIMATES])
    rr, sg, tc = (np.array(s.r), np.array(s.sigma), np.array(s.theta_c))
    tilde = theta[:, None] - est
    W = 0.5 * (y["xbar_x1"] ** 2 + y["xbar_x2"] ** 2) \
        + 0.5 / s.k2 * np.sum(tilde ** 2 / rr[:, None], axis=0)
    eta2 = (abs(offset) + amplitude) / s.m
    leak = 0.5 / s.k2 * float(np.sum(sg * (theta - tc) ** 2))
    if bound == "paper":
        M = leak + 0.5 * (1.0 / s.k2 + 1.0) * eta2 ** 2
        alpha = float(min(s.k1 - 1.0, s.k2 - 1.0, np.min(sg * rr)))
    elif bound == "weighted":
        M = leak + 2.0 / s.k2 * eta2 ** 2
        alpha = float(min(s.k1 / 2.0, s.k2 / 2.0, np.min(sg * rr)))
    else:
        raise ValueError(f"bound must be 'paper' or 'weighted', got "
                         f"{bound!r}")
    if not alpha > 0:
        raise ValueError(f"bound={bound!r}: α = {alpha:g} <= 0 for k = "
                         f"({s.k1:g}, {s.k2:g}) [1/s] and σr >= "
                         f"{np.min(sg * rr):g}; no ultimate bound")
    W0 = M / alpha
    below = W <= W0
    enters = int(np.argmax(below)) if below.any() else None
    excess = np.gradient(W, T) - (-alpha * W + M)
    viol = excess > 0
    return {"W0": W0, "M": M, "alpha": alpha, "W_initial": float(W[0]),
            "W_max": float(W.max()), "W_final": float(W[-1]),
            "enters_at": None if enters is None else float(T[enters]),
            "stays_below": bool(enters is not None
                                and below[enters:].all()),
            "violation_fraction": float(viol.mean()),
            "violation_max": float(excess.max()),
            "violation_last_time": float(T[viol][-1]) if viol.any()
            else None}
