"""Fault scenarios of the AHV flight-control loop (issue 8).

Each fault is a named modification of the Fig. 5 loop
(:func:`~iictrl.studies.laws.ahv_law_loop`: hard-case ΔC, flexible truth model
with ILLUSTRATIVE flexible data, the +100 ft/s, +1000 ft manoeuvre), built by
:func:`fault_loop` for any law of :data:`iictrl.studies.laws.LAWS`, run by
:func:`run_fault` and tabulated by :func:`fault_table`; the campaigns accept
them as scenarios ``ahv-<fault>`` (:data:`iictrl.studies.campaign.SCENARIOS`).

====================== ===================================================
``elevator-loss``      C_M^δe and C_L^δe × 0.5 from t = 50 s (plant
                       coefficients; the controller is not told)
``actuator-rate-half`` both actuator rate limits halved: |φ̇| <= 0.5 /s,
                       |δ̇e| <= 30 deg/s
``input-delay``        a 5 ms delay at the elevator input (Padé, order 3);
                       the delay-margin study finds the loss between 8.75
                       and 10 ms
``sensor-noise``       Gaussian noise on every measured signal the
                       controllers read, held 0.01 s; 1σ levels (the
                       project's choice, REPRESENTATIVE, not from a data
                       sheet): V 0.5 ft/s, h 2 ft, γ, α 1e-4 rad, Q, γ̇
                       1e-4 rad/s, q̄ 1 lbf/ft², φ 1e-3, δe 1e-4 rad
``thrust-loss``        every thrust coefficient × 0.7 from t = 50 s
``elevator-stuck``     the elevator actuator holds its position for
                       50 <= t < 53 s (its rate state decays at the
                       actuator's own rate-loop bandwidth)
====================== ===================================================

The metrics are those of :func:`~iictrl.studies.ahv.ahv_metrics`, on the
true plant outputs (not the noisy measurements).
"""

import numpy as np
import control as ct

from .._limits import grid_size, run_signals, time_grid

__all__ = ["FAULTS", "SENSOR_NOISE", "fault_loop", "fault_inputs",
           "run_fault", "fault_table"]

#: Fault name -> one-line description.
FAULTS = {
    "elevator-loss": "C_M^δe and C_L^δe × 0.5 from t = 50 s",
    "actuator-rate-half": "actuator rate limits halved (φ 0.5 /s, δe 30 "
                          "deg/s)",
    "input-delay": "5 ms delay at the elevator input (Padé 3)",
    "sensor-noise": "noise on every measured signal (REPRESENTATIVE "
                    "levels), held 0.01 s",
    "thrust-loss": "every thrust coefficient × 0.7 from t = 50 s",
    "elevator-stuck": "elevator actuator stuck for 50 <= t < 53 s",
}

#: 1σ sensor noise per measured signal [its unit] (REPRESENTATIVE).
SENSOR_NOISE = {"V": 0.5, "h": 2.0, "gamma": 1e-4, "alpha": 1e-4,
                "Q": 1e-4, "gamma_dot": 1e-4, "qbar": 1.0, "phi": 1e-3,
                "delta_e": 1e-4}

_ONSET = 50.0
_STUCK = (50.0, 53.0)
_DELAY = 5e-3
_NOISE_DT = 0.01


class _StuckActuator:
    """Actuator dynamics with one channel held for a time window."""

    def __init__(self, dynamics, channel, window):
        self.dynamics = dynamics
        self.channel = channel
        self.window = window

    def __call__(self, t, x, u, params):
        dx = self.dynamics(t, x, u, params)
        if self.window[0] <= t < self.window[1]:
            c = self.channel
            pole = self.dynamics.pole[c]
            dx[2 * c] = 0.0                        # position held
            dx[2 * c + 1] = -pole * x[2 * c + 1]   # rate state decays
        return dx


def _rebuild(base, replace=None, extra=(), aliases=None, inputs=None,
             name=None):
    """The loop `base` with blocks replaced by name and `extra` blocks
    inserted before the plant (the last block)."""
    from ..wiring import rebuild
    blocks = [(replace or {}).get(b.name, b) for b in base.syslist]
    blocks[-1:-1] = list(extra)
    return rebuild(base, blocks, aliases=aliases, inputs=inputs or (),
                   name=name)


