"""hilc_core: hybrid two-stage model-based iterative learning control (no ROS imports).

Signals are numpy arrays with joints along the first axis and time (samples of period
``dt``) along the last. Equation numbers refer to Chen and Tomizuka, "A Two-Stage Model
Based Iterative Learning Control Scheme for a Class of MIMO Mismatched Linear Systems"
(ASME ISFA 2012).

One module per concept:

* :mod:`~hilc_core.config`, :mod:`~hilc_core.params`: typed, validated configuration and
  the parameter file;
* :mod:`~hilc_core.models`: the joint's nominal models (eqs. 34-40) and their ZOH
  discretization; :mod:`~hilc_core.inversion`: exact stable inversion;
  :mod:`~hilc_core.qfilter`: the zero-phase Q filters; :mod:`~hilc_core.controller`: the
  feedback C; :mod:`~hilc_core.trajectory`: the desired load trajectory;
* :mod:`~hilc_core.ilc`: the reference and torque ILC and their hybrid gains (eqs. 17-33);
  :mod:`~hilc_core.metrics`: the figures of a trial;
* :mod:`~hilc_core.convergence`: Theorem 1 over frequency and uncertainty (Fig. 6), the
  robust Q and reference gain over a declared uncertainty;
* :mod:`~hilc_core.following`: the drift-free model-following error the loop sees;
  :mod:`~hilc_core.monitor`: the divergence monitor;
* :mod:`~hilc_core.runner`: closed-loop trials offline, around any plant;
* :mod:`~hilc_core.identification`: the nominal model identified from one closed-loop
  trial (excitation, closed-loop frequency responses, the physical fit);
* :mod:`~hilc_core.drive`: a robot's drive (ros2_control) as hilc sees it: the mapping of
  its readings and commands, the numbering of its samples from their stamps;
  :mod:`~hilc_core.homing`: the planned move to a trial's start and the settling test;
* :mod:`~hilc_core.realtime`: the ROS-free building blocks of a hardened 1 kHz loop.

The names below are the public API; everything else is internal. A new plant needs
only these (``docs/TUTORIAL.md``): its nominal models as physical parameters
(:class:`ModelParams`) or as python-control LTI objects (:meth:`JointModels.from_lti`), a
controller (:class:`FeedbackParams`' cascade or any :class:`LTIController`), a desired
trajectory (the planner, an array, :func:`load_csv`), :func:`make_learner` and
:func:`run_setting`.
"""

from .config import ConfigError, ParameterFile, from_params, param, to_params
from .controller import Controller, FeedbackController, LTIController, delayed, make_controller
from .convergence import (
    BetaCurves,
    Loop,
    RobustQ,
    UncertaintyResult,
    beta_curves,
    loop_response,
    lti_loop,
    make_loop,
    robust_q,
    setting_beta,
    uncertainty_analysis,
)
from .drive import DriveMap, DriveParams, MappingError, SampleGrid, align_stamps, stream_rate
from .following import FollowingFilters, following_filters
from .homing import HomingParams, SettleWindow, homing_reference
from .identification import (
    ExcitationParams,
    IdentificationError,
    IdentificationParams,
    IdentificationResult,
    IdentTrial,
    design_excitation,
    identify,
)
from .ilc import (
    GAIN_RULES,
    SETTINGS,
    Diagnostics,
    Feedforward,
    GainRule,
    ILCParams,
    Learner,
    LearnerState,
    RobustDesign,
    Setting,
    TrialData,
    bounded_change,
    feedforward,
    fixed_gains,
    floored_gains,
    initial_state,
    make_learner,
    paper_gains,
    parse_setting,
    skip_trial,
    update,
)
from .inversion import RationalFilter, inverse_of
from .metrics import TrialMetrics, aborted_metrics, trial_metrics
from .models import (
    DiscreteModel,
    JointModels,
    from_lti,
    joint_models,
    nominal_models,
    perturbed,
    resonances,
    sign_corners,
    state_space,
)
from .monitor import MonitorEvent, growing
from .params import (
    DYNAMIC_PARAMETERS,
    CommonParams,
    FeedbackParams,
    ModelParams,
    NominalLTIParams,
    TrajectoryParams,
    node_config,
)
from .qfilter import RolloffWarning, ZeroPhaseLowPass, check_rolloff, design_q, zero_phase
from .runner import (
    LinearPlant,
    Plant,
    RunResult,
    SaturationWarning,
    TrialRecord,
    run_setting,
    run_trial,
)
from .trajectory import (
    Reference,
    Trajectory,
    TrajectoryWarning,
    desired_load,
    desired_trajectory,
    load_csv,
    plan,
    prepare_reference,
    reference_array,
    resample,
)
from .types import ComplexArray, FloatArray, IntArray

__version__ = "0.2.0"

__all__ = [
    "DYNAMIC_PARAMETERS",
    "GAIN_RULES",
    "SETTINGS",
    "BetaCurves",
    "CommonParams",
    "ComplexArray",
    "ConfigError",
    "Controller",
    "Diagnostics",
    "DiscreteModel",
    "DriveMap",
    "DriveParams",
    "ExcitationParams",
    "FeedbackController",
    "FeedbackParams",
    "Feedforward",
    "FloatArray",
    "FollowingFilters",
    "GainRule",
    "HomingParams",
    "ILCParams",
    "IdentTrial",
    "IdentificationError",
    "IdentificationParams",
    "IdentificationResult",
    "IntArray",
    "JointModels",
    "LTIController",
    "Learner",
    "LearnerState",
    "LinearPlant",
    "Loop",
    "MappingError",
    "ModelParams",
    "MonitorEvent",
    "NominalLTIParams",
    "ParameterFile",
    "Plant",
    "RationalFilter",
    "Reference",
    "RobustDesign",
    "RobustQ",
    "RolloffWarning",
    "RunResult",
    "SampleGrid",
    "SaturationWarning",
    "Setting",
    "SettleWindow",
    "Trajectory",
    "TrajectoryParams",
    "TrajectoryWarning",
    "TrialData",
    "TrialMetrics",
    "TrialRecord",
    "UncertaintyResult",
    "ZeroPhaseLowPass",
    "aborted_metrics",
    "align_stamps",
    "beta_curves",
    "bounded_change",
    "check_rolloff",
    "delayed",
    "design_excitation",
    "design_q",
    "desired_load",
    "desired_trajectory",
    "feedforward",
    "fixed_gains",
    "floored_gains",
    "following_filters",
    "from_lti",
    "from_params",
    "growing",
    "homing_reference",
    "identify",
    "initial_state",
    "inverse_of",
    "joint_models",
    "load_csv",
    "loop_response",
    "lti_loop",
    "make_controller",
    "make_learner",
    "make_loop",
    "node_config",
    "nominal_models",
    "paper_gains",
    "param",
    "parse_setting",
    "perturbed",
    "plan",
    "prepare_reference",
    "reference_array",
    "resample",
    "resonances",
    "robust_q",
    "run_setting",
    "run_trial",
    "setting_beta",
    "sign_corners",
    "skip_trial",
    "state_space",
    "stream_rate",
    "to_params",
    "trial_metrics",
    "uncertainty_analysis",
    "update",
    "zero_phase",
]
