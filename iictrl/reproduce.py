"""Reproduce the paper's figures into a folder (PNG, CSV, JSON)."""

import json
import os
import sys
import time

import numpy as np

from .studies import mds as mds_study

__all__ = ["reproduce_mds", "FIGURES", "write_csv"]

#: Figures ``iictrl reproduce`` knows.
FIGURES = ("fig2", "fig3")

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
    np.savetxt(path, arr, delimiter=",", header=",".join(cols), comments="",
               fmt="%.10g")


def _log(msg):
    print(msg, file=sys.stderr, flush=True)


def reproduce_mds(fig, out, seed=0, settings=None, horizon=None):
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

    Returns
    -------
    dict
        The metrics written to the JSON file.
    """
    settings = settings or mds_study.MDSSettings()
    os.makedirs(out, exist_ok=True)
    responses, report = {}, {"figure": fig, "seed": seed,
                             "case": {"fig2": "Delta = 0",
                                      "fig3": "Gaussian Delta"}[fig],
                             "settings": settings.to_dict(), "laws": {}}
    every = max(1, int(round(CSV_DT / settings.noise_dt)))
    for law in mds_study.LAWS:
        t0 = time.perf_counter()
        resp = mds_study.run_mds(fig, law, seed=seed, settings=settings,
                                 horizon=horizon)
        elapsed = time.perf_counter() - t0
        responses[law] = resp
        metrics = mds_study.mds_metrics(resp, settings)
        metrics["wall_time_s"] = elapsed
        report["laws"][law] = metrics
        write_csv(os.path.join(out, f"{fig}_{law}.csv"), resp, every=every,
                  extra_states=[("xi_x1", "ctrl_xi_x1"),
                                ("xi_x2", "ctrl_xi_x2")])
        _log(f"{fig} {law}: rms(x1-x_d, t>=5s) = {metrics['rms_error']:.4g}"
             f" m, max = {metrics['max_error']:.4g} m, TV(u_c) = "
             f"{metrics['tv_u_c']:.4g} N  [{elapsed:.1f} s]")
    from .plotting import plot_mds_figure
    import matplotlib.pyplot as plt
    what = ("parametric uncertainty" if fig == "fig2" else
            f"parametric uncertainty and Gaussian Δ (variance "
            f"{settings.noise_variance:g} N², held {settings.noise_dt:g} s,"
            f" seed {seed})")
    fg = plot_mds_figure(responses, settings,
                         title=f"MDS, {fig}: {what}")
    fg.savefig(os.path.join(out, f"{fig}.png"), dpi=110)
    plt.close(fg)
    with open(os.path.join(out, f"{fig}_metrics.json"), "w") as fh:
        json.dump(report, fh, indent=2)
    return report
