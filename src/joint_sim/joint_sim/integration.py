"""Exact first-order-hold integrals of the joint's linear part, for the integrator.

The linear part itself is the one model of the joint that the numerics use too,
:func:`hilc_core.models.state_space` (eqs. 34-40); the simulator appends the LuGre
bristle state to it (:func:`joint_sim.plant.plant_matrices`) and integrates it exactly
over each substep with the matrices computed here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from hilc_core.types import FloatArray


@dataclass(frozen=True)
class Discretization:
    """Exact first-order-hold integrals of ``x' = A x + B w`` over one substep ``h``.

    For inputs that vary linearly over the substep, ``w(s) = w0 + (w1 - w0) s / h``,

        x(h) = Phi x(0) + Gamma0 w0 + Gamma1 (w1 - w0) / h

    with ``Phi = e^{A h}``, ``Gamma0 = int_0^h e^{A (h - s)} ds B`` and
    ``Gamma1 = int_0^h e^{A (h - s)} s ds B`` (exact for such inputs).

    Attributes
    ----------
    phi
        (n, n).
    gamma0
        (n, m) [s / (kg m^2)].
    gamma1_over_h
        ``Gamma1 / h`` (n, m) [s / (kg m^2)].
    """

    phi: FloatArray
    gamma0: FloatArray
    gamma1_over_h: FloatArray


def discretize(A: FloatArray, B: FloatArray, h: float) -> Discretization:
    """Van Loan's block exponential: ``Phi``, ``Gamma0``, ``Gamma1 / h`` for step ``h`` [s].

    ``expm(h [[A, B, 0], [0, 0, I], [0, 0, 0]])`` has ``[Phi, Gamma0, Gamma1]`` as its first
    block row (``Gamma1`` solves ``G' = A G + B s``), computed once per joint. (python-control's
    ``c2d(method="foh")`` gives the triangle-hold model, not these two integrals.)
    """
    nx, nw = B.shape
    M = np.zeros((nx + 2 * nw, nx + 2 * nw))
    M[:nx, :nx] = A
    M[:nx, nx : nx + nw] = B
    M[nx : nx + nw, nx + nw :] = np.eye(nw)
    E = scipy.linalg.expm(M * h)
    return Discretization(
        phi=np.ascontiguousarray(E[:nx, :nx]),
        gamma0=np.ascontiguousarray(E[:nx, nx : nx + nw]),
        gamma1_over_h=np.ascontiguousarray(E[:nx, nx + nw :] / h),
    )


__all__ = ["Discretization", "discretize"]
