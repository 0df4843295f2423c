"""
Test harness for the ROS tests.

An rclpy context spinning in a background thread, recorders that wait for conditions (bounded, with
clear failure messages), and helpers that build joint states of the paper hand.

Each :class:`Graph` has its own ``rclpy.Context``, so tests do not share state; conftest.py
keeps DDS on localhost and in a private domain.
"""

from __future__ import annotations

from contextlib import contextmanager
import faulthandler
import itertools
import os
import sys
import threading
import time

from cage_ros.model.hand import Hand
import pytest
import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy

#: fast grid for tests: 2 mm voxels, 576 orientations (about 0.2 s per query here)
# The node's mechanics (intake, worker, outputs, service) are tested with the paper's
# nominal test at 2 mm: fast and deterministic.  Certified answers: test_node.py asks for them.
FAST_PARAMS = {'voxel_size': 0.002, 'orientation_samples': 576, 'mode': 'nominal'}
PAPER = Hand.paper()
PAPER_JOINTS = PAPER.joint_names
CLOSED = PAPER.default_positions()          # 50/40/40/40 degrees: cages the 0.020 m cube
OPEN = {j: 0.0 for j in PAPER_JOINTS}      # flat hand: the cube escapes
HALF = {j: 0.5 * q for j, q in CLOSED.items()}


#: a ROS test that runs longer than this is stuck: dump every thread's stack and end the run
WATCHDOG_S = 240.0
#: the fuzz tests try this many times their usual number of inputs (CAGE_ROS_FUZZ_FACTOR=20:
#: the long run)
FUZZ_FACTOR = max(1, int(os.environ.get('CAGE_ROS_FUZZ_FACTOR', '1')))


def fuzz_settings(examples: int):
    """
    Return hypothesis ``settings`` for a fuzz test of ``examples`` inputs (x :data:`FUZZ_FACTOR`).

    Other settings come from the loaded profile.
    """
    from hypothesis import HealthCheck, settings

    return settings(max_examples=examples * FUZZ_FACTOR, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow,
                                           HealthCheck.function_scoped_fixture])


def diagnostics_values(node) -> dict[str, str]:
    """Return the key/values of ``node``'s /diagnostics status, as it would publish it now."""
    (status,) = node.diagnostics().status
    return {kv.key: kv.value for kv in status.values}


@pytest.fixture(autouse=True)
def watchdog():
    """
    Turn a hang into a stack dump and an exit instead of a CI job that never ends.

    (Every wait in these tests is bounded; this guards against a deadlock in the layers
    below.)  Test modules use it with ``from node_harness import watchdog``.  Under pytest's
    output capture the dump is lost with the process; ``CAGE_ROS_WATCHDOG_FILE=path`` appends
    it to that file instead.
    """
    path = os.environ.get('CAGE_ROS_WATCHDOG_FILE')
    out = open(path, 'a') if path else sys.stderr
    if path:
        out.write(f"\n== watchdog armed for {os.environ.get('PYTEST_CURRENT_TEST', '?')} "
                  f"(pid {os.getpid()}, {time.strftime('%H:%M:%S')})\n")
        out.flush()
    faulthandler.dump_traceback_later(WATCHDOG_S, exit=True, file=out)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()
        if path:
            out.close()


def wait_until(predicate, timeout: float, what: str, poll: float = 0.01):
    """
    Poll ``predicate`` until it returns a truthy value.

    Fail with ``what`` after ``timeout`` s..
    """
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {timeout:g} s waiting for {what}')
        time.sleep(poll)


