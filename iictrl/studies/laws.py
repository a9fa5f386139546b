"""The registry of adaptive laws: one name per law, for every study.

The compared laws of :mod:`iictrl.studies.compare`, the campaigns
(:mod:`iictrl.studies.campaign`, ``--law``) and the fault scenarios
(:mod:`iictrl.studies.faults`) take their loops from here, so none of them
needs another's module. Every law is the same controller with another option of
the one adaptive law (:class:`~iictrl.adaptive.StepGains`
``modification``/``estimator``); :data:`LAWS` lists the names (the table in
:mod:`iictrl.studies.compare`).
"""

import numpy as np

from ..adaptive import DeadZone, EModification, Projection, SwitchingSigma
from ..law_comparison import LAWS as _REGISTRY
from .mds import MDSSettings, mds_closed_loop

__all__ = ["LAWS", "mds_law_loop", "ahv_law_loop"]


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


#: Names of the laws: the registry's (:data:`iictrl.law_comparison.LAWS`,
#: the table in :mod:`iictrl.studies.compare` for the MDS study's sizes).
LAWS = _REGISTRY


class _AHVModification:
    """Per-step modification of the AHV laws (picklable; see
    :func:`ahv_law_loop`)."""

    def __init__(self, kind):
        self.kind = kind

    def __call__(self, loop, names, theta0, e_ref):
        size = np.abs(theta0)
        if self.kind == "switching":
            return SwitchingSigma(0.4 * size), 1.0
        if self.kind == "emod":
            return EModification(), 1.0 / e_ref
        if self.kind == "deadzone":
            return DeadZone(0.1 * e_ref), 1.0
        return Projection(theta0 - 0.6 * size, theta0 + 0.6 * size, 0.1), 1.0


def ahv_law_loop(name, settings=None, plant="flexible"):
    """The AHV closed loop (both controllers) with law `name` of
    :data:`LAWS`.

    The study's r and σ (:class:`~iictrl.studies.ahv.AHVSettings`, σ-centre
    and θ̂(0) the nominal θ) with, per adaptive step of nominal θ0_j and
    reference error e_ref (1 ft/s for V, 1e-3 rad for γ, 1e-3 rad/s for
    Q): switching σ with M0_j = 0.4 |θ0_j| (no leakage inside the ±40 %
    box of the robustness claim); e-modification with σ_e = σ/e_ref (the
    σ-law's leakage at |x̄| = e_ref); a dead zone e0 = 0.1 e_ref;
    projection of θ̂_j onto θ0_j ± 0.6 |θ0_j| (every entry keeps its
    nominal sign, so does ĝ_γ = θ̂(C_L^α) φ and ĝ_Q = θ̂(C_M^δe) φ up to
    β); the Lyapunov baseline with σ and without.
    """
    from . import ahv as study
    if name not in LAWS:
        raise ValueError(f"law must be one of {LAWS}, got {name!r}")
    settings = settings or study.AHVSettings()
    kind = {"ii-switching": "switching", "ii-emod": "emod",
            "ii-deadzone": "deadzone", "ii-projection": "projection"}.get(
                name)
    base = "pure" if name.endswith("-pure") else "sigma"
    return study.ahv_closed_loop(
        base, settings, plant,
        modification=None if kind is None else _AHVModification(kind),
        estimator="lyapunov" if name.startswith("lyap") else "ii")


def mds_law_loop(name, settings=MDSSettings()):
    """The MDS closed loop with law `name` of :data:`LAWS`."""
    import dataclasses
    if name not in LAWS:
        raise ValueError(f"law must be one of {LAWS}, got {name!r}")
    base, mod, est, sigma_scale = _laws()[name]
    s = dataclasses.replace(settings, sigma=tuple(
        x * sigma_scale for x in settings.sigma))
    return mds_closed_loop(base, s, modification=mod, estimator=est)
