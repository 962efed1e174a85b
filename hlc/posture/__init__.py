"""Posture control (seed chapter 3): the somatosensory body estimate, the virtual model and the
force distribution, as pure step functions (no I/O). `PostureController.step` chains them."""

from hlc.posture.estimate import BodyEstimate, BodyEstimator, estimate_from_feet
from hlc.posture.foot_forces import PostureController, PostureOutput, benchmark
from hlc.posture.virtual_model import Target, VirtualModel

__all__ = ["BodyEstimate", "BodyEstimator", "PostureController", "PostureOutput", "Target",
           "VirtualModel", "benchmark", "estimate_from_feet"]
