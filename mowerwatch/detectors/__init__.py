"""Detectors: residual generators + residual evaluation, one module each.

Importing this package registers every built-in detector in :data:`REGISTRY`. To add a
detector, add one ``import mowerwatch.detectors.<module>`` line below, in alphabetical
order (each module registers its class on import).
"""
# ruff: noqa: F401

import mowerwatch.detectors.frequency
import mowerwatch.detectors.odometry
import mowerwatch.detectors.pitch_current
import mowerwatch.detectors.pitch_current_arx
import mowerwatch.detectors.standstill
from mowerwatch.detectors.base import REGISTRY, Detector, DetectorOutput, register

__all__ = ["REGISTRY", "Detector", "DetectorOutput", "register"]