class Recorder:
    """Collects the messages of one topic; :meth:`wait_for` blocks on a condition."""

    def __init__(self, node, msg_type, topic: str, qos):
        self.messages: list = []
        self.times: list[float] = []
        self._cond = threading.Condition()
        self.sub = node.create_subscription(msg_type, topic, self._on_msg, qos)

    def _on_msg(self, msg) -> None:
        with self._cond:
            self.messages.append(msg)
            self.times.append(time.monotonic())
            self._cond.notify_all()

    def wait_for(self, predicate, timeout: float, what: str):
        """Wait until ``predicate(messages)`` is truthy; returns its value."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                value = predicate(self.messages)
                if value:
                    return value
                left = deadline - time.monotonic()
                if left <= 0:
                    last = self.messages[-1] if self.messages else None
                    raise AssertionError(f'timed out after {timeout:g} s waiting for {what}; '
                                         f'{len(self.messages)} messages, last: {last!r:.400}')
                self._cond.wait(min(left, 0.5))  # re-check now and then (predicates may act)

    def snapshot(self) -> list:
        with self._cond:
            return list(self.messages)


class Graph:
    """One rclpy context with a ``MultiThreadedExecutor`` spinning in a thread."""

    def __init__(self, threads: int = 16):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.executor = MultiThreadedExecutor(num_threads=threads, context=self.context)
        self.nodes = []
        self._thread = threading.Thread(target=self._spin, name='test_executor', daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        # spin_once in a loop, not spin(): an entity destroyed by a test while the executor
        # waits on it can make one wait raise (rclpy's InvalidHandle, say); that must not end
        # the executor thread, or every later test in the module would time out.
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.1)
            except ExternalShutdownException:
                return
            except Exception:  # noqa: BLE001 - a transient race; the next wait is clean
                if not self.context.ok():
                    return

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def cage_node(self, name: str = 'cage_node', **params):
        from cage_ros.ros.node import CageNode

        values = {**FAST_PARAMS, **params}
        overrides = [Parameter(k, value=v) for k, v in values.items()]
        return self.add(CageNode(name, context=self.context, parameter_overrides=overrides))

    def helper(self, name: str = 'test_helper'):
        return self.add(rclpy.create_node(name, context=self.context))

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=5.0)
        for node in self.nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self._thread.join(timeout=5.0)
        assert not self._thread.is_alive(), 'the executor thread did not stop'


@contextmanager
def graph(threads: int = 16):
    g = Graph(threads)
    try:
        yield g
    finally:
        g.close()


_cage_ids = itertools.count()


@pytest.fixture(scope='module')
def g():
    """One rclpy context and executor per test module (import this fixture to use it)."""
    with graph() as gr:
        yield gr


@pytest.fixture(scope='module')
def helper(g, request):
    """Return the test module's own node, for publishers, subscribers and clients."""
    return g.helper(f'{request.module.__name__}_helper')


@pytest.fixture
def make_cage(g, helper):
    """
    Return a factory of fresh :class:`Cage` nodes, each closed after the test.

    ``make_cage(**params)`` makes a fresh :class:`Cage` (a node name of its own), closed after the
    test.
    """
    made = []

    def make(**params) -> 'Cage':
        cage = Cage(g, helper, f'cage_{next(_cage_ids)}', **params)
        made.append(cage)
        return cage

    yield make
    for cage in made:
        cage.close()


def joint_state(positions: dict, stamp_ns: int = 0, extra: dict | None = None):
    """
    Return a sensor_msgs/JointState with ``positions``.

    (and ``extra`` joints of another robot).
    """
    from cage_ros.ros.ros_convert import ns_to_stamp
    from sensor_msgs.msg import JointState

    msg = JointState()
    items = list(positions.items()) + list((extra or {}).items())
    msg.name = [k for k, _ in items]
    msg.position = [float(v) for _, v in items]
    if stamp_ns:
        msg.header.stamp = ns_to_stamp(stamp_ns)
    return msg


def node_command(*params: str) -> list[str]:
    """
    Return the command line of ``cage_node`` with ``-p`` parameters.

    Return the command line of ``cage_node`` (the console script, as ``ros2 run`` starts it) with
    ``-p`` parameters.
    """
    from pathlib import Path
    import shutil

    exe = Path(sys.executable).with_name('cage_node')
    cmd = [str(exe)] if exe.exists() else ([shutil.which('cage_node')] if shutil.which('cage_node')
                                           else [sys.executable, '-m', 'cage_ros.ros.node'])
    cmd.append('--ros-args')
    for p in params:
        cmd += ['-p', p]
    return cmd


def start_process(cmd: list[str]):
    """
    Return a child process with this process's environment, DDS on localhost.

    Stdout and stderr together as text. It leads a process group of its own, so
    :func:`kill_process_group` also ends what it started (the engine's worker processes hold its
    stdout open).
    """
    import subprocess

    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=env,
                            start_new_session=True)


def kill_process_group(proc) -> str:
    """SIGKILL the process group that ``proc`` (from :func:`start_process`) leads; its output."""
    import signal
    import subprocess

    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    try:
        out, _ = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        out = '(no output: the pipe stayed open)'
    return out or ''


