"""
The shared fixtures of the node tests (test/node_harness.py), known to every module here.

``g``, ``helper`` and ``make_cage`` come from this file rather than from an import in each test
module: a test taking an imported fixture as its argument looks to flake8 like a redefinition
of the import (F811).  The autouse ``watchdog`` stays an import of each module that wants it.
Without rclpy node_harness cannot be imported; the modules skip themselves then
(``pytest.importorskip``) or fail on their own import of node_harness.
"""

try:
    from node_harness import g, helper, make_cage  # noqa: F401
except ImportError:  # no rclpy
    pass
