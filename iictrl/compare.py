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

__all__ = ["LAWS", "mds_law_loop", "compare_mds"]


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
