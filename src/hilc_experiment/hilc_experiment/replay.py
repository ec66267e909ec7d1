"""``learner_replay``: the learner over recorded bags, without any node running.

Reads the learner's parameters from a parameter file as the node would (``/**`` plus the
``learner`` section), then feeds the bags, in the order given, through the same
:class:`hilc_ros.learner.LearnerSession` the node uses: the same reader, the same
update, the same persisted state and metrics lines. A bag the state has already learned
from is skipped, so a replay can be resumed with the same command line.

Exit codes: 0 on success, 1 on a bad bag (the message names it; the state is left as it
was after the previous bag), 2 on an invalid configuration or an unusable state.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml
from hilc_core.config import ConfigError, ParameterFile
from hilc_core.params import node_config
from hilc_ros.framework import EXIT_FAILURE
from hilc_ros.framework.cli import fail
from hilc_ros.protocol import configure_ros_network, names


def parse_override(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` with VALUE read as YAML (``20`` is a number, ``[1, 2]`` a list).

    Raises
    ------
    ConfigError
        If there is no ``=`` or the key is empty.
    """
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set: expected KEY=VALUE (e.g. ilc.setting=refilc_l), got {text!r}")
    try:
        parsed = yaml.safe_load(value) if value.strip() else ""
    except yaml.YAMLError:
        parsed = value
    return key.strip(), parsed


def set_dotted(params: dict[str, Any], key: str, value: Any) -> None:
    """Set ``a.b.c`` in a nested mapping, creating the levels that are missing."""
    *parents, leaf = key.split(".")
    node = params
    for part in parents:
        child = node.get(part)
        if not isinstance(child, dict):
            child = node[part] = {}
        node = child
    node[leaf] = value


def _parser() -> argparse.ArgumentParser:
    from .cli import tool_parser

    parser = tool_parser(
        "learner_replay",
        "Replay recorded trial bags through the hilc learner (the learner node's own "
        "code, without ROS): persists the state and the metrics as the node does and "
        "prints each trial's metrics.",
        "example:\n  learner_replay --config config/hilc.yaml --set ilc.setting=refilc_l "
        "--state-dir /tmp/replay runs/latest/bags/trial_*",
    )
    parser.add_argument(
        "--config", required=True, type=Path, help="hilc parameter file (/** + learner)"
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a learner parameter (ilc.setting=..., model.jm=[...]); repeatable",
    )
    parser.add_argument(
        "--state-dir", type=Path, help="state directory (default: the file's state_dir)"
    )
    parser.add_argument(
        "--metrics-file", type=Path, help="metrics file (default: <state-dir>/metrics.jsonl)"
    )
    parser.add_argument("bags", nargs="+", type=Path, metavar="BAG", help="trial bags, in order")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit code."""
    args = _parser().parse_args(argv)
    # Every hilc entry point isolates DDS, even one that never starts it: a library it
    # imports might, and the environment is inherited by anything it spawns.
    configure_ros_network()
    from hilc_ros.bag import BagError
    from hilc_ros.learner import LearnerParams, LearnerSession

    try:
        params = ParameterFile.read(args.config).node(names.LEARNER)
        for text in args.overrides:
            set_dotted(params, *parse_override(text))
        if args.state_dir is not None:
            params["state_dir"] = str(args.state_dir)
            if args.metrics_file is None:
                params["metrics_file"] = ""
        if args.metrics_file is not None:
            params["metrics_file"] = str(args.metrics_file)
        common, learner_params = node_config(params, LearnerParams, names.LEARNER)
        session = LearnerSession(common, learner_params, log=lambda text: print(text))
    except ConfigError as exc:
        return fail("learner_replay", "invalid configuration", exc)
    try:
        for bag in args.bags:
            if session.already_processed(bag):
                print(f"{bag}: already learned from; skipped")
                continue
            awaited = session.next_trial_id
            try:
                step = session.process(bag)
            except (BagError, ValueError, OSError) as exc:
                print(
                    f"learner_replay: {bag}: {exc} (state unchanged: still awaiting trial "
                    f"{awaited}, in {session.state_dir})",
                    file=sys.stderr,
                )
                return EXIT_FAILURE
            print(f"{step.metrics.line()}  [{bag}]", flush=True)
        print(f"state: {session.state_dir} (awaiting trial {session.next_trial_id})")
        print(f"metrics: {session.metrics_file}")
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
