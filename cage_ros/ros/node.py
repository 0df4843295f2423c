"""
``cage_node``: the live caging monitor and the ``~/check_cage`` service.

A thin ROS shell: it declares the parameters, subscribes, serves and publishes, and forwards
everything else into the ROS-free :class:`cage_ros.monitor.core.CageMonitor` (as tf2_ros's
``TransformListener`` forwards into ``BufferCore``).  The rules of what is accepted and
refused are stated once, in :mod:`cage_ros.monitor.intake`; the scheduling (quick answer,
then refinement), the result cache and the statistics are the monitor's
(:mod:`cage_ros.monitor.core`); the parameters are :data:`cage_ros.monitor.params.PARAMETERS`.
Messages are converted at the edges (:mod:`cage_ros.ros.ros_convert`).

Threads
-------
* The executor (a ``MultiThreadedExecutor``) runs the intake (``joint_states``, the
  diagnostics timer) in one mutually exclusive callback group and the service in a
  reentrant group, so a long query never delays the intake.  ``~/object_pose`` has a group
  of its own (a pose in another frame may wait for tf2); ``~/object`` and ``~/object_mesh``
  run in the node's default group with the parameter services, so an object from a topic
  and a parameter change never build a configuration at the same time.
* The monitor's worker thread keeps the verdict current; service calls compute in daemon
  threads that the executor thread which took the call waits for.  The executor has enough
  threads for ``max_queued_queries`` calls plus the intake.

Failure policy
--------------
No input can crash the node or corrupt its state.  Every entry point validates and refuses
with a reason (a throttled warning and a counter on ``/diagnostics`` for topics,
``success=false`` + ``message`` for the service, ``SetParametersResult.reason`` for
parameters), keeping the previous good state.  Every ROS callback catches what it does not
expect (counted as an internal error), so no exception reaches the executor.  A service
client that goes away before its answer costs nothing but the computation.

* **Shutdown**: SIGINT/SIGTERM (or ``rclpy.shutdown``) end the process within a second,
  even mid-computation: computations run outside the executor's threads, in daemon threads
  that are abandoned (they stop at their next progress step); waiting service calls are
  answered "the node is shutting down"; :func:`main` destroys the ROS context (the DDS
  participant leaves the graph), gives the engine's worker processes
  :data:`WORKER_GRACE_S` to finish their chunk, then terminates them, freezes the garbage
  collector (the interpreter's exit would otherwise spend most of a second collecting the
  engine's caches), and a last-resort watchdog ends the process if the interpreter's own
  exit hangs (:func:`_exit_watchdog`).
"""

from __future__ import annotations

import gc
import multiprocessing
import os
import sys
import threading
import time

from cage_ros_interfaces.msg import CageVerdict
from cage_ros_interfaces.srv import CheckCage
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
import rclpy
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    qos_profile_sensor_data,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.time import Time as RosTime
from sensor_msgs.msg import JointState
from shape_msgs.msg import Mesh, SolidPrimitive
from std_msgs.msg import String, UInt32
from visualization_msgs.msg import MarkerArray

from .ros_convert import (
    apply_transform,
    build_markers,
    mesh_from_msg,
    mesh_notes,
    ns_to_stamp,
    object_from_msg,
    pose_to_arrays,
    transform_to_arrays,
    unknown_verdict,
    verdict_to_msg,
)
from ..engine import parallel
from ..engine.objects import ShapeError
from ..monitor.core import CageMonitor, exc_text, Outputs, Request, Stats
from ..monitor.intake import check_stamp, IntakeError, pose_in_base, Refusal, shown
from ..monitor.params import (
    build_config,
    ConfigError,
    NodeConfig,
    PARAMETER_NAMES,
    PARAMETERS,
    ParamSpec,
)

# a full ROS install has tf2_ros; the PyPI wheels do not (poses must then be in the base frame)
try:
    import tf2_ros
except ImportError:
    tf2_ros = None

__all__ = ['CageNode', 'ConfigError', 'NodeConfig', 'PARAMETERS', 'PARAMETER_NAMES',
           'build_config',
           'main', 'make_executor']

