"""Array types shared by every hilc package.

Signals are numpy arrays with joints along the first axis and time (samples) along the
last; these aliases name their dtypes once.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

#: Real signals, parameters and responses (float64).
FloatArray = NDArray[np.float64]
#: Frequency responses, poles and zeros (complex128).
ComplexArray = NDArray[np.complex128]
#: Encoder counts and sample indices (int64).
IntArray = NDArray[np.int64]
#: Flags per sample or per plant.
BoolArray = NDArray[np.bool_]

__all__ = ["BoolArray", "ComplexArray", "FloatArray", "IntArray"]
