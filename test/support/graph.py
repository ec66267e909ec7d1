"""The node graph in tests: one shared lockstep run, and a probe node that talks to a learner."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hilc_core.config import ParameterFile

from .configs import short_config
from .ros import RosNode

#: The setting of the shared run.
SETTING = "refilc_l+trqilc_l"
#: Learning iterations of the shared run: trials 0..3, so that a learner killed after
#: trial 2 has a trial 3 to continue with.
ITERATIONS = 3
#: Per-step timeout of the test runs [s]: generous for a loaded CI machine, far below
#: pytest's timeout.
STEP_TIMEOUT_S = 60.0


def graph_config(directory: Path, learner: dict[str, Any] | None = None) -> Path:
    """The shared run's parameter file: a 0.6 s trial, encoder noise on (so that the
    plant's seed matters for the comparison with the offline runner), the shared setting.

    ``learner``: extra learner parameters (nested), e.g. ``{"ilc": {"q_order": 0}}``.
    """
    sections: dict[str, Any] = {
        "joint_sim": {"noise": {"enabled": True}, "seed": 7},
        "learner": {"ilc": {"setting": SETTING}},
    }
    config = short_config(directory, sections)
    if learner:
        ParameterFile.read(config).updated({"learner": learner}).write(config)
    return config


def learner_config(directory: Path, state_dir: Path, **learner: Any) -> Path:
    """A parameter file for a learner started alone, with its state in ``state_dir``.

    Its ``bag_dir`` is the session's temporary directory (``directory``'s grandparent),
    under which every test's bags are: the learner refuses bags elsewhere.
    """
    learner.setdefault("bag_dir", str(Path(directory).resolve().parents[1]))
    return graph_config(directory, {"state_dir": str(state_dir), "metrics_file": "", **learner})


@dataclass(frozen=True)
class SharedRun:
    """The uninterrupted lockstep run every graph test compares against.

    Attributes
    ----------
    config
        Its parameter file.
    summary
        What :func:`hilc_experiment.orchestrate.run_trials` returned.
    setting, iterations
        Its ILC setting and learning iterations.
    """

    config: Path
    summary: Any
    setting: str = SETTING
    iterations: int = ITERATIONS


def make_shared_run(base: Path) -> SharedRun:
    """Run the shared run under ``base``."""
    from hilc_experiment.orchestrate import run_trials

    config = graph_config(base / "config")
    summary = run_trials(config, SETTING, ITERATIONS, base / "run", timeout_s=STEP_TIMEOUT_S)
    return SharedRun(config, summary)


class Probe(RosNode):
    """A test node that talks to a learner: it collects ``learner/next_trial`` (latched)
    and announces bags on ``recorder/trial_recorded`` the way the recorder does."""

    def __init__(self, name: str = "test_probe") -> None:
        super().__init__(name, events=False)
        from diagnostic_msgs.msg import DiagnosticArray
        from hilc_ros.protocol import names
        from hilc_ros.protocol.qos import topic_profile
        from std_msgs.msg import Float64MultiArray, String

        self.next_trials: list[Any] = []
        #: The learner's last status on /diagnostics: (level, message).
        self.learner_status: tuple[int, str] | None = None
        self.node.create_subscription(
            Float64MultiArray, names.NEXT_TRIAL, self._on_next, topic_profile(names.NEXT_TRIAL)
        )
        self.node.create_subscription(
            DiagnosticArray,
            names.DIAGNOSTICS,
            self._on_diagnostics,
            topic_profile(names.DIAGNOSTICS),
        )
        self._announce = self.node.create_publisher(
            String, names.TRIAL_RECORDED, topic_profile(names.TRIAL_RECORDED)
        )
        self._string = String

    def _on_next(self, msg: Any) -> None:
        from hilc_ros.protocol import unpack_feedforward

        self.next_trials.append(unpack_feedforward(msg))

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            if status.name.endswith("/learner: learning"):
                self.learner_status = (ord(status.level), status.message)

    def announce(self, bag: Path | str) -> None:
        """Publish a bag path as the recorder would."""
        self._announce.publish(self._string(data=str(bag)))

    def wait_for_log(self, path: Path, text: str, timeout: float = 30.0) -> bool:
        """Spin until ``text`` appears in the log file at ``path``."""

        def found() -> bool:
            return path.exists() and text in path.read_text(errors="replace")

        return self.spin_until(found, timeout)


def metrics_values(records: Iterable[Any]) -> list[dict[str, Any]]:
    """The numeric content of metrics records (``source`` dropped: paths differ by design)."""
    return [{k: v for k, v in r.to_dict().items() if k != "source"} for r in records]
