"""Hypothesis strategies shared by the tests: parameter spaces and their unconstrained vectors."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from rt_controller.params import ParamSpace


@st.composite
def spaces_and_phis(draw, dims=(1, 2, 3), max_components: int = 4, bound: float = 3.0, **refs):
    """A ``ParamSpace`` of a drawn dimension and component count, and a ``phi`` for it."""
    space = ParamSpace(draw(st.sampled_from(dims)), draw(st.integers(0, max_components)), **refs)
    phi = draw(arrays(np.float64, space.size, elements=st.floats(-bound, bound, allow_nan=False)))
    return space, phi


def vectors(n: int, bound: float):
    """Finite vectors of length ``n`` with entries in ``[-bound, bound]``."""
    return arrays(np.float64, n, elements=st.floats(-bound, bound, allow_nan=False))
