"""Hardware abstraction: the ``Backend`` interface (lifecycle, read, write) and its backends."""

from hal.backend import Backend, BackendInfo, JointState, Lifecycle, LifecycleError, SimulatedScene

__all__ = ["Backend", "BackendInfo", "JointState", "Lifecycle", "LifecycleError", "SimulatedScene"]
