"""The continual protocol: versioned protocol files, the sequence loop, P/F/G, result files."""

from .metrics import compute_metrics
from .result import Result
from .run import RunConfig, Stopped, check_config, run, summary_table
from .spec import Protocol, load_protocol, protocol_ids

__all__ = [
    "Protocol",
    "Result",
    "RunConfig",
    "Stopped",
    "check_config",
    "compute_metrics",
    "load_protocol",
    "protocol_ids",
    "run",
    "summary_table",
]
