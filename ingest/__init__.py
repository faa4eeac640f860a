"""Panda logs (ROS1 bags, rosbag2 folders, MCAP files) in, 28 × 28 windows out."""

from .errors import IngestError, InvalidLogError, NoPandaTopicError, UnsupportedLogError
from .pipeline import LogPlan, RunInfo, RunIngest, log_digest, plan_log, run_id_for
from .readers import open_log

__all__ = [
    "IngestError",
    "InvalidLogError",
    "LogPlan",
    "NoPandaTopicError",
    "RunInfo",
    "RunIngest",
    "UnsupportedLogError",
    "log_digest",
    "open_log",
    "plan_log",
    "run_id_for",
]
