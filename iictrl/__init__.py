"""iictrl: I&I adaptive control with σ-modification for python-control.

Blocks are factories returning python-control `NonlinearIOSystem` objects
that compose with `control.interconnect`:

- :func:`command_filter`, :func:`reference_prefilter` (filters)
- :func:`ii_controller` with :class:`StrictFeedbackModel`,
  :class:`StrictFeedbackStep` and :class:`StepGains` (the method)
- :func:`mds_plant`, :func:`ahv_rigid`, :func:`ahv_flexible`,
  :func:`ahv_actuators` (plants), :func:`trim`
- :func:`closed_loop`, :func:`initial_state` (wiring)
- :func:`simulate` (zero-order-hold inputs, guarded)
- :func:`compile_system`, :func:`simulate_batch` (fast single runs,
  batches of cases); :func:`fast_nlsys` and :func:`regressor` bring a
  block of your own to every backend; :class:`Block`, python-control's
  `NonlinearIOSystem` with the declarations the backends read
  (feedthrough, batch evaluation)
- :func:`loop_margins`, :func:`loop_transfer`, :func:`frozen_loop`,
  :func:`disk_margin`, :func:`margins_table` (frozen-parameter loops and
  their margins; more in :mod:`iictrl.margins`)
- :func:`transient_metrics` (overshoot, settling time, peak error of a
  step response)
- :class:`Campaign` and :func:`run_campaign` (Monte Carlo campaigns of any
  loop into a resumable :class:`CampaignStore`), with :class:`Uncertainty`
  (:class:`Uniform`, :class:`Normal`) over named block parameters and the
  metrics :class:`Tracking`, :class:`Peak`, :class:`TimeAtLimits` and
  :class:`Metric`
"""

import sys as _sys


def _interrupted_while_importing():
    """Ctrl-C while the package is imported by the ``iictrl`` program
    (the console script, or ``python -m iictrl``): one line and exit code
    130, as later in the run, instead of a traceback; for anyone else
    the KeyboardInterrupt goes on."""
    import os
    prog = os.path.basename(_sys.argv[0]) if _sys.argv else ""
    if prog in ("iictrl", "iictrl.exe", "-m"):
        print("iictrl: interrupted", file=_sys.stderr)
        raise SystemExit(130)


try:
    from .adaptive import (DeadZone, EModification, Projection,
                           SwitchingSigma, StepGains,
                           TheoremAssumptionWarning, ii_beta,
                           ii_theta_hat_rate)
    from .backstepping import (IIController, StrictFeedbackModel,
                               StrictFeedbackStep, controller_law,
                               ii_controller, step_signal_names)
    from .errors import (IictrlError, NonFiniteSignalError,
                         SimulationError, SlowPathWarning,
                         VanishingEffectivenessError)
    from .filters import (command_filter, filter_output_names,
                          reference_prefilter)
    from .plants import (mds_plant, mds_strict_feedback_model,
                         mds_true_parameters)
    from .plants.ahv import (ahv_actuators, ahv_flexible, ahv_forces,
                             ahv_rigid, calibrate_flexible)
    from .plants.ahv_params import AHVParameters, FlexibleParameters
    from .plants.ahv_trim import TrimError, TrimResult, trim, trim_at_throttle
    from .simulation import simulate
    from .backends.compiled import compile_system, simulate_batch
    from .backends.ordered import Block, set_batch, set_feedthrough
    from .fastsys import fast_nlsys, regressor
    from . import margins  # noqa: F401  (iictrl.margins)
    from .margins import (disk_margin, frozen_loop, loop_margins,
                          loop_transfer, margins_table)
    from .wiring import check_param_collisions, closed_loop, initial_state
    from .frames import to_dataframe
    from .metrics import (Metric, Peak, TimeAtLimits, Tracking,
                          transient_metrics)
    from .uncertainty import Normal, Uncertainty, Uniform
    from .montecarlo import Campaign, run_campaign
    from .fault_injection import (Delay, LossOfEffectiveness, Noise,
                                  RateLimit, Stuck, WhiteNoise,
                                  fault_inputs, inject_faults)
    from .law_comparison import compare_laws, law_gains
    from .design import Design
    from .worstcase import Margin, worst_case
    from .store import CampaignStore, StoreError
except KeyboardInterrupt:
    _interrupted_while_importing()
    raise

from . import _moved  # noqa: E402  (after the guarded imports)
from . import _pickle  # noqa: E402

_pickle.install()

__version__ = "0.2.0.dev0"

_moved.install()


def __getattr__(name):
    # iictrl.compiled, iictrl.campaign, ... (the 0.1 paths), for a release
    if f"iictrl.{name}" in _moved.MOVED:
        return _moved.moved_module(f"iictrl.{name}")
    raise AttributeError(f"module 'iictrl' has no attribute {name!r}")

__all__ = [
    "StepGains", "TheoremAssumptionWarning", "ii_beta", "ii_theta_hat_rate",
    "SwitchingSigma", "EModification", "DeadZone", "Projection",
    "IIController", "StrictFeedbackModel", "StrictFeedbackStep",
    "controller_law", "ii_controller", "step_signal_names",
    "IictrlError", "NonFiniteSignalError", "SimulationError",
    "SlowPathWarning", "VanishingEffectivenessError",
    "command_filter", "filter_output_names", "reference_prefilter",
    "mds_plant", "mds_strict_feedback_model", "mds_true_parameters",
    "simulate", "compile_system", "simulate_batch", "Block", "set_batch",
    "set_feedthrough", "fast_nlsys", "regressor",
    "ahv_actuators", "ahv_flexible", "ahv_forces", "ahv_rigid",
    "calibrate_flexible", "AHVParameters", "FlexibleParameters",
    "TrimError", "TrimResult", "trim", "trim_at_throttle",
    "check_param_collisions", "closed_loop", "initial_state",
    "loop_margins", "loop_transfer", "frozen_loop", "disk_margin",
    "margins_table", "to_dataframe", "transient_metrics",
    "Campaign", "run_campaign", "Uncertainty", "Uniform", "Normal",
    "Tracking", "Peak", "TimeAtLimits", "Metric", "CampaignStore",
    "StoreError",
    "inject_faults", "fault_inputs", "Stuck", "LossOfEffectiveness",
    "Delay", "Noise", "RateLimit", "WhiteNoise",
    "law_gains", "compare_laws", "Design", "worst_case", "Margin",
]
