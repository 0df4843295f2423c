"""
Test-wide safety settings, applied when pytest imports this file (before any test).

`make test` already runs with scripts/env.sh and a private ROS_DOMAIN_ID; these lines make
plain `pytest` (or `.venv/bin/python -m pytest`) just as safe: DDS discovery stays on this
machine and the tests use a DDS domain of their own, so parallel runs do not hear each other.
Child processes started by tests inherit the settings.

Hypothesis profiles (property-based and fuzz tests): ``HYPOTHESIS_PROFILE`` selects one,
``ci`` by default —

* ``ci``: bounded and deterministic (``derandomize``), :data:`PROFILE_EXAMPLES` ``["ci"]``
  examples per property;
* ``long``: ten times as many examples, random (a new sample every run), failures kept in
  ``.hypothesis/`` and printed with their reproduction blob.

``CAGE_ROS_FUZZ_FACTOR`` (an integer >= 1, default 1) multiplies ``max_examples`` on top, in
both profiles, for the tests that take their count from the profile or from
:func:`fuzz_examples`.  ``make fuzz`` runs the fuzz tests (``test/*/test_*fuzz*.py``) with
``HYPOTHESIS_PROFILE=long CAGE_ROS_FUZZ_FACTOR=20``.  Tests that pass ``max_examples``
themselves (``@settings(max_examples=N)``) keep N unless they scale it with
:func:`fuzz_examples` or :data:`FUZZ_FACTOR`.
"""

from datetime import timedelta
import os
import sys

import pytest

if os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') != 'OFF':
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
# 1..100: Linux keeps domain ids above ~101 clear of the ephemeral port range.
os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 1))
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
# the orientation-hull cache of the tests (cage_ros.engine.orientations) goes to a folder of this
# run, not the user's ~/.cache/cage_ros
if 'CAGE_ROS_CACHE_DIR' not in os.environ:
    import tempfile

    os.environ['CAGE_ROS_CACHE_DIR'] = tempfile.mkdtemp(prefix='cage_ros_test_cache_')

# ament_index lookups (package share directories) need the venv prefix, where `make setup`
# installs cage_ros_interfaces and registers cage_ros.
_prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
if sys.prefix not in _prefixes:
    os.environ['AMENT_PREFIX_PATH'] = os.pathsep.join([sys.prefix, *_prefixes])


@pytest.hookimpl(trylast=True)  # after the plugins' own pytest_configure (markers below)
def pytest_configure(config):
    # lark (used by the rosidl parsers behind the message packages) imports sre_parse.
    config.addinivalue_line('filterwarnings',
                            "ignore:module 'sre_parse' is deprecated:DeprecationWarning")
    config.addinivalue_line('filterwarnings',
                            "ignore:module 'sre_constants' is deprecated:DeprecationWarning")
    # flake8-import-order (test_flake8.py) still imports pkg_resources
    config.addinivalue_line('filterwarnings',
                            'ignore:pkg_resources is deprecated as an API:DeprecationWarning')
    # the linter tests (test_flake8.py, test_pep257.py) are marked as in ROS 2 packages; the
    # pytest plugins of ament_lint, ament_flake8 and ament_pep257 register these markers, and
    # the lines below only where a plugin is not loaded (pytest -p no:...)
    known = {line.split(':')[0].strip() for line in config.getini('markers')}
    for name, what in (('linter', "a linter run on the package's code"),
                       ('flake8', 'flake8 with the ament settings (ament_flake8)'),
                       ('pep257', 'the docstring conventions (ament_pep257)')):
        if name not in known:
            config.addinivalue_line('markers', f'{name}: {what}')


# ----------------------------------------------------------------------------- hypothesis


def _fuzz_factor() -> int:
    raw = os.environ.get('CAGE_ROS_FUZZ_FACTOR', '').strip() or '1'
    try:
        value = int(raw)
    except ValueError:
        raise pytest.UsageError('CAGE_ROS_FUZZ_FACTOR must be an integer >= 1, got '
                                f'{raw!r}') from None
    if value < 1:
        raise pytest.UsageError(f'CAGE_ROS_FUZZ_FACTOR must be an integer >= 1, got {raw!r}')
    return value


#: the multiplier of max_examples (env CAGE_ROS_FUZZ_FACTOR, default 1)
FUZZ_FACTOR = _fuzz_factor()
#: examples per property of each profile, before FUZZ_FACTOR
PROFILE_EXAMPLES = {'ci': 100, 'long': 1000}
#: the profile in use (env HYPOTHESIS_PROFILE, default "ci")
HYPOTHESIS_PROFILE = os.environ.get('HYPOTHESIS_PROFILE', '').strip() or 'ci'
#: a single example slower than this is a failure (a hang, or a blow-up), in every profile
FUZZ_DEADLINE = timedelta(seconds=10)


def fuzz_examples(ci_examples: int) -> int:
    """
    ``max_examples`` for a property that runs ``ci_examples`` examples in the ``ci`` profile.

    Scaled as the profile is (``long``: x10) and by :data:`FUZZ_FACTOR`.
    """
    scale = PROFILE_EXAMPLES.get(HYPOTHESIS_PROFILE,
                                 PROFILE_EXAMPLES['ci']) / PROFILE_EXAMPLES['ci']
    return max(1, int(ci_examples * scale) * FUZZ_FACTOR)


def _register_profiles() -> None:
    try:
        from hypothesis import HealthCheck, settings
    except ImportError:  # hypothesis is in requirements.lock; without it only its tests fail
        return
    common = {'deadline': FUZZ_DEADLINE, 'suppress_health_check': [HealthCheck.too_slow]}
    settings.register_profile('ci', max_examples=PROFILE_EXAMPLES['ci'] * FUZZ_FACTOR,
                              derandomize=True,
                              database=None, print_blob=False, **common)
    settings.register_profile('long', max_examples=PROFILE_EXAMPLES['long'] * FUZZ_FACTOR,
                              derandomize=False, print_blob=True, **common)
    if HYPOTHESIS_PROFILE not in PROFILE_EXAMPLES:
        raise pytest.UsageError('HYPOTHESIS_PROFILE must be one of '
                                f"{', '.join(PROFILE_EXAMPLES)}, "
                                f'got {HYPOTHESIS_PROFILE!r}')
    settings.load_profile(HYPOTHESIS_PROFILE)


_register_profiles()
