"""The integrator's exact first-order-hold matrices against their defining integrals."""

from __future__ import annotations

import numpy as np
from hilc_core.models import state_space
from hilc_core.params import ModelParams
from joint_sim.integration import discretize


def test_discretization_matches_direct_integration() -> None:
    """Phi, Gamma0, Gamma1 against their defining integrals (trapezoid on a fine grid)."""
    sys = state_space(ModelParams())
    A, B = np.asarray(sys.A), np.asarray(sys.B)
    h = 2.5e-4
    d = discretize(A, B, h)
    s = np.linspace(0.0, h, 2001)
    exps = np.array([_expm(A * (h - si)) for si in s])
    gamma0 = np.trapezoid(exps, s, axis=0) @ B
    gamma1 = np.trapezoid(exps * s[:, None, None], s, axis=0) @ B
    assert np.allclose(d.phi, _expm(A * h), rtol=1e-12, atol=1e-14)
    assert np.allclose(d.gamma0, gamma0, rtol=1e-6, atol=1e-12)
    assert np.allclose(d.gamma1_over_h * h, gamma1, rtol=1e-6, atol=1e-16)


def _expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponential by eigen-decomposition (independent of the code under test)."""
    w, V = np.linalg.eig(M)
    return np.real(V @ np.diag(np.exp(w)) @ np.linalg.inv(V))
