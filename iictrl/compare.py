"""Comparison of adaptive laws on the mass-damper-spring study (issue 7).

Every law is the same controller (:func:`~iictrl.studies.mds.
mds_closed_loop`) with another option of the one adaptive law
(:class:`~iictrl.adaptive.StepGains` ``modification``/``estimator``); σ,
r, θ0 and θ̂(0) are the study's (paper-notes). The laws, in :data:`LAWS`:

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

import numpy as np

from .adaptive import DeadZone, EModification, Projection, SwitchingSigma
from .compiled import simulate_batch
from .studies.mds import ESTIMATES, MDSSettings, mds_closed_loop, mds_noise

__all__ = ["LAWS", "mds_law_loop", "compare_mds", "theorem1_mds"]


def _laws():
    box = Projection([-2.0, -2.0, -2.0, 0.05], [2.0, 2.0, 2.0, 3.0], 0.1)
    return {
        "ii-sigma": ("sigma", None, "ii", 1.0),
        "ii-pure": ("pure", None, "ii", 1.0),
        "ii-switching": ("sigma", SwitchingSigma(2.0), "ii", 1.0),
        "ii-emod": ("sigma", EModification(), "ii", 1.0 / 0.05),
        "ii-deadzone": ("sigma", DeadZone(0.005), "ii", 1.0),
        "ii-projection": ("sigma", box, "ii", 1.0),
        "lyap-sigma": ("sigma", None, "lyapunov", 1.0),
        "lyap-pure": ("pure", None, "lyapunov", 1.0),
    }


#: Names of the compared laws (module docstring).
LAWS = tuple(_laws())


def mds_law_loop(name, settings=MDSSettings()):
    """The MDS closed loop with law `name` of :data:`LAWS`."""
    import dataclasses
    if name not in LAWS:
        raise ValueError(f"law must be one of {LAWS}, got {name!r}")
    base, mod, est, sigma_scale = _laws()[name]
    s = dataclasses.replace(settings, sigma=tuple(
        x * sigma_scale for x in settings.sigma))
    return mds_closed_loop(base, s, modification=mod, estimator=est)


def _tv(y):
    return float(np.sum(np.abs(np.diff(y))))


def compare_mds(laws=LAWS, seeds=20, horizon=30.0, settings=MDSSettings(),
                noise_scale=1.0, dt=1e-3, t_settle=5.0):
    """Fig. 3 noise runs of every law over the same seeds.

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
    if not (isinstance(seeds, int) and seeds >= 2):
        raise ValueError(f"seeds must be an integer >= 2, got {seeds!r}")
    if not horizon > 2 * t_settle:
        raise ValueError(f"horizon must be > {2 * t_settle:g} s, got "
                         f"{horizon!r}")
    T, _ = mds_noise(0, settings, horizon=horizon)
    noise = np.array([mds_noise(k, settings, horizon=horizon)[1]
                      for k in range(seeds)]) * noise_scale
    out = {"seeds": seeds, "horizon": horizon, "noise_scale": noise_scale,
           "laws": {}}
    for name in laws:
        loop = mds_law_loop(name, settings)
        rec = ["x1", "x_d", "u_c"] + list(ESTIMATES)
        res = simulate_batch(loop, T, {"r": settings.reference,
                                       "Delta": noise}, dt=dt,
                             record_states=False, outputs=rec)
        ok = [k for k in range(seeds) if res.status[k] == "ok"]
        after = T >= t_settle
        half = T >= T[-1] / 2
        per = {m: [] for m in ("rms_error", "max_error", "tv_u_c",
                               "tv_estimates", "drift")}
        finals = []
        for k in ok:
            y = dict(zip(rec, res.outputs[k]))
            e = (y["x1"] - y["x_d"])[after]
            per["rms_error"].append(float(np.sqrt(np.mean(e ** 2))))
            per["max_error"].append(float(np.max(np.abs(e))))
            per["tv_u_c"].append(_tv(y["u_c"]))
            per["tv_estimates"].append(sum(_tv(y[p]) for p in ESTIMATES))
            mid = int(np.argmax(half))
            per["drift"].append(max(float(np.max(np.abs(
                y[p][half] - y[p][mid]))) for p in ESTIMATES))
            finals.append([y[p][-1] for p in ESTIMATES])
        summary = {m: {"median": float(np.median(v)),
                       "p90": float(np.percentile(v, 90))}
                   for m, v in per.items() if v}
        summary["final_spread"] = float(np.max(np.std(finals, axis=0))) \
            if len(finals) > 1 else float("nan")
        summary["lost"] = [k for k in range(seeds) if k not in ok]
        out["laws"][name] = summary
    return out


def theorem1_mds(settings=MDSSettings(), amplitude=1.0, offset=0.5,
                 omega=2.0, horizon=60.0, dt_out=0.01):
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

    Returns
    -------
    dict
        ``W0``, ``M``, ``alpha``, ``W_initial``, ``W_max``, ``W_final``,
        ``enters_at`` [s] (first time W <= W0; 0 if it starts below),
        ``stays_below`` (W <= W0 from then on), ``violation_fraction`` of
        samples where Ẇ > −αW + M, ``violation_max`` (largest excess) and
        ``violation_last_time`` [s].
    """
    from .simulation import simulate
    s = settings
    loop = mds_closed_loop("sigma", s)
    T = np.arange(int(round(horizon / dt_out)) + 1) * dt_out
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
    M = 0.5 / s.k2 * float(np.sum(sg * (theta - tc) ** 2)) \
        + 0.5 * (1.0 / s.k2 + 1.0) * eta2 ** 2
    alpha = float(min(s.k1 - 1.0, s.k2 - 1.0, np.min(sg * rr)))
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
