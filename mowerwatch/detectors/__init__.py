"""Detectors: residual generators + residual evaluation, one module each.

Importing this package registers every built-in detector in :data:`REGISTRY`. To add a
detector, add one ``import mowerwatch.detectors.<module>`` line below (each module registers
its class on import) and give it a place in :data:`PRIORITY`.

:data:`REGISTRY` is ordered by :data:`PRIORITY`: the order in which detectors run, are shown
and reported, and in which the combined decision takes the label of an episode when several
detectors start alarming together. ``standstill`` comes first (it only alarms while the
mower stands, and labels standing faults best); then the two direct tests beyond the thesis,
``pitch_lift`` (front / back lifts from the pitch change) and ``impact`` (collisions from a
horizontal acceleration impulse), whose labels come from the one signal that only that fault
moves; then the Kalman-filter odometry, which labels
driving lifts best; then the pitch-current models; the thesis's plain integrator comes last
(it is not part of the combined decision). A detector missing from PRIORITY goes after the
listed ones, in import order.
"""
# ruff: noqa: F401

import mowerwatch.detectors.frequency
import mowerwatch.detectors.impact
import mowerwatch.detectors.odometry
import mowerwatch.detectors.pitch_current
import mowerwatch.detectors.pitch_current_arx
import mowerwatch.detectors.pitch_lift
import mowerwatch.detectors.standstill
from mowerwatch.detectors.base import REGISTRY, Detector, DetectorOutput, register

PRIORITY: tuple[str, ...] = (
    "standstill",
    "pitch_lift",
    "impact",
    "odometry_kf",
    "pitch_current_static",
    "pitch_current_arx",
    "frequency",
    "odometry",
)


def _order_registry() -> None:
    ordered = {n: REGISTRY[n] for n in PRIORITY if n in REGISTRY}
    ordered.update({n: c for n, c in REGISTRY.items() if n not in ordered})
    REGISTRY.clear()
    REGISTRY.update(ordered)


_order_registry()

__all__ = ["PRIORITY", "REGISTRY", "Detector", "DetectorOutput", "register"]
