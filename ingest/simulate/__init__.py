"""Simulated Panda logs with known contacts, for tests, demos and benchmarks."""

from .campaign import CampaignSpec, write_campaign
from .errors import CampaignError
from .scenario import PROFILES, ContactEvent, SimulatedRun, Simulation, plan_run, simulate_run
from .writers import FORMATS, write_log, write_truth

__all__ = [
    "FORMATS",
    "PROFILES",
    "CampaignError",
    "CampaignSpec",
    "ContactEvent",
    "SimulatedRun",
    "Simulation",
    "plan_run",
    "simulate_run",
    "write_campaign",
    "write_log",
    "write_truth",
]
