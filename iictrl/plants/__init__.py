"""Plant blocks and their analysis.

* :mod:`iictrl.plants.mds`: the mass-damper-spring plant, eqs. (30)–(31);
* :mod:`iictrl.plants.ahv` with :mod:`iictrl.plants.ahv_params` and
  :mod:`iictrl.plants.ahv_regressors`: the air-breathing hypersonic
  vehicle (rigid and flexible models), its data and the regressors of its
  controller; :mod:`iictrl.plants.ahv_trim` (level-flight trim) and
  :mod:`iictrl.plants.ahv_openloop` (open-loop modes).
"""

from .mds import mds_plant, mds_strict_feedback_model, mds_true_parameters

__all__ = ["mds_plant", "mds_strict_feedback_model", "mds_true_parameters"]
