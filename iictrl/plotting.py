"""Figures of the paper's studies (matplotlib, no display needed)."""

import numpy as np

__all__ = ["plot_mds_figure"]

_LAW_STYLE = {"sigma": dict(color="C0", label="I&I with σ-modification"),
              "pure": dict(color="C1", label="pure I&I", linestyle="--")}


def plot_mds_figure(responses, settings, title=""):
    """Four panels of Fig. 2/3: states, actuator, θ_1 and θ_2 estimates.

    Parameters
    ----------
    responses : dict
        ``{law: TimeResponseData}`` for 'sigma' and/or 'pure'.
    settings : MDSSettings
        Gives the limits and the true parameters drawn for reference.
    title : str, optional
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(12, 8), sharex=True)
    (ax_x, ax_u), (ax_t1, ax_t2) = axes
    truth = settings.true_parameters()
    first = True
    for law, resp in responses.items():
        st = _LAW_STYLE[law]
        t = resp.time
        y = resp.outputs
        lab = st["label"]
        kw = {k: val for k, val in st.items() if k != "label"}
        ax_x.plot(t, y["x1"], label=f"x1 ({lab})", **kw)
        ax_x.plot(t, y["x2"], alpha=0.6, label=f"x2 ({lab})",
                  **{**kw, "color": "C2" if law == "sigma" else "C3"})
        ax_u.plot(t, y["u_c"], label=lab, **kw)
        for j, (p, sym) in enumerate([("est_kp_m", "k_p/m"),
                                      ("est_kv_m", "k_v/m"),
                                      ("est_d_m", "d/m")]):
            ax_t1.plot(t, y[p], label=f"{sym} ({law})",
                       **{**kw, "color": f"C{j + 4}"})
        ax_t2.plot(t, y["est_inv_m"], label=lab, **kw)
        if first:
            ax_x.plot(t, y["x_d"], "k:", label="x_d (reference)")
            first = False
    for ax, lim, what in ((ax_x, settings.x2_limit, "|x_2c| limit"),
                          (ax_u, settings.u_limit, "|u_c| limit")):
        ax.axhline(lim, color="gray", lw=0.8, ls="-.", label=what)
        ax.axhline(-lim, color="gray", lw=0.8, ls="-.")
    for p, sym in (("est_kp_m", "k_p/m"), ("est_kv_m", "k_v/m"),
                   ("est_d_m", "d/m")):
        ax_t1.axhline(truth[p], color="k", lw=0.6, ls=":")
    ax_t2.axhline(truth["est_inv_m"], color="k", lw=0.6, ls=":",
                  label="true 1/m")
    ax_x.set(title="(a) states and reference", ylabel="x1 [m], x2 [m/s]")
    ax_u.set(title="(b) actuator", ylabel="u_c [N]")
    ax_t1.set(title="(c) estimates of θ_1 (dotted: true)",
              ylabel="θ̂_1 + β_1", xlabel="time [s]")
    ax_t2.set(title="(d) estimate of θ_2 = 1/m", ylabel="θ̂_2 + β_2 [1/kg]",
              xlabel="time [s]")
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig
