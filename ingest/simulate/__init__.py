"""Simulated Panda logs with known contacts, for tests, demos and benchmarks."""

from .campaign import CampaignSpec, write_campaign
from .contacts import ContactEvent
from .errors import CampaignError
from .profiles import PROFILES, RANDOM, ROBOTS, RobotProfile
from .randomised import RANGES, random_profile, random_task
from .scenario import plan_run, simulate_run
from .simulation import SimulatedRun, Simulation
from .writers import FORMATS, write_log, write_truth

__all__ = [
    "FORMATS",
    "PROFILES",
    "RANDOM",
    "RANGES",
    "ROBOTS",
    "CampaignError",
    "CampaignSpec",
    "ContactEvent",
    "RobotProfile",
    "SimulatedRun",
    "Simulation",
    "plan_run",
    "random_profile",
    "random_task",
    "simulate_run",
    "write_campaign",
    "write_log",
    "write_truth",
]
