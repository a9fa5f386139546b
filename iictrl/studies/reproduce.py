"""Reproduce the paper's figures into a folder (PNG, CSV, JSON)."""

import json
import logging
import os
import time

import numpy as np

from .._files import make_folder, output_folder, replacing, save_figure
from ..margins import jsonable
from . import mds as mds_study

__all__ = ["reproduce_mds", "reproduce_ahv", "FIGURES", "write_csv"]

#: Figures ``iictrl reproduce`` knows.
FIGURES = ("fig2", "fig3", "fig5", "fig6")

#: Output grid of the CSV files [s] (the simulation grid is 1 ms).
CSV_DT = 0.01


def write_csv(path, resp, every=1, extra_states=()):
    """Write a response as CSV: ``time``, every output, chosen states.

    Parameters
    ----------
    path : str
        File to write.
    resp : TimeResponseData
        Named response.
    every : int, optional
        Keep every `every`-th sample.
    extra_states : sequence of (column, state label), optional
        States to add as columns.
    """
    cols = ["time"] + list(resp.output_labels)
    data = [resp.time] + [resp.outputs[n] for n in resp.output_labels]
    for col, label in extra_states:
        cols.append(col)
        data.append(resp.states[label])
    for name in resp.input_labels:
        if name not in cols:
            cols.append(name)
            data.append(resp.inputs[name])
    arr = np.column_stack(data)[::every]
    with replacing(path) as fh:
        np.savetxt(fh, arr, delimiter=",", header=",".join(cols),
                   comments="", fmt="%.10g")


def _backend_name(backend):
    """The backend 'auto' resolves to (for the reports)."""
    if backend == "auto":
        from ..backends.fused import numba_available
        return "numba" if numba_available() else "numpy"
    return backend or "interconnect"


def _log(msg):
    # the progress of a study, on the "iictrl" logger (the command line
    # shows it on stderr unless --quiet)
    logging.getLogger("iictrl").info(msg)


def reproduce_mds(fig, out, seed=0, settings=None, horizon=None,
                  backend="auto"):
    """Run one MDS figure for both laws and write its files.

    Writes ``<fig>.png``, ``<fig>_sigma.csv``, ``<fig>_pure.csv`` (every
    10 ms) and ``<fig>_metrics.json`` into `out`.

    Parameters
    ----------
    fig : {'fig2', 'fig3'}
    out : str
        Output folder (created if needed).
    seed : int, optional
        Noise seed (fig3).
    settings : MDSSettings, optional
    horizon : float, optional
        Shorter horizon [s] (not the paper's; for quick looks).
    backend : str, optional
        Simulation backend (:func:`iictrl.backends.compiled.for_backend`);
        default 'auto': numba when installed (``iictrl[fast]``), else numpy.
        The backend used is recorded in the JSON file.

    Returns
    -------
    dict
        The metrics written to the JSON file.
    """
    settings = settings or mds_study.MDSSettings()
    output_folder(out)
    responses, report = {}, {"figure": fig, "seed": seed,
                             "case": {"fig2": "Delta = 0",
                                      "fig3": "Gaussian Delta"}[fig],
                             "settings": settings.to_dict(),
                             "backend": _backend_name(backend), "laws": {}}
    every = max(1, int(round(CSV_DT / settings.noise_dt)))
    for law in mds_study.LAWS:
        t0 = time.perf_counter()
        resp = mds_study.run_mds(fig, law, seed=seed, settings=settings,
                                 horizon=horizon, backend=backend)
        elapsed = time.perf_counter() - t0
        responses[law] = resp
        metrics = mds_study.mds_metrics(resp, settings)
        metrics["wall_time_s"] = elapsed
        report["laws"][law] = metrics
        make_folder(out)           # once the first run has passed
        write_csv(os.path.join(out, f"{fig}_{law}.csv"), resp, every=every,
                  extra_states=[("xi_x1", "ctrl_xi_x1"),
                                ("xi_x2", "ctrl_xi_x2")])
        tr = metrics["transient"]
        _log(f"{fig} {law}: rms(x1-x_d, t>={metrics['t_settle']:g}s) = "
             f"{metrics['rms_error']:.4g}"
             f" m, max = {metrics['max_error']:.4g} m, TV(u_c) = "
             f"{metrics['tv_u_c']:.4g} N; transient: overshoot "
             f"{tr['overshoot_percent']:.3g} %, 2 % settling "
             f"{tr['settling_time']:.3g} s, peak |x1-x_d| "
             f"{tr['peak_error']:.3g} m at {tr['peak_error_time']:.3g} s  "
             f"[{elapsed:.1f} s]")
    from ..plotting import plot_mds_figure
    import matplotlib.pyplot as plt
    what = ("parametric uncertainty" if fig == "fig2" else
            f"parametric uncertainty and Gaussian Δ (variance "
            f"{settings.noise_variance:g} N², held {settings.noise_dt:g} s,"
            f" seed {seed})")
    fg = plot_mds_figure(responses, settings,
                         title=f"MDS, {fig}: {what}")
    save_figure(fg, os.path.join(out, f"{fig}.png"), dpi=110)
    plt.close(fg)
    with replacing(os.path.join(out, f"{fig}_metrics.json")) as fh:
        json.dump(report, fh, indent=2)
    return report


