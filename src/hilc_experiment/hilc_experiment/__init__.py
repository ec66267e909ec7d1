"""hilc_experiment: the tooling around the node graph (not what a robot runs).

* :mod:`.config`: :class:`HilcConfig`, the whole parameter file typed and validated;
* :mod:`.orchestrate`: ``run_trials``, the trial protocol driven through real processes;
* :mod:`.experiment`: the main job (the paper's experiment) and :mod:`.report`, its report;
* :mod:`.replay`: ``learner_replay``, bags through the learner without a graph;
* :mod:`.bench`: the benchmark harness's shared pieces.
"""

from .config import ExperimentParams, HilcConfig, ModelErrorParams, default_config_path

__version__ = "0.2.0"

__all__ = ["ExperimentParams", "HilcConfig", "ModelErrorParams", "default_config_path"]
