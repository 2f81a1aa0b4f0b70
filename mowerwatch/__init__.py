"""mowerwatch: replay robot-mower logs through online external-force detectors into Rerun.

Data flow (one folder each): ``sources`` (logs, profiles, simulator feed) -> ``engine``
(time-ordered batches) -> ``detectors`` (residual generation + evaluation) -> ``sinks``
(Rerun recording, report.json). ``cli`` is a thin shell over them.
"""

__version__ = "0.1.0"