def _carry_state(base, sys, x0_base, extra=None):
    """Initial state of `sys` from that of `base` (same block.state names),
    plus `extra` values."""
    from ..wiring import initial_state
    vals = {}
    for blk, so in zip(base.syslist, base.state_offset):
        for k, st in enumerate(blk.state_labels):
            vals[f"{blk.name}.{st}"] = x0_base[so + k]
    vals.update(extra or {})
    return initial_state(sys, vals)


def fault_loop(fault, law="ii-sigma", settings=None):
    """The Fig. 5 loop with a fault (module table).

    Parameters
    ----------
    fault : str
        A name of :data:`FAULTS`.
    law : str, optional
        A name of :data:`iictrl.studies.laws.LAWS` (default the paper's σ law).
    settings : AHVSettings, optional

    Returns
    -------
    sys : OrderedInterconnectedSystem
        Inputs ``V_r``, ``h_r``, ``w_V``, ``w_h`` and, for
        ``sensor-noise``, ``n_<signal>`` per measured signal [its unit].
    x0 : ndarray
        The usual initial state (a delay at rest on the trim δe).
    """
    from .laws import ahv_law_loop
    from ..plants.ahv import ACTUATOR_LIMITS, CoefficientStep, ahv_actuators, \
        ahv_flexible
    from . import ahv as study
    if fault not in FAULTS:
        raise ValueError(f"fault must be one of {sorted(FAULTS)}, got "
                         f"{fault!r}")
    settings = settings or study.AHVSettings()
    base = ahv_law_loop(law, settings)
    x0_base, _ = study.ahv_initial_state(base, settings)
    blocks = {b.name: b for b in base.syslist}
    name = f"{base.name}_{fault}"
    if fault in ("elevator-loss", "thrust-loss"):
        from ..plants.ahv_params import COEFFICIENT_FAMILIES
        factors = ({"CM_de": 0.5, "CL_de": 0.5} if fault == "elevator-loss"
                   else {n: 0.7 for n in COEFFICIENT_FAMILIES["T"]})
        plant = blocks["ahv"]
        faulty = ahv_flexible(plant.params["ahv"], name="ahv",
                              fault=CoefficientStep(_ONSET, factors))
        sys = _rebuild(base, {"ahv": faulty}, name=name)
        return sys, _carry_state(base, sys, x0_base)
    if fault in ("actuator-rate-half", "elevator-stuck"):
        lim = {k: dict(v) for k, v in ACTUATOR_LIMITS.items()}
        if fault == "actuator-rate-half":
            for v in lim.values():
                v["rate"] = 0.5 * v["rate"]
        act = ahv_actuators(lim)
        if fault == "elevator-stuck":
            from ..backends.ordered import set_kernel
            act.updfcn = _StuckActuator(act.updfcn, 1, _STUCK)
            set_kernel(act, _no_kernel)
        sys = _rebuild(base, {"actuators": act}, name=name)
        return sys, _carry_state(base, sys, x0_base)
    if fault == "input-delay":
        num, den = ct.pade(_DELAY, 3)
        d = ct.ss(ct.tf(num, den))
        delay = ct.ss(d.A, d.B, d.C, d.D, inputs="delta_e_c",
                      outputs="delta_e_c_delayed",
                      states=[f"d{k}" for k in range(d.nstates)],
                      name="delay")
        sys = _rebuild(base, extra=[delay], name=name,
                       aliases={"actuators.delta_e_c": "delta_e_c_delayed"})
        from ..wiring import rest_state
        xd = rest_state(delay, _state_value(base, x0_base, "delta_e_filter",
                                            "delta_e_c"))
        return sys, _carry_state(base, sys, x0_base, {
            f"delay.d{k}": xd[k] for k in range(delay.nstates)})
    # sensor-noise: a static block adds n_<s> to every measured signal,
    # and the controllers read <s>_m
    sig = list(SENSOR_NOISE)
    n = len(sig)
    sensors = ct.ss(np.zeros((0, 0)), np.zeros((0, 2 * n)),
                    np.zeros((n, 0)), np.hstack([np.eye(n), np.eye(n)]),
                    inputs=sig + [f"n_{s}" for s in sig],
                    outputs=[f"{s}_m" for s in sig], name="sensors")
    aliases = {}
    for b in base.syslist:
        if b.name in ("vctrl", "hctrl", "converter", "speed_integral"):
            for s in b.input_labels:
                if s in SENSOR_NOISE:
                    aliases[f"{b.name}.{s}"] = f"{s}_m"
    sys = _rebuild(base, extra=[sensors], aliases=aliases,
                   inputs=[f"n_{s}" for s in sig], name=name)
    return sys, _carry_state(base, sys, x0_base)


