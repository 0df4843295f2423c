"""Test-wide safety settings, applied when pytest imports this file (before any test).

`make test` already runs with scripts/env.sh and a private ROS_DOMAIN_ID; these lines make
plain `pytest` (or `.venv/bin/python -m pytest`) just as safe: DDS discovery stays on this
machine and the tests use a DDS domain of their own, so parallel runs do not hear each other.
Child processes started by tests inherit the settings.
"""

import os
import sys

if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "OFF":
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
# 1..100: Linux keeps domain ids above ~101 clear of the ephemeral port range.
os.environ.setdefault("ROS_DOMAIN_ID", str(os.getpid() % 100 + 1))
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")

# ament_index lookups (package share directories) need the venv prefix, where `make setup`
# installs cage_ros_interfaces and registers cage_ros.
_prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
if sys.prefix not in _prefixes:
    os.environ["AMENT_PREFIX_PATH"] = os.pathsep.join([sys.prefix, *_prefixes])


def pytest_configure(config):
    # lark (used by the rosidl parsers behind the message packages) imports sre_parse.
    config.addinivalue_line("filterwarnings", "ignore:module 'sre_parse' is deprecated:DeprecationWarning")
    config.addinivalue_line("filterwarnings", "ignore:module 'sre_constants' is deprecated:DeprecationWarning")
