"""Simulated Panda logs with known contacts, for tests, demos and benchmarks."""

from .scenario import PROFILES, ContactEvent, SimulatedRun, simulate_run
from .writers import FORMATS, write_log, write_truth

__all__ = [
    "FORMATS",
    "PROFILES",
    "ContactEvent",
    "SimulatedRun",
    "simulate_run",
    "write_log",
    "write_truth",
]
