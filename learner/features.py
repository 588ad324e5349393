"""Context features for CREPS (thesis 3.2): radial basis functions of the context with a bias."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray


@dataclass(frozen=True)
class RBF:
    """``psi(s) = [1, exp(-(s - c_1)^2 / (2 w^2)), ..., exp(-(s - c_M)^2 / (2 w^2))]`` for scalar
    contexts ``s``; ``centers`` (M,) and ``width`` w > 0."""

    centers: tuple[float, ...]
    width: float

    def __post_init__(self) -> None:
        c = np.asarray(self.centers, dtype=float)
        if c.ndim != 1 or c.size == 0 or not np.all(np.isfinite(c)):
            raise ValueError(f"centers: expected a non-empty list of finite numbers, got {self.centers!r}")
        if not (np.isfinite(self.width) and self.width > 0):
            raise ValueError(f"width: expected a positive number, got {self.width!r}")
        object.__setattr__(self, "centers", tuple(float(x) for x in c))

    @classmethod
    def spanning(cls, low: float, high: float, n: int, overlap: float = 1.0) -> "RBF":
        """``n`` centres evenly over ``[low, high]``, width ``overlap`` times their spacing."""
        centers = np.linspace(low, high, n)
        spacing = (high - low) / max(n - 1, 1)
        return cls(tuple(centers), overlap * spacing)

    @property
    def size(self) -> int:
        """Number of features, bias included."""
        return len(self.centers) + 1

    def __call__(self, contexts: ArrayLike) -> NDArray[np.float64]:
        """Features of each context: shape (N, size) for N contexts (a scalar gives (size,))."""
        s = np.asarray(contexts, dtype=float)
        scalar = s.ndim == 0
        s = np.atleast_1d(s)
        if s.ndim != 1 or not np.all(np.isfinite(s)):
            raise ValueError(f"contexts: expected finite scalars, got {contexts!r}")
        rbf = np.exp(-0.5 * ((s[:, None] - np.asarray(self.centers)[None, :]) / self.width) ** 2)
        psi = np.hstack((np.ones((s.size, 1)), rbf))
        return psi[0] if scalar else psi
