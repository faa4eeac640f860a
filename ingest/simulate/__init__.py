"""Simulated Panda logs with known contacts, for tests, demos and benchmarks."""

from .campaign import CampaignSpec, write_campaign
from .contacts import ContactEvent
from .errors import CampaignError
from .profiles import PROFILES
from .scenario import plan_run, simulate_run
from .simulation import SimulatedRun, Simulation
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
