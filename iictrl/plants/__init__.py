"""Plant blocks."""

from .mds import mds_plant, mds_strict_feedback_model, mds_true_parameters

__all__ = ["mds_plant", "mds_strict_feedback_model", "mds_true_parameters"]
