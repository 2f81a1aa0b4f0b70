"""Detectors: residual generators + residual evaluation, one module each.

Importing this package registers every built-in detector in :data:`REGISTRY`.
"""

from mowerwatch.detectors.base import REGISTRY, Detector, DetectorOutput, register

__all__ = ["REGISTRY", "Detector", "DetectorOutput", "register"]
