"""Calibrating the simulator to a rig from a logged run (docs/identify.md).

:func:`identify` is the whole procedure behind ``twolink identify``: the linear least-squares
fit (:mod:`.fit`, on the regressor of :mod:`.regressor`), the refinement by simulation
(:mod:`.refine`), the held-out check, the paper's verdict on the fitted rig, and the files
(:mod:`.report`). :mod:`.design` designs an excitation to run on the rig.
"""

from .api import FITTED_NAME, HOLDOUT_FRACTION, IdentifyResult, identify

__all__ = ["FITTED_NAME", "HOLDOUT_FRACTION", "IdentifyResult", "identify"]
