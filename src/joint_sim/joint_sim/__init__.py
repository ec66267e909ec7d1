"""joint_sim: nonlinear simulator of an elastic harmonic-drive joint (eqs. 34-40).

* :mod:`.params`: the simulator's configuration (the true plant, disturbances, sensors);
* :mod:`.physics`: the reference formulas of the nonlinear terms (d1, d2);
* :mod:`.integration`, :mod:`.plant`: :class:`JointSimulator`, the integrator;
* :mod:`.node`: the ``joint_sim`` ROS 2 node (imported on demand: it needs rclpy);
* :mod:`.client`: :class:`~joint_sim.client.LockstepClient`, a minimal lockstep driver.

The library modules import no ROS; ``import joint_sim`` gives the library.
"""

from .params import NODE_NAME, SimParams
from .plant import JointSimulator, PlantState, Reading, TrialResult, plant_matrices

__version__ = "0.2.0"

__all__ = [
    "NODE_NAME",
    "JointSimulator",
    "PlantState",
    "Reading",
    "SimParams",
    "TrialResult",
    "plant_matrices",
]