def reproduce_ahv(fig, out, seed=0, settings=None, horizon=None,
                  hold_check=True, backend="auto", design=None):
    """Run one AHV figure (fig5, fig6) for both laws and write its files.

    Writes ``<stem>.png``, ``<stem>_sigma.csv``, ``<stem>_pure.csv``
    (every 50 ms, or every noise sample in fig6 thinned to 50 ms) and
    ``<stem>_metrics.json`` (metrics per law; for fig5 also the estimate
    drift over a 600 s hold at the final condition), with `stem` the
    figure (``fig5``) for the default design or settings of your own and
    ``<fig>_<design>`` (``fig5_paper``) for another named design. The
    JSON's ``design`` and the figure's title name the design.

    Parameters
    ----------
    fig : {'fig5', 'fig6'}
    out : str
    seed : int, optional
        Noise seed (fig6).
    settings : AHVSettings, optional
        The design's settings (default: those of `design`); with
        `settings` given, `design` only names them (default 'custom').
    design : str, optional
        A name of :data:`iictrl.studies.ahv.DESIGNS` ('default' unless
        `settings` is given).
    horizon : float, optional
        Shorter horizon [s] (not the study's; for quick looks).
    hold_check : bool, optional
        Run the 600 s hold of the fig5 acceptance (default True).
    backend : str, optional
        As in :func:`reproduce_mds`.

    Returns
    -------
    dict
        The metrics written.
    """
    import dataclasses
    import warnings
    from ..adaptive import TheoremAssumptionWarning
    from . import ahv as study
    if settings is None:
        design = "default" if design is None else design
        settings = study.design_settings(design)
    elif design is None:
        design = "custom"
    # settings of the caller's own keep the plain names, as before
    stem = fig if design in ("default", "custom") else f"{fig}_{design}"
    output_folder(out)
    report = {"figure": fig, "design": design, "seed": seed,
              "case": {"fig5": "paper hard case, no noise",
                       "fig6": "paper hard case + process noise"}[fig],
              "settings": jsonable(dataclasses.asdict(settings)),
              "flexible_data": "illustrative",
              "backend": _backend_name(backend), "laws": {}}
    responses = {}
    with warnings.catch_warnings():
        # k_gamma < 1 violates Theorem 1; the study and its docs page say so,
        # the warning is not repeated for every run here
        warnings.simplefilter("ignore", TheoremAssumptionWarning)
        for law in study.LAWS:
            t0 = time.perf_counter()
            resp = study.run_ahv(fig, law, seed=seed, settings=settings,
                                 horizon=horizon, backend=backend)
            elapsed = time.perf_counter() - t0
            responses[law] = resp
            m = study.ahv_metrics(resp, settings)
            m["wall_time_s"] = elapsed
            if fig == "fig5" and hold_check and horizon is None:
                t0 = time.perf_counter()
                m["hold_check"] = study.ahv_hold_check(law, settings,
                                                       backend=backend)
                m["hold_check"]["wall_time_s"] = time.perf_counter() - t0
            report["laws"][law] = m
            make_folder(out)
            every = max(1, int(round(0.05 / (resp.time[1] - resp.time[0]))))
            write_csv(os.path.join(out, f"{stem}_{law}.csv"), resp,
                      every=every)
            _log(f"{stem} {law}: RMS |V - V_ref| = "
                 f"{m['V_error']['rms']:.4g} ft/s, RMS |h - h_ref| = "
                 f"{m['h_error']['rms']:.4g} ft, last "
                 f"{min(m['last_s'], float(resp.time[-1])):g} s max "
                 f"{m['V_error']['max_last']:.3g} ft/s / "
                 f"{m['h_error']['max_last']:.3g} ft; overshoot V "
                 f"{m['transient']['V']['overshoot_percent']:.3g} %, h "
                 f"{m['transient']['h']['overshoot_percent']:.3g} %, 2 % "
                 f"settling V {m['transient']['V']['settling_time']:.3g} s, "
                 f"h {m['transient']['h']['settling_time']:.3g} s  "
                 f"[{elapsed:.1f} s]")
    from ..plotting import plot_ahv_figure
    import matplotlib.pyplot as plt
    what = ("ΔC_L = ΔC_T = −40 %, ΔC_D = ΔC_M = +40 %" if fig == "fig5" else
            f"same ΔC + process noise on V̇, ḣ (variance "
            f"{settings.noise_variance:g}, held {settings.noise_dt:g} s, "
            f"seed {seed})")
    fg = plot_ahv_figure(responses, settings,
                         title=f"AHV, {fig}, {design} design: {what}; "
                               f"flexible data ILLUSTRATIVE")
    save_figure(fg, os.path.join(out, f"{stem}.png"), dpi=100)
    plt.close(fg)
    with replacing(os.path.join(out, f"{stem}_metrics.json")) as fh:
        json.dump(report, fh, indent=2)
    return report