def _state_value(sys, x0, block, state):
    for blk, so in zip(sys.syslist, sys.state_offset):
        if blk.name == block:
            return x0[so + blk.state_labels.index(state)]
    raise KeyError(f"{block}.{state}")


def _no_kernel(params):
    return None


def fault_inputs(fault, T, rng):
    """Extra inputs of a fault scenario on the grid T: the sensor noise
    ``n_<signal>`` (Gaussian, :data:`SENSOR_NOISE`, one sample per grid
    point), or nothing."""
    if fault != "sensor-noise":
        return {}
    return {f"n_{s}": rng.normal(0.0, std, len(T))
            for s, std in SENSOR_NOISE.items()}


def run_fault(fault, law="ii-sigma", settings=None, seed=0, horizon=None,
              backend="auto"):
    """Simulate the Fig. 5 manoeuvre with a fault.

    Returns
    -------
    resp : TimeResponseData or None
        None when a guard stopped the run.
    error : Exception or None
        The error that stopped the run (its ``response`` holds the run up
        to there).
    """
    from ..backends.compiled import for_backend
    from ..errors import IictrlError
    from ..simulation import simulate
    from . import ahv as study
    settings = settings or study.AHVSettings()
    horizon = settings.horizon if horizon is None else horizon
    noisy = fault == "sensor-noise"
    dt = _NOISE_DT if noisy else 0.05
    # the grid checked before the loop is built (the outputs of the
    # loop, about 60 signals, bound what is recorded)
    grid_size(horizon, dt, 64)
    sys, x0 = fault_loop(fault, law, settings)
    T = time_grid(horizon, dt, run_signals(sys))
    U = {"V_r": settings.V0 + settings.dV, "h_r": settings.h0 + settings.dh}
    U.update(fault_inputs(fault, T, np.random.default_rng(seed)))
    try:
        return simulate(for_backend(sys, backend), T, U, x0,
                        hold="zoh" if noisy else "linear",
                        rtol=settings.rtol, atol=settings.atol), None
    except IictrlError as exc:
        return None, exc


def fault_table(faults=tuple(FAULTS), laws=("ii-sigma", "ii-pure"),
                settings=None, horizon=None, backend="auto"):
    """Run every fault for every law and tabulate the outcome.

    Returns
    -------
    list of dict
        Per (fault, law): ``status`` ('bounded' when the run finished with
        the last-30-s errors under 100 ft/s and 1000 ft, the campaigns'
        threshold; 'lost' when a guard stopped it, with ``reason`` and
        ``t_fail`` [s]; 'lost track' otherwise), ``tracks`` (the Fig. 5
        bounds |dV| <= 1 ft/s, |dh| <= 10 ft over the last 30 s), the
        last-30-s max errors [ft/s, ft], whole-run RMS errors, α peak
        [deg], δe late peak-to-peak [deg], time φ spent at a limit [s].
    """
    import math
    from . import ahv as study
    settings = settings or study.AHVSettings()
    rows = []
    for fault in faults:
        for law in laws:
            resp, err = run_fault(fault, law, settings, horizon=horizon,
                                  backend=backend)
            row = {"fault": fault, "law": law}
            if err is not None:
                row.update(status="lost", reason=f"{type(err).__name__}: "
                           f"{err}", t_fail=None if getattr(err, "t", None)
                           is None else float(err.t))
                rows.append(row)
                continue
            m = study.ahv_metrics(resp, settings)
            dv, dh = m["V_error"]["max_last"], m["h_error"]["max_last"]
            row.update(
                status="bounded" if dv < 100 and dh < 1000 else "lost track",
                phi_time_saturated=m["actuators"]["phi"]["time_saturated"],
                tracks=bool(dv <= 1.0 and dh <= 10.0),
                V_err_max_last=dv, h_err_max_last=dh,
                V_err_rms=m["V_error"]["rms"], h_err_rms=m["h_error"]["rms"],
                alpha_max_deg=math.degrees(m["alpha_peak"]["max"]),
                delta_e_late_pp_deg=math.degrees(
                    m["late_peak_to_peak"]["delta_e"]))
            rows.append(row)
    return rows
