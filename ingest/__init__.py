"""Panda logs (ROS1 bags, rosbag2 folders, MCAP files) in, 28 × 28 windows out."""

from .digest import log_digest, run_id_for
from .errors import IngestError, InvalidLogError, NoPandaTopicError, UnsupportedLogError
from .pipeline import LogPlan, RunInfo, RunIngest, plan_log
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