NODE_NAME = 'cage_node'

#: joint_states: the sensor-data profile (best effort, keep last 5) accepts both reliable
#: publishers (joint_state_broadcaster, joint_state_publisher) and best-effort ones.
JOINT_STATES_QOS = qos_profile_sensor_data
#: ~/object_pose: a stream of poses (a tracker); best effort accepts both kinds of publisher.
OBJECT_POSE_QOS = qos_profile_sensor_data
#: ~/object, ~/object_mesh: the object is a state, not a stream (like robot_description):
#: reliable (a mesh is one large message, none may be lost) and transient local, so that the
#: node gets the object a perception node published before the node started or restarted.
#: Publishers must offer reliable + transient local: a volatile publisher is incompatible
#: (rclpy warns "offering incompatible QoS" and no message arrives).
OBJECT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: ~/verdict, ~/free_components, ~/markers: latest state — a late subscriber gets it at once.
LATEST_STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                              reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: /diagnostics: as diagnostic_updater publishes it.
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
#: robot_description: as robot_state_publisher publishes it (reliable, transient local, depth 1)
ROBOT_DESCRIPTION_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                                   reliability=ReliabilityPolicy.RELIABLE,
                                   durability=DurabilityPolicy.TRANSIENT_LOCAL)

#: destroy_node() waits at most this long (s) for the monitor worker (a daemon) to stop
STOP_JOIN_S = 2.0
#: GIL switch interval of the node's process (s; Python's default is 0.005)
GIL_SWITCH_INTERVAL = 0.0005

_PARAMETER_TYPES = {'string': ParameterType.PARAMETER_STRING,
                    'double': ParameterType.PARAMETER_DOUBLE,
                    'integer': ParameterType.PARAMETER_INTEGER,
                    'bool': ParameterType.PARAMETER_BOOL,
                    'double_array': ParameterType.PARAMETER_DOUBLE_ARRAY}
_DIAGNOSTIC_LEVELS = {'OK': DiagnosticStatus.OK, 'WARN': DiagnosticStatus.WARN,
                      'ERROR': DiagnosticStatus.ERROR}


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """Return the ``ParameterDescriptor`` of one entry of the parameter table."""
    d = ParameterDescriptor(
        name=spec.name,
        type=_PARAMETER_TYPES[spec.type],
        read_only=spec.read_only,
        description=spec.description + (f' [{spec.unit}]' if spec.unit else ''),
        additional_constraints=spec.constraints,
    )
    if spec.float_range is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(spec.float_range[0]),
                                                     to_value=float(spec.float_range[1]),
                                                     step=0.0)]
    if spec.int_range is not None:
        d.integer_range = [IntegerRange(from_value=int(spec.int_range[0]),
                                        to_value=int(spec.int_range[1]), step=1)]
    return d


class _Publisher(Outputs):
    """The monitor's outputs as messages on ``~/verdict``, ``~/free_components``, ``~/markers``."""

    def __init__(self, node: 'CageNode'):
        self.node = node

    def verdict(self, result, config: NodeConfig, stamp_ns: int) -> None:
        self.node._publish_verdict(verdict_to_msg(result, config.base_frame,
                                                  ns_to_stamp(stamp_ns)))

    def unknown(self, detail: str, config: NodeConfig, stamp_ns: int) -> None:
        self.node._publish_verdict(unknown_verdict(detail, config.base_frame,
                                                   ns_to_stamp(stamp_ns)))

    def markers(self, result, geometry, snap) -> None:
        cfg = snap.config
        markers = build_markers(geometry, cfg.obj, snap.position, snap.orientation, result,
                                cfg.base_frame, ns_to_stamp(snap.stamp_ns),
                                max_voxels=cfg.max_marker_voxels)
        self.node._publish(self.node._markers_pub, markers)


