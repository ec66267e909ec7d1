"""Network isolation for every hilc process that may start DDS (no ROS import here).

DDS discovery multicasts on every interface by default. hilc keeps discovery on the
loopback interface unless the user asked otherwise, and lets test sessions pick their own
``ROS_DOMAIN_ID`` so that parallel runs do not cross-talk.

This module only edits environment variables; it imports nothing from ROS, so it can be
called before ``rclpy`` is imported (the variables are read when the rmw context starts).

Multi-host use: export ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` (and, if needed,
``ROS_STATIC_PEERS``) before starting the nodes; hilc never overrides a value the user set.
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping

DISCOVERY_RANGE_VAR = "ROS_AUTOMATIC_DISCOVERY_RANGE"
DOMAIN_ID_VAR = "ROS_DOMAIN_ID"
#: Domain IDs hilc uses for tests: above 101 the RTPS ports collide with Linux's
#: ephemeral port range.
TEST_DOMAIN_IDS = range(1, 102)
#: The variables besides the domain that decide where DDS discovers and sends: a test or
#: lab that sets up its own network removes them from its processes' environment.
DISCOVERY_VARS = (
    DISCOVERY_RANGE_VAR,
    "ROS_LOCALHOST_ONLY",
    "ROS_STATIC_PEERS",
    "FASTRTPS_DEFAULT_PROFILES_FILE",
    "FASTDDS_DEFAULT_PROFILES_FILE",
    "RMW_FASTRTPS_USE_QOS_FROM_XML",
    "ROS_DISCOVERY_SERVER",
    "RMW_IMPLEMENTATION",
)


def configure_ros_network(
    domain_id: int | None = None,
    env: MutableMapping[str, str] | None = None,
) -> MutableMapping[str, str]:
    """Keep DDS discovery on localhost unless the user chose otherwise.

    Parameters
    ----------
    domain_id
        If given, ``ROS_DOMAIN_ID`` is set to it (tests do this, users normally do not).
        Must be in ``TEST_DOMAIN_IDS`` (1..101).
    env
        The environment to edit; ``os.environ`` by default. Pass a copy to prepare the
        environment of a child process.

    Returns
    -------
    MutableMapping[str, str]
        The edited environment (``env`` itself).
    """
    target: MutableMapping[str, str] = os.environ if env is None else env
    if not target.get(DISCOVERY_RANGE_VAR):
        target[DISCOVERY_RANGE_VAR] = "LOCALHOST"
    if domain_id is not None:
        if domain_id not in TEST_DOMAIN_IDS:
            raise ValueError(
                f"ROS_DOMAIN_ID: expected an integer in 1..101 (higher IDs collide with "
                f"Linux's ephemeral ports), got {domain_id!r}"
            )
        target[DOMAIN_ID_VAR] = str(domain_id)
    return target


def session_domain_id(seed: int | None = None) -> int:
    """A domain ID in 1..101 derived from ``seed`` (the process ID by default).

    Parallel test sessions have different process IDs, so they land on different domains
    with high probability; a session that needs certainty passes its own seed.
    """
    value = os.getpid() if seed is None else seed
    return TEST_DOMAIN_IDS[value % len(TEST_DOMAIN_IDS)]
