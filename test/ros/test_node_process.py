"""
cage_node as its own process, as a user starts it, talked to over DDS on localhost.

The console script ``cage_node`` (what ``ros2 run cage_ros cage_node`` starts on a full
install) runs with ``--ros-args`` parameters; this process publishes joint_states like
joint_state_publisher (reliable), reads the latched verdict, calls the service, sets a
parameter through the node's parameter service, and stops the node with SIGINT.
"""

from __future__ import annotations

import signal
import subprocess
import time

from node_harness import (  # noqa: F401 (watchdog: an autouse fixture)
    CLOSED,
    graph,
    joint_state,
    kill_process_group,
    node_command,
    OPEN,
    Recorder,
    reliable,
    start_process,
    wait_until,
    watchdog,
)
import pytest

pytest.importorskip('rclpy')
from cage_ros.ros.node import LATEST_STATE_QOS  # noqa: E402, I100
from cage_ros.ros.ros_convert import stamp_to_ns  # noqa: E402
from cage_ros_interfaces.msg import CageVerdict  # noqa: E402
from cage_ros_interfaces.srv import CheckCage  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402


def start_node(*params: str) -> subprocess.Popen:
    """
    ``cage_node`` in a process group of its own.

    (so that a failed test can end it and the engine's worker processes together).
    """
    return start_process(node_command(*params))


def stop(proc: subprocess.Popen, sig=signal.SIGINT,
         timeout: float = 10.0) -> tuple[int, str, float]:
    t0 = time.monotonic()
    proc.send_signal(sig)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        out = kill_process_group(proc)
        raise AssertionError(f'cage_node did not exit within {timeout} s of {sig!r}:\n{out}')
    return proc.returncode, out, time.monotonic() - t0


def test_node_process_over_dds():
    proc = start_node('voxel_size:=0.002', 'orientation_samples:=576')
    try:
        with graph() as g:
            h = g.helper('process_test_client')
            verdicts = Recorder(h, CageVerdict, '/cage_node/verdict', LATEST_STATE_QOS)
            verdicts.wait_for(lambda ms: ms, 30, "the node's latched first verdict (is it up?)")
            assert verdicts.messages[0].verdict == CageVerdict.UNKNOWN
            pub = h.create_publisher(JointState, '/joint_states', reliable())
            wait_until(lambda: pub.get_subscription_count() >= 1, 10,
                       'cage_node to subscribe to /joint_states')
            # joint_states is best effort: a message sent while the match is still settling
            # may be dropped, so the (identical) state is sent again until it is answered
            state = joint_state(CLOSED, 7_000_000_000)

            def answered(ms):
                hits = [m for m in ms if stamp_to_ns(m.header.stamp) == 7_000_000_000]
                if not hits:
                    pub.publish(state)
                return hits

            v = verdicts.wait_for(answered, 30, 'the verdict for the published closed posture')[-1]
            assert v.verdict == CageVerdict.CAGED and v.free_components == 2, v.detail

            client = h.create_client(CheckCage, '/cage_node/check_cage')
            assert client.wait_for_service(timeout_sec=10)
            req = CheckCage.Request()
            req.object_pose.pose.position.z = 0.015
            req.nominal = True
            req.joint_state = joint_state(OPEN)
            t0 = time.monotonic()
            future = client.call_async(req)
            wait_until(future.done, 30, 'the what-if answer')
            latency = time.monotonic() - t0
            r = future.result()
            assert r.success and r.verdict.verdict == CageVerdict.ESCAPES, r.message
            print(f'\nwhat-if query over DDS (576 orientations, 2 mm voxels): {latency:.2f} s')

            # parameters over the node's parameter services: refused with the reason, then accepted
            from rclpy.parameter_client import AsyncParameterClient

            params = AsyncParameterClient(h, 'cage_node')
            assert params.wait_for_services(timeout_sec=10)
            fut = params.set_parameters([Parameter('orientation_samples', value=100)])
            wait_until(fut.done, 10, 'the parameter service')
            result = fut.result().results[0]
            assert not result.successful and 'orientation_samples must be one of' in result.reason
            fut = params.set_parameters([Parameter('voxel_size', value=0.003)])
            wait_until(fut.done, 10, 'the parameter service')
            assert fut.result().results[0].successful
            verdicts.wait_for(lambda ms: abs(ms[-1].voxel_size - 0.003) < 1e-12, 30,
                              'a verdict recomputed at the new voxel size')
        code, out, took = stop(proc)
        assert code == 0, f'cage_node exit status {code}:\n{out}'
        assert took < 5.0, f'cage_node took {took:.1f} s to stop'
        assert 'Traceback' not in out, out
    finally:
        if proc.poll() is None:
            kill_process_group(proc)


def test_node_process_refuses_bad_startup_parameters():
    proc = start_node('orientation_samples:=100')
    try:
        out, _ = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        out = kill_process_group(proc)
    assert proc.returncode == 2, out
    assert 'orientation_samples must be one of 72, 576, 4608, 36864, got 100' in out
    assert 'Traceback' not in out, out