class CageNode(Node):
    """
    The live caging monitor's ROS shell (see the module docstring).

    ``self.monitor`` is the :class:`~cage_ros.monitor.core.CageMonitor` it forwards to.
    """

    def __init__(self, node_name: str = NODE_NAME, tf_buffer=None, **kwargs):
        """
        ``tf_buffer``.

        What transforms poses in other frames — anything with tf2_ros
        ``Buffer.lookup_transform(target_frame, source_frame, time, timeout)``; default: a
        ``tf2_ros.Buffer`` filled by a ``TransformListener`` when tf2_ros is installed, else none
        (poses in other frames are refused).
        """
        super().__init__(node_name, **kwargs)
        # The computation runs in a thread of this process; a short GIL switch interval lets
        # the executor's threads take joint states in between its Python steps.
        sys.setswitchinterval(min(sys.getswitchinterval(), GIL_SWITCH_INTERVAL))
        for spec in PARAMETERS:
            self.declare_parameter(spec.name, spec.default, descriptor(spec))
        try:
            config = build_config(
                {name: self.get_parameter(name).value for name in PARAMETER_NAMES}
            )
        except ConfigError as exc:
            self.get_logger().fatal(f'cannot start: {exc}')
            self.destroy_node()
            raise
        self.monitor = CageMonitor(config, _Publisher(self), self.get_logger(),
                                   clock_ns=lambda: self.get_clock().now().nanoseconds)
        self._tf_buffer = tf_buffer
        self._tf_listener = None
        if tf_buffer is None and tf2_ros is not None:
            self._tf_buffer = tf2_ros.Buffer()
            self._tf_listener = tf2_ros.TransformListener(self._tf_buffer, self)

        self._intake_group = MutuallyExclusiveCallbackGroup()
        self._service_group = ReentrantCallbackGroup()
        self._verdict_pub = self.create_publisher(CageVerdict, '~/verdict', LATEST_STATE_QOS)
        self._components_pub = self.create_publisher(UInt32, '~/free_components', LATEST_STATE_QOS)
        self._markers_pub = self.create_publisher(MarkerArray, '~/markers', LATEST_STATE_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        self.create_subscription(JointState, 'joint_states', self._on_joint_state,
                                 JOINT_STATES_QOS, callback_group=self._intake_group)
        # a pose in another frame may wait up to transform_timeout for tf2: not in the intake
        self.create_subscription(PoseStamped, '~/object_pose', self._on_object_pose,
                                 OBJECT_POSE_QOS, callback_group=MutuallyExclusiveCallbackGroup())
        # the node's default group, which also serves the parameter services: an object from a
        # topic and a parameter change never build a configuration at the same time
        self.create_subscription(SolidPrimitive, '~/object', self._on_object, OBJECT_QOS)
        self.create_subscription(Mesh, '~/object_mesh', self._on_object_mesh, OBJECT_QOS)
        self._description_status = ''  # '' or why the last robot_description message was refused
        if config.subscribe_robot_description:  # default group: serialised with parameters
            self.create_subscription(String, 'robot_description', self._on_robot_description,
                                     ROBOT_DESCRIPTION_QOS)
        self.create_service(CheckCage, '~/check_cage', self._on_check_cage,
                            callback_group=self._service_group)
        self.create_timer(config.diagnostics_period, self._publish_diagnostics,
                          callback_group=self._intake_group)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._publish_verdict(unknown_verdict(
            'waiting for joint_states', config.base_frame, self.get_clock().now().to_msg()))
        self.monitor.start()
        self._worker = self.monitor.worker
        cfg = config
        self.get_logger().info(
            f'monitoring hand {cfg.hand.name!r} ({len(cfg.hand.joint_names)} joints, frame '
            f'{cfg.base_frame!r}), object {cfg.obj.source}, grid {cfg.grid.voxel_size:g} m x '
            f'{cfg.grid.orientations} orientations, {cfg.mode} mode')

    # ------------------------------------------------------------------ the monitor's state

    @property
    def config(self) -> NodeConfig:
        return self.monitor.config

    def executor_threads(self) -> int:
        """Threads an executor needs so that queued service calls never starve the intake."""
        return self.monitor.config.max_queued_queries + 3

    def joint_positions(self) -> dict[str, float]:
        """Return the merged joint positions received so far (hand joints only), a copy."""
        return self.monitor.joint_positions()

    def stats(self) -> Stats:
        """Counters and the last computation's figures, a copy."""
        return self.monitor.stats()

    def object_pose(self):
        """Return the monitored object's ``(position, orientation)`` in the base frame, copies."""
        return self.monitor.object_pose()

    def latest_stamp_ns(self) -> int:
        """Stamp (ns) of the newest joint state accepted (0 before any)."""
        return self.monitor.latest_stamp_ns()

    def stop(self) -> None:
        """
        Abandon running computations and stop the monitor worker (idempotent, any thread).

        Waiting service calls are answered "the node is shutting down" at once; a running
        computation ends at its next progress step (it runs in a daemon thread).
        """
        monitor = getattr(self, 'monitor', None)
        if monitor is not None:
            monitor.stop()

    def destroy_node(self, join_timeout: float = STOP_JOIN_S):
        """:meth:`stop`, wait up to ``join_timeout`` s for the monitor worker, then destroy."""
        self.stop()
        monitor = getattr(self, 'monitor', None)
        if monitor is not None:
            monitor.join(join_timeout)
        return super().destroy_node()

    def _guard(self, where: str, fn, *args) -> None:
        """
        ``fn(*args)``.

        An exception (a bug) is counted and logged, never reaches the executor.
        """
        try:
            fn(*args)
        except Exception as exc:
            self.monitor.internal_error(where, exc)

    # ------------------------------------------------------------------ parameters

    def _on_set_parameters(self, params) -> SetParametersResult:
        """Validate a parameter change by building the whole new configuration."""
        changed = {p.name: p.value for p in params if p.name in PARAMETER_NAMES}
        if not changed:
            return SetParametersResult(successful=True)
        reason = self.monitor.change_parameters(changed)
        return SetParametersResult(successful=reason is None, reason=reason or '')

    def _on_robot_description(self, msg: String) -> None:
        """
        Make a new description on the robot_description topic the robot_description parameter.

        It is validated like any change: a bad one is refused and the old hand kept.
        """
        self._guard('robot_description callback', self._take_robot_description, msg)

    def _take_robot_description(self, msg: String) -> None:
        if msg.data == self.config.values['robot_description']:
            return
        result = self.set_parameters([Parameter('robot_description', Parameter.Type.STRING,
                                                msg.data)])[0]
        self._description_status = '' if result.successful else f'refused: {result.reason}'
        if result.successful:
            self.get_logger().info('robot_description: now monitoring hand '
                                   f'{self.config.hand.name!r}')

    # ------------------------------------------------------------------ intake

    def _on_joint_state(self, msg: JointState) -> None:
        self._guard('joint_states callback', self.take_joint_state, msg)

    def take_joint_state(self, msg: JointState) -> tuple[str, str]:
        """Forward one ``joint_states`` message (:meth:`CageMonitor.take_joint_state`)."""
        return self.monitor.take_joint_state(msg.name, msg.position, msg.velocity, msg.effort,
                                             msg.header.stamp)

    def _on_object_pose(self, msg: PoseStamped) -> None:
        self._guard('~/object_pose callback', self.take_object_pose, msg)

    def take_object_pose(self, msg: PoseStamped) -> tuple[str, str]:
        """Forward one ``~/object_pose`` message (:meth:`CageMonitor.take_object_pose`)."""
        return self.monitor.take_object_pose(
            lambda cfg: self._pose_in_base(msg, cfg, '~/object_pose')
        )

    def _on_object(self, msg: SolidPrimitive) -> None:
        self._guard('~/object callback', self.take_object, msg)

    def _on_object_mesh(self, msg: Mesh) -> None:
        self._guard('~/object_mesh callback', self.take_object, msg)

    def take_object(self, msg) -> tuple[str, str]:
        """
        Forward an object message as the monitored object.

        Forward ``msg`` (``shape_msgs/SolidPrimitive`` from ``~/object`` or ``shape_msgs/Mesh``
        from ``~/object_mesh``) as the monitored object (:meth:`CageMonitor.take_object`).
        """
        if isinstance(msg, Mesh):
            def convert():
                obj, report, key = mesh_from_msg(msg, '~/object_mesh')
                return obj, key, mesh_notes(report, '~/object_mesh')
            return self.monitor.take_object(convert, '~/object_mesh')

        def convert_primitive():
            obj = object_from_msg(msg)
            return obj, ('primitive', obj.kind, tuple(obj.dimensions)), ''
        return self.monitor.take_object(convert_primitive, '~/object')

    def _pose_in_base(self, msg: PoseStamped, cfg: NodeConfig, what: str):
        """
        Return the pose of ``msg`` in the base frame; raises :class:`Refusal`.

        Return the pose of ``msg`` in the base frame (:func:`cage_ros.monitor.intake.pose_in_base`,
        transformed with tf2 from another frame); raises :class:`Refusal`.
        """
        def transform(position, orientation):
            return self._transform_to_base(msg, position, orientation, cfg, what)

        return pose_in_base(msg.header.frame_id, *pose_to_arrays(msg.pose), cfg.base_frame, what,
                            None if self._tf_buffer is None else transform)

    def _transform_to_base(self, msg: PoseStamped, position, orientation, cfg: NodeConfig,
                           what: str):
        """
        ``(position, orientation)`` given in ``msg.header.frame_id``, in the base frame.

        The tf2 transform at ``header.stamp`` (0: the latest), waited for up to
        ``transform_timeout``.
        """
        frame = msg.header.frame_id
        try:
            stamp_ns = check_stamp(msg.header.stamp, f'{what}: header.stamp')
        except IntakeError as exc:
            raise Refusal(str(exc)) from None
        timeout = cfg.transform_timeout
        try:
            tf = self._tf_buffer.lookup_transform(
                cfg.base_frame, frame,
                RosTime(nanoseconds=stamp_ns, clock_type=self.get_clock().clock_type),
                Duration(seconds=timeout))
            return apply_transform(*transform_to_arrays(tf.transform), position, orientation)
        except Exception as exc:  # noqa: BLE001 - tf2's TransformException and kin, bad transform
            raise Refusal(
                f'{what}: cannot transform the pose from {shown(frame)} into the base '
                'frame '
                f'{cfg.base_frame!r} (waited up to {timeout:g} s): '
                f'{exc_text(exc)}'
            ) from None

    # ------------------------------------------------------------------ outputs

    def _publish(self, publisher, msg) -> None:
        if self.monitor.stopping or not self.context.ok():
            return
        try:
            publisher.publish(msg)
        except Exception as exc:  # the context may be shutting down under us
            if not self.monitor.stopping and self.context.ok():
                self.get_logger().error(f'publish failed: {exc!r}')

    def _publish_verdict(self, msg: CageVerdict) -> None:
        self._publish(self._verdict_pub, msg)
        self._publish(self._components_pub, UInt32(data=int(msg.free_components)))

    def _publish_diagnostics(self) -> None:
        self._guard('diagnostics', lambda: self._publish(self._diag_pub, self.diagnostics()))

    def diagnostics(self) -> DiagnosticArray:
        """Return the ``/diagnostics`` message of this moment (see the README)."""
        level, message, values = self.monitor.diagnostics(self._description_status)
        status = DiagnosticStatus(name=f'{self.get_name()}: caging monitor',
                                  hardware_id=self.config.hand.name,
                                  level=_DIAGNOSTIC_LEVELS[level], message=message)
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        return msg

    # ------------------------------------------------------------------ the service

    def answer(self, request: CheckCage.Request) -> CheckCage.Response:
        """Answer one ``~/check_cage`` request in this thread (what the service does)."""
        return self._on_check_cage(request, CheckCage.Response())

    def _on_check_cage(self, request: CheckCage.Request, response: CheckCage.Response):
        answer = self.monitor.answer(lambda cfg: self._request(request, cfg))
        response.success = answer.success
        response.message = answer.message
        if answer.success:
            q = answer.query
            stamp = q.stamp if q.stamp is not None else ns_to_stamp(q.stamp_ns)
            response.verdict = verdict_to_msg(answer.result, answer.config.base_frame, stamp)
        else:
            response.verdict = unknown_verdict(answer.message, answer.config.base_frame)
        return response

    def _request(self, req: CheckCage.Request, cfg: NodeConfig) -> Request:
        """
        Return a monitor request from the message; raises :class:`Refusal`.

        Return a :class:`~cage_ros.monitor.core.Request` from the message (the pose transformed
        into the base frame first); raises :class:`Refusal`.
        """
        position, orientation = self._pose_in_base(req.object_pose, cfg, 'object_pose')
        js = req.joint_state

        def mesh_object():
            try:
                obj, report, key = mesh_from_msg(req.object_mesh, 'object_mesh')
            except ShapeError as exc:
                raise Refusal(str(exc)) from None
            return obj, key, mesh_notes(report, 'object_mesh')

        def primitive_object():
            try:
                obj = object_from_msg(req.object)
            except ShapeError as exc:
                raise Refusal(f'object: {exc}') from None
            return obj, ('primitive', obj.kind, tuple(obj.dimensions)), ''

        make_object = (mesh_object if len(req.object_mesh.triangles)
                       else primitive_object if req.object.type != 0 else None)
        no_triangles = len(req.object_mesh.vertices) if not len(req.object_mesh.triangles) else 0
        return Request(position, orientation, names=js.name, positions=js.position,
                       velocity=js.velocity, effort=js.effort, stamp=js.header.stamp,
                       make_object=make_object, orientation_samples=int(req.orientation_samples),
                       voxel_size=float(req.voxel_size), nominal=bool(req.nominal),
                       mesh_vertices_without_triangles=no_triangles)


# =============================================================================== main


def make_executor(node: CageNode) -> MultiThreadedExecutor:
    """
    Return a ``MultiThreadedExecutor`` with enough threads for ``node``.

    (see :meth:`executor_threads`).
    """
    executor = MultiThreadedExecutor(num_threads=node.executor_threads(), context=node.context)
    executor.add_node(node)
    return executor


#: at the end of the process: how long the engine's workers may take to finish their chunk (s)
WORKER_GRACE_S = 0.25
#: at the end of the process: how long main() waits for the monitor worker (s); a running
#: computation stops only at its next progress step, and it runs in a daemon thread
STOP_JOIN_AT_EXIT_S = 0.05
#: at the end of the process: the interpreter's own exit may take this long (s) before
#: os._exit ends it (see :func:`_exit_watchdog`)
EXIT_WATCHDOG_S = 0.5


def stop_engine_workers(grace: float = WORKER_GRACE_S) -> int:
    """
    End the engine's worker processes.

    Each may finish its running chunk within ``grace`` seconds, then it is terminated. Returns how
    many had to be terminated.

    (``parallel.shutdown`` alone cancels the queued chunks but the interpreter's exit waits
    for the running ones — seconds on a fine grid.)  Only for the end of the process:
    computations still using the pool fail or fall back to this process.
    """
    from multiprocessing.connection import wait

    # Abandoned computations that lose their pool finish in this process; this keeps them
    # (and anything else) from starting a new pool while the interpreter exits
    # (CAGE_ROS_WORKERS=1 disables the pool, see cage_ros.engine.parallel).
    os.environ['CAGE_ROS_WORKERS'] = '1'
    parallel.shutdown(wait=False)
    children = multiprocessing.active_children()  # the pool's workers: the node starts no others
    deadline = time.monotonic() + grace
    pending = {p.sentinel: p for p in children}
    while pending and time.monotonic() < deadline:  # a worker's sentinel is ready once it ended
        for ready in wait(list(pending), timeout=max(0.0, deadline - time.monotonic())):
            pending.pop(ready, None)
    for proc in pending.values():
        proc.terminate()
    return len(pending)


def _exit_watchdog(status: int, delay: float = EXIT_WATCHDOG_S) -> None:
    """
    End the process with ``status`` if the interpreter's exit still runs ``delay`` s from now.

    The exit joins the worker pool's manager thread, which can block for good when a worker
    was terminated while it was sending a result (a partial message in the pipe); everything
    that matters (ROS, the workers) has been shut down by then.  A daemon thread: when the
    exit goes well, it simply ends with the process.
    """
    def run():
        time.sleep(delay)
        try:
            sys.stderr.write(f"cage_node: the interpreter's exit did not finish within {delay:g} "
                             's '
                             '(an engine worker ended mid-message?); ending the process now\n')
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(status)

    threading.Thread(target=run, name='cage_exit_watchdog', daemon=True).start()


def _exit_now(status: int) -> None:
    """
    Run the ``atexit`` handlers, flush, and end the process with ``status`` at once.

    For the end of :func:`main` after an engine worker was terminated mid-chunk: the
    interpreter's own exit would then wait for the worker pool's manager thread, which can
    block for good (a partial message in the pipe), until :func:`_exit_watchdog` ends it
    half a second later.  ROS and the workers are shut down by then; nothing else waits.
    """
    import atexit

    try:
        atexit._run_exitfuncs()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:  # noqa: BLE001 - a closed pipe: nothing left to say
                pass
        os._exit(status)


def _leave_graph() -> None:
    """
    Destroy the default context now (after ``rclpy.try_shutdown``).

    Its DDS participant leaves the graph at once, so that peers drop the node without waiting for
    it to time out, and nothing of ROS is left for the interpreter's exit (see :func:`main`).
    """
    try:
        rclpy.get_default_context().destroy()
    except Exception:  # noqa: BLE001 - never initialised, or already gone: nothing to leave
        pass


def _warm_up() -> None:
    try:
        parallel.warm_up()
    except Exception:  # noqa: BLE001 - stopped while starting (a signal right after start-up)
        pass  # the pool starts again on first use, or the process is ending anyway


def main(args=None) -> int:
    """``cage_node``: spin until SIGINT/SIGTERM or shutdown; exit 2 for bad parameters."""
    rclpy.init(args=sys.argv if args is None else args)
    node = None
    executor = None
    warm = None
    status = 0
    try:
        node = CageNode()
        # start the engine's worker processes now, not on the first query
        warm = threading.Thread(target=_warm_up, name='cage_warm_up', daemon=True)
        warm.start()
        executor = make_executor(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ConfigError as exc:
        print(f'cage_node: {exc}', file=sys.stderr)
        status = 2
    except Exception:
        # A signal shuts the context down while the executor builds its wait set: rclpy then
        # raises RCLError ("the given context is not valid") instead of returning.  That is
        # the requested shutdown, not a failure.
        if rclpy.ok():
            status = 1
            raise
    finally:
        if node is not None:
            node.stop()  # waiting service calls return at once, computations are abandoned
        if executor is not None:
            executor.shutdown(timeout_sec=0.5)
        if node is not None:  # the monitor, if computing, is abandoned (a daemon thread)
            node.destroy_node(join_timeout=STOP_JOIN_AT_EXIT_S)
        rclpy.try_shutdown()
        _leave_graph()
        if warm is not None:  # a signal right after start-up: let the pool finish starting
            warm.join(timeout=2 * WORKER_GRACE_S)
        terminated = stop_engine_workers()
        # The interpreter's exit runs several full garbage collections over every object
        # left (the hand, grids and caches: 0.4-1.6 s of an idle node's 0.5-1.7 s exit here);
        # nothing is left to clean up that needs them, so they are skipped.
        gc.freeze()
        # a clean exit needs no watchdog when no worker was killed mid-chunk, but costs
        # nothing: the thread ends with the process
        _exit_watchdog(status, EXIT_WATCHDOG_S if terminated else 2 * EXIT_WATCHDOG_S)
        if terminated:
            _exit_now(status)
    return status


if __name__ == '__main__':
    raise SystemExit(main())
