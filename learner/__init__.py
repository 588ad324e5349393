"""Off-board learning: EREPS and CREPS (ask/tell), context features, the learned
parameterisation, the thesis's training protocol and the clients that reach a gateway."""

from learner.features import RBF
from learner.reps import CREPS, EREPS

__all__ = ["CREPS", "EREPS", "RBF"]
