"""Safety layer: limits from per-robot configuration, the command filter, watchdog, parameter
validation and the stability monitor. Every trip is a ``SafetyEvent``."""

from safety.events import SafetyEvent, SafetyMode
from safety.filter import SafetyFilter
from safety.limits import RobotLimits, load_limits
from safety.params_check import ParamsRejected, validate_params
from safety.stability import StabilityMonitor

__all__ = ["ParamsRejected", "RobotLimits", "SafetyEvent", "SafetyFilter", "SafetyMode", "StabilityMonitor",
           "load_limits", "validate_params"]
