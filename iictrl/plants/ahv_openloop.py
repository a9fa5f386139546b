"""Open-loop analysis of the AHV at trim: linearization, poles, zeros, modes.

The model is linearized with `control.linearize` (finite differences,
step `eps`) and keeps its signal names. The altitude mode of the rigid
model is a zero eigenvalue (ḣ = V sin γ integrates; the exact Jacobian is
singular to rounding); finite differences place it at ±1e-9..1e-7 1/s, so
eigenvalues with |λ| below `marginal_tol` are reported as marginal, neither
stable nor unstable.
"""

import numpy as np
import control as ct

__all__ = ["linearize_trim", "open_loop_analysis", "classify_modes",
           "MODE_SCALES"]

#: Typical perturbation sizes used to weigh eigenvector entries by state
#: (V [ft/s], h [ft], angles [rad], Q [rad/s], η [-], η̇ [1/s]).
MODE_SCALES = {"V": 10.0, "h": 100.0, "gamma": 0.01, "alpha": 0.01,
               "Q": 0.01, "eta1": 0.1, "eta2": 0.02, "eta3": 0.01,
               "eta1_dot": 2.0, "eta2_dot": 1.0, "eta3_dot": 1.0}


def linearize_trim(sys, trim_result, eps=1e-6):
    """Linearize an AHV model at a trim point, keeping signal names.

    Parameters
    ----------
    sys : NonlinearIOSystem
        The trimmed model.
    trim_result : TrimResult
        From :func:`~iictrl.plants.ahv_trim.trim`.
    eps : float, optional
        Finite-difference step of `control.linearize`.

    Returns
    -------
    StateSpace
        Named: states, inputs and outputs as in `sys`.
    """
    return ct.linearize(sys, trim_result.op.states, trim_result.op.inputs,
                        params=trim_result.params, eps=eps, copy_names=True,
                        name=f"{sys.name}_lin")


def classify_modes(lin, marginal_tol=1e-6):
    """Name the modes of a linearized AHV model.

    Each eigenvalue's eigenvector, scaled by :data:`MODE_SCALES`, decides:
    dominated by η_i (with η̇_i) → flexible mode i; otherwise |λ| below
    `marginal_tol` → altitude (the integrating mode of ḣ = V sin γ); a
    complex pair → phugoid (the slow V–h–γ exchange); a real eigenvalue
    dominated by α and Q → short period; any other real one → the state
    group that dominates it.

    Parameters
    ----------
    lin : StateSpace
        Named linearization.
    marginal_tol : float, optional
        |λ| below this [1/s] counts as marginal (a zero eigenvalue).

    Returns
    -------
    list of dict
        Per eigenvalue: ``eigenvalue`` (complex), ``mode`` name,
        ``stability`` ('stable', 'unstable', 'marginal'), ``frequency``
        |λ| [rad/s], ``damping`` −Re λ/|λ|, ``participation``
        ``{state: weight}`` (scaled, max 1). Damping is None for a
        marginal (zero) eigenvalue.
    """
    A = np.asarray(lin.A)
    w, v = np.linalg.eig(A)
    labels = list(lin.state_labels)
    scale = np.array([MODE_SCALES.get(n, 1.0) for n in labels])
    out = []
    for k in np.argsort(w.real):
        lam = w[k]
        mag = np.abs(v[:, k]) / scale
        mag = mag / mag.max()
        part = dict(zip(labels, mag))
        flex = {n: part[n] + part.get(n + "_dot", 0) for n in labels
                if n.startswith("eta") and not n.endswith("_dot")}
        rigid = {g: sum(part.get(n, 0) for n in names) for g, names in
                 (("short period", ("alpha", "Q")),
                  ("phugoid", ("V", "gamma")), ("altitude", ("h",)))}
        if flex and max(flex.values()) > max(rigid.values()):
            mode = "flexible mode " + max(flex, key=flex.get)[3:]
        elif abs(lam) < marginal_tol:
            mode = "altitude"
        elif abs(lam.imag) > 0:
            mode = "phugoid"
        else:
            mode = max(rigid, key=rigid.get)
        if abs(lam) < marginal_tol:
            stab = "marginal"
        else:
            stab = "unstable" if lam.real > 0 else "stable"
        out.append({"eigenvalue": complex(lam), "mode": mode,
                    "stability": stab, "frequency": float(abs(lam)),
                    "damping": None if stab == "marginal"
                    else float(-lam.real / abs(lam)),
                    "participation": {n: float(val) for n, val in
                                      part.items()}})
    return out


def open_loop_analysis(lin, marginal_tol=1e-6):
    """Poles, modes and the zeros of h/δe and γ/δe (and V/φ).

    Parameters
    ----------
    lin : StateSpace
        Named linearization (outputs include ``h``, ``gamma``, ``V``;
        inputs ``delta_e``, ``phi``).
    marginal_tol : float, optional
        See :func:`classify_modes`.

    Returns
    -------
    dict
        ``poles`` (list of complex), ``modes`` (from
        :func:`classify_modes`), ``zeros`` ``{'h/delta_e', 'gamma/delta_e',
        'V/phi': list of complex}``, ``unstable_real_poles`` (list of
        float), ``rhp_zeros_h_delta_e`` (zeros of h/δe with Re > 0).
    """
    out_idx = {n: j for j, n in enumerate(lin.output_labels)}
    in_idx = {n: j for j, n in enumerate(lin.input_labels)}
    zeros = {}
    for out_name, in_name in (("h", "delta_e"), ("gamma", "delta_e"),
                              ("V", "phi")):
        sub = lin[out_idx[out_name], in_idx[in_name]]
        z = np.asarray(ct.zeros(sub), dtype=complex)
        # γ/δe has an exact zero at the origin (h integrates γ); keep it
        zeros[f"{out_name}/{in_name}"] = sorted(
            (complex(x) for x in z), key=lambda c: (c.real, c.imag))
    modes = classify_modes(lin, marginal_tol)
    return {
        "poles": [m["eigenvalue"] for m in modes],
        "modes": modes,
        "zeros": zeros,
        "unstable_real_poles": [m["eigenvalue"].real for m in modes
                                if m["stability"] == "unstable"
                                and abs(m["eigenvalue"].imag) == 0],
        "rhp_zeros_h_delta_e": [z for z in zeros["h/delta_e"]
                                if z.real > marginal_tol],
    }