def reliable(depth: int = 10) -> QoSProfile:
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)


class Cage:
    """
    A ``CageNode`` in ``g`` with its own joint_states topic.

    And the helper's ends of its topics and service (all discovered before the constructor
    returns).
    """

    def __init__(self, g: Graph, helper, name: str, **params):
        from cage_ros.ros.node import CageNode, LATEST_STATE_QOS
        from cage_ros_interfaces.msg import CageVerdict
        from cage_ros_interfaces.srv import CheckCage
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import UInt32
        from visualization_msgs.msg import MarkerArray

        self.g, self.helper, self.name = g, helper, name
        self.joint_topic = f'/{name}/joint_states_in'
        values = {**FAST_PARAMS, **params}
        self.node = g.add(CageNode(name, context=g.context,
                                   parameter_overrides=[Parameter(k, value=v) for k,
                                                        v in values.items()],
                                   cli_args=['--ros-args', '-r',
                                             f'joint_states:={self.joint_topic}']))
        self.js_pub = helper.create_publisher(JointState, self.joint_topic, reliable())
        self.pose_pub = helper.create_publisher(PoseStamped, f'/{name}/object_pose', reliable())
        self.verdicts = Recorder(helper, CageVerdict, f'/{name}/verdict', LATEST_STATE_QOS)
        self.components = Recorder(helper, UInt32, f'/{name}/free_components', LATEST_STATE_QOS)
        self.markers = Recorder(helper, MarkerArray, f'/{name}/markers', LATEST_STATE_QOS)
        self.client = helper.create_client(CheckCage, f'/{name}/check_cage')
        self.Request = CheckCage.Request
        wait_until(lambda: self.js_pub.get_subscription_count() >= 1
                   and self.pose_pub.get_subscription_count() >= 1, 10, f'{name} to subscribe')
        assert self.client.wait_for_service(timeout_sec=10), f'{name}/check_cage did not appear'
        self.verdicts.wait_for(lambda ms: ms, 10, f"{name}'s latched first verdict")
        self._stamp = 1_000_000_000

    def next_stamp(self) -> int:
        self._stamp += 1_000_000
        return self._stamp

    def publish(self, positions: dict, extra: dict | None = None,
                stamp_ns: int | None = None) -> int:
        """Publish a joint state; returns its stamp (ns)."""
        stamp = self.next_stamp() if stamp_ns is None else stamp_ns
        self.js_pub.publish(joint_state(positions, stamp, extra))
        return stamp

    def publish_raw(self, msg) -> None:
        self.js_pub.publish(msg)

    def verdict_for(self, stamp_ns: int, timeout: float = 30.0):
        """Wait for the verdict computed for the joint state stamped ``stamp_ns``."""
        from cage_ros.ros.ros_convert import stamp_to_ns

        found = self.verdicts.wait_for(
            lambda ms: [m for m in ms if stamp_to_ns(m.header.stamp) == stamp_ns],
            timeout, f"{self.name}'s verdict for the joint state stamped {stamp_ns}")
        return found[-1]

    def wait_stats(self, predicate, timeout: float, what: str):
        return wait_until(lambda: predicate(self.node.stats()), timeout, f'{self.name}: {what}')

    def call(self, request=None, timeout: float = 60.0):
        future = self.client.call_async(request if request is not None else self.Request())
        wait_until(future.done, timeout, f'{self.name}/check_cage to answer')
        return future.result()

    def request(self, *, joints: dict | None = None, z: float = 0.015, nominal: bool = True,
                **fields):
        """
        Return a CheckCage request.

        The object at (0, 0, z), a what-if posture when ``joints``.
        """
        req = self.Request()
        req.object_pose.pose.position.z = z
        req.nominal = nominal
        if joints is not None:
            req.joint_state = joint_state(joints)
        for key, value in fields.items():
            setattr(req, key, value)
        return req

    def close(self) -> None:
        for ent in (self.js_pub, self.pose_pub):
            self.helper.destroy_publisher(ent)
        for rec in (self.verdicts, self.components, self.markers):
            self.helper.destroy_subscription(rec.sub)
        self.helper.destroy_client(self.client)
        self.g.executor.remove_node(self.node)
        self.g.nodes.remove(self.node)
        self.node.destroy_node()
