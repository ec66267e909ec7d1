"""The ``learner`` node: a thin adapter from a trial's bag to the next trial's arrays.

* Configured, it loads the state persisted in ``state_dir`` (a restarted learner
  continues where it stopped) or starts from the initial run; activated, it publishes
  the arrays of the awaited trial on ``learner/next_trial`` (latched: a controller that
  starts later still gets them).
* On ``recorder/trial_recorded`` (a bag path; latched, so a learner started after the
  recorder still sees the last bag) it learns from the bag, unless it has already learned
  from that path (the latched message is delivered again to a restarted learner).
* A bad bag (missing topic, missing samples, another trial's bag, arrays the trial did
  not run with) is logged and reported (diagnostics ERROR); the state stays as it was,
  nothing is published, the node keeps running, and the bag stays on disk.

The numerics are all in :mod:`hilc_core.ilc`; the behaviour without ROS is
:class:`hilc_ros.learner.session.LearnerSession`.
"""

from __future__ import annotations

import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hilc_core.config import ConfigError
from hilc_core.ilc import Feedforward
from std_msgs.msg import Float64MultiArray, String

from ..bag import BagError
from ..framework import ERROR, OK, WARN, HilcNode, NodeSpec, Status
from ..framework import main as run_node
from ..protocol import names, pack_feedforward
from ..protocol.qos import reader_profile, topic_profile
from .config import LearnerParams
from .session import LearnerSession

SPEC = NodeSpec(
    name=names.LEARNER,
    config=LearnerParams,
    summary=(
        "The hilc learner: reads each trial's bag (recorder/trial_recorded), runs the hybrid "
        "ILC update of hilc_core, persists its state, and publishes the next trial's arrays "
        "on learner/next_trial (latched). The nominal model is the /** one."
    ),
    examples=(
        "ros2 run hilc_ros learner --ros-args --params-file config/hilc.yaml "
        "-p ilc.setting:=refilc_l+trqilc_l",
    ),
    hot_path=False,
)


class LearnerNode(HilcNode):
    """The learner on the node graph (see the module docstring)."""

    SPEC = SPEC

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.params: LearnerParams = self.config
        self.session: LearnerSession | None = None
        self._pub: Any = None
        self._last_error: str | None = None
        self._last_gaps = 0
        self.diagnostics.add("learning", self._status)

    def configure(self) -> None:
        try:
            self.session = LearnerSession(self.common, self.params, log=self.log.info)
        except OSError as exc:
            raise ConfigError(f"{self.get_name()}.state_dir: {exc}") from None
        self._pub = self.create_publisher(
            Float64MultiArray, names.NEXT_TRIAL, topic_profile(names.NEXT_TRIAL)
        )
        self.create_subscription(
            String, names.TRIAL_RECORDED, self._on_recorded, reader_profile(names.TRIAL_RECORDED)
        )

    def activate(self) -> None:
        assert self.session is not None
        self._publish(self.session.feedforward())

    def _publish(self, ff: Feedforward) -> None:
        self._pub.publish(pack_feedforward(ff, self.token))
        self.log.info(f"published the arrays of trial {ff.trial_id}")

    def _on_recorded(self, msg: String) -> None:
        session = self.session
        if session is None or not self._active:
            return
        path = msg.data
        outside = self._outside_bag_dir(path)
        if outside is not None:
            self._last_error = f"cannot learn from {path[:200]!r}: {outside}"
            self.log.error(f"{self._last_error}; ignored (state unchanged)")
            self.diagnostics.publish()
            return
        if session.already_processed(path):
            self.log.info(f"already learned from {path}; ignored")
            return
        awaited = session.next_trial_id
        try:
            step = session.process(path)
        except (BagError, ValueError, OSError) as exc:
            self._last_error = f"cannot learn from {path}: {exc}"
            self.log.error(
                f"{self._last_error}. State unchanged (still awaiting trial {awaited}), "
                "nothing published; the bag is kept."
            )
            self.diagnostics.publish()
            return
        except Exception:
            # A bug must not take the learner (and its state) down with it.
            self._last_error = f"unexpected error while learning from {path}"
            self.log.error(
                f"{self._last_error}; state unchanged (still awaiting trial {awaited}):\n"
                f"{traceback.format_exc()}"
            )
            self.diagnostics.publish()
            return
        self._last_error = None
        self._last_gaps = sum(step.metrics.counts.values())
        self.log.info(step.metrics.line())
        self._publish(step.feedforward)
        self.diagnostics.publish()

    def _outside_bag_dir(self, path: str) -> str | None:
        """Why the learner will not open ``path`` (None: a directory under ``bag_dir``).

        Anyone on the domain can publish a path on ``recorder/trial_recorded``: the
        learner opens only what lies under the directory it was configured with (after
        resolving links and ``..``), so a stranger cannot make it read another file.
        """
        root = Path(self.params.bag_dir).resolve()
        try:
            resolved = Path(path).resolve()
        except (OSError, ValueError) as exc:
            return f"not a path ({exc})"
        if not resolved.is_relative_to(root) or resolved == root:
            return f"expected a bag directory under bag_dir {root}, got {resolved}"
        return None

    def close(self) -> None:
        if self.session is not None:
            self.session.close()
            self.session = None

    def _status(self) -> Status:
        session = self.session
        if session is None:
            return Status(OK, "not configured", {})
        values = {
            "awaiting_trial": session.next_trial_id,
            "bags_learned_from": len(session.processed),
            "setting": session.setting.key,
            "state_dir": str(session.state_dir),
        }
        state = session.state
        if state.events:
            values["monitor_actions"] = len(state.events)
            values["monitor_last"] = state.events[-1].line()
        values["learning_frozen"] = state.frozen
        if self._last_error is not None:
            return Status(ERROR, self._last_error, values)
        if state.frozen:
            return Status(WARN, state.events[-1].line() if state.events else "frozen", values)
        if self._last_gaps:
            return Status(WARN, f"the last bag had {self._last_gaps} gap(s)", values)
        return Status(OK, f"awaiting trial {session.next_trial_id}", values)


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``learner``."""
    return run_node(LearnerNode, argv)


__all__ = ["SPEC", "LearnerNode", "main"]
