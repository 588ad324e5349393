"""civic: context-dependent variable impedance control with stability guarantees."""

__version__ = "0.1.0"
