r"""
``cage-ros call SERVICE [YAML]``: call a ROS 2 service with a request written in YAML.

The request is written as ``ros2 service call`` takes it: YAML (flow syntax on one line, or
block syntax), field names of the request, nested messages as nested mappings, arrays as
lists; fields not given keep their defaults.  An unknown field is an error that names it
(with its path, e.g. ``object_pose.pose.positon``).  The response is printed as YAML on
standard output.  One key is the CLI's own: ``object_mesh_file: part.stl`` (with an optional
``object_mesh_scale``) reads a mesh file safely and sends it as the request's ``object_mesh``.

    cage-ros call /cage_node/check_cage \
        "{object_pose: {pose: {position: {z: 0.015}}}, nominal: true}"

The service type is taken from the graph (``--type`` names it explicitly, as
``ros2 service call`` needs: ``cage_ros_interfaces/srv/CheckCage``).

Exit status: 0 answered, 3 answered with ``success: false``, 2 bad request or arguments,
4 no such service or no answer within ``--timeout``.

(rosidl_runtime_py, which ros2cli uses for this, is not available from PyPI; the YAML →
message filling here walks ``get_fields_and_field_types()`` the same way.)
"""

from __future__ import annotations

import array
import importlib
import re
import sys
import time

import numpy as np

from ..engine.errors import CageError

DEFAULT_TYPE = 'cage_ros_interfaces/srv/CheckCage'
DEFAULT_TIMEOUT = 60.0

_INT_RANGES = {
    'octet': (0, 255), 'byte': (0, 255), 'char': (0, 255), 'uint8': (0, 255),
    'int8': (-128, 127), 'int16': (-2**15, 2**15 - 1), 'uint16': (0, 2**16 - 1),
    'int32': (-2**31, 2**31 - 1), 'uint32': (0, 2**32 - 1),
    'int64': (-2**63, 2**63 - 1), 'uint64': (0, 2**64 - 1),
}
_FLOATS = {'float', 'double', 'long double', 'float32', 'float64'}
_STRINGS = {'string', 'wstring'}
_ARRAY = re.compile(r'^(?P<elem>[^\[\]<>]+)\[(?P<n>\d*)\]$')               # double[3], int32[]
_SEQUENCE = re.compile(r'^sequence<(?P<elem>[^,<>]+)(?:,\s*(?P<n>\d+))?>$')  # sequence<T[, N]>
_BOUNDED_STRING = re.compile(r'^w?string<(?P<n>\d+)>$')


class RequestError(CageError, ValueError):
    """A YAML request that does not fit the message; the message names the field."""


#: request keys that the CLI reads itself: a mesh file (STL, OBJ, PLY, OFF, DAE, read with
#: the safe mesh reader) sent as the request's ``object_mesh``, and its units' scale to metres
MESH_FILE_KEY = 'object_mesh_file'
MESH_SCALE_KEY = 'object_mesh_scale'


def take_mesh_file(values: dict) -> tuple[dict, object | None]:
    """
    Take the mesh file keys out of ``values`` and read the file they name.

    Returns ``values`` without the keys :data:`MESH_FILE_KEY` / :data:`MESH_SCALE_KEY`, and the
    ``shape_msgs/Mesh`` of the file they name (``None`` without one).

    The file is read as the node reads its ``object_mesh`` parameter
    (:func:`cage_ros.engine.objects.read_mesh_arrays`: scaled to metres, re-centred on its bounding
    box), so the message's origin is that centre.  Raises :class:`RequestError`.
    """
    if MESH_FILE_KEY not in values:
        if MESH_SCALE_KEY in values:
            raise RequestError(f'{MESH_SCALE_KEY} is given without {MESH_FILE_KEY}')
        return values, None
    values = dict(values)
    path = values.pop(MESH_FILE_KEY)
    scale = values.pop(MESH_SCALE_KEY, 1.0)
    if 'object_mesh' in values:
        raise RequestError(f'give object_mesh or {MESH_FILE_KEY}, not both')
    if not isinstance(path, str) or not path:
        raise RequestError(f'{MESH_FILE_KEY}: expected a file name, got {path!r}')
    if isinstance(scale, bool) or not isinstance(scale,
                                                 (int, float)) or not (0 < scale < float('inf')):
        raise RequestError(f'{MESH_SCALE_KEY}: expected a finite number > 0, got {scale!r}')
    from ..engine.objects import ShapeError, read_mesh_arrays
    from .ros_convert import mesh_to_msg

    try:
        vertices, faces, _closed = read_mesh_arrays(path, float(scale))
    except ShapeError as exc:
        raise RequestError(f'{MESH_FILE_KEY}: {exc}') from None
    return values, mesh_to_msg(vertices, faces)


def _set_mesh(request, mesh) -> None:
    if mesh is None:
        return
    if 'object_mesh' not in request.get_fields_and_field_types():
        raise RequestError(f'{MESH_FILE_KEY}: the request ({_type_name(request)}) has no '
                           'object_mesh field')
    request.object_mesh = mesh


# ----------------------------------------------------------------------------- types


def import_type(name: str):
    """``'pkg/srv/Name'``, ``'pkg/msg/Name'`` or ``'pkg/Name'`` (a message) → the class."""
    parts = name.strip().split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or parts[1] not in ('msg', 'srv', 'action') or not all(parts):
        raise RequestError(f'not an interface type name: {name!r} (expected pkg/srv/Name or '
                           'pkg/msg/Name)')
    pkg, kind, cls = parts
    try:
        module = importlib.import_module(f'{pkg}.{kind}')
        return getattr(module, cls)
    except (ImportError, AttributeError):
        raise RequestError(f'unknown interface type {name!r} (is its package built and on the '
                           'path?)') from None


def _type_name(msg) -> str:
    module = type(msg).__module__.split('.')
    return f'{module[0]}/{type(msg).__name__}'


# ----------------------------------------------------------------------------- YAML → message


def parse_yaml(text: str | None):
    """Parse the request text safely (no aliases, no Python objects); empty → ``{}``."""
    from ..model.safe_yaml import load_yaml_text

    if text is None or not text.strip():
        return {}
    data = load_yaml_text(text, what='the request', error=RequestError)
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise RequestError('the request must be a YAML mapping of field names, got '
                           f'{type(data).__name__}: '
                           f'{text.strip()[:80]!r}')
    return data


def fill_message(msg, values: dict, path: str = ''):
    """
    Set the fields of ``msg`` from the mapping ``values`` (recursively); returns ``msg``.

    Raises
    ------
    RequestError : an unknown field, or a value of the wrong kind — naming the field's path.

    """
    if not isinstance(values, dict):
        raise RequestError(f"{path or 'the request'}: expected a mapping of field names "
                           f'({_type_name(msg)}), got {values!r}')
    fields = msg.get_fields_and_field_types()
    for key, value in values.items():
        where = f'{path}.{key}' if path else str(key)
        if key not in fields:
            raise RequestError(f'{_type_name(msg)} has no field {where!r}; its fields are: '
                               f"{', '.join(fields)}")
        ftype = fields[key]
        try:
            if _is_message_type(ftype):
                fill_message(getattr(msg, key), value, where)
            else:
                setattr(msg, key, _convert(ftype, value, where))
        except RequestError:
            raise
        except (AssertionError, TypeError, ValueError, OverflowError) as exc:
            raise RequestError(f'{where}: {value!r} is not a valid {ftype}: {exc}') from None
    return msg


def _is_message_type(ftype: str) -> bool:
    return '/' in ftype and not ftype.startswith('sequence<') and not ftype.endswith(']')


def _convert(ftype: str, value, where: str):
    m = _SEQUENCE.match(ftype) or _ARRAY.match(ftype)
    if m:
        elem, n = m.group('elem').strip(), m.group('n')
        if not isinstance(value, (list, tuple)):
            raise RequestError(f'{where}: expected a list ({ftype}), got {value!r}')
        if n:
            limit = int(n)
            fixed = ftype.endswith(']')
            if fixed and len(value) != limit:
                raise RequestError(f'{where}: expected exactly {limit} values ({ftype}), got '
                                   f'{len(value)}')
            if not fixed and len(value) > limit:
                raise RequestError(f'{where}: at most {limit} values ({ftype}), got {len(value)}')
        if '/' in elem:
            cls = import_type(elem)
            return [fill_message(cls(), v, f'{where}[{i}]') for i, v in enumerate(value)]
        return [_scalar(elem, v, f'{where}[{i}]') for i, v in enumerate(value)]
    return _scalar(ftype, value, where)


def _scalar(ftype: str, value, where: str):
    if ftype == 'boolean':
        if not isinstance(value, bool):
            raise RequestError(f'{where}: expected true or false, got {value!r}')
        return value
    if ftype in _INT_RANGES:
        if isinstance(value, bool) or not isinstance(value, int):
            raise RequestError(f'{where}: expected an integer ({ftype}), got {value!r}')
        lo, hi = _INT_RANGES[ftype]
        if not lo <= value <= hi:
            raise RequestError(f'{where}: {value} is out of range for {ftype} [{lo}, {hi}]')
        return value
    if ftype in _FLOATS:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise RequestError(f'{where}: expected a number ({ftype}), got {value!r}')
        return float(value)
    if ftype in _STRINGS or _BOUNDED_STRING.match(ftype):
        if isinstance(value, (dict, list)):
            raise RequestError(f'{where}: expected a string, got {value!r}')
        return '' if value is None else str(value)
    raise RequestError(f'{where}: unsupported field type {ftype!r}')


# ----------------------------------------------------------------------------- message → YAML


def message_to_data(msg):
    """Return a message as plain Python data (dicts in field order, lists, numbers, strings)."""
    if hasattr(msg, 'get_fields_and_field_types'):
        return {k: message_to_data(getattr(msg, k)) for k in msg.get_fields_and_field_types()}
    if isinstance(msg, (list, tuple)):
        return [message_to_data(v) for v in msg]
    if isinstance(msg, np.ndarray):
        return msg.tolist()
    if isinstance(msg, array.array):
        return msg.tolist()
    if isinstance(msg, (bytes, bytearray)):
        return list(msg)
    if isinstance(msg, np.generic):
        return msg.item()
    return msg


def message_to_yaml(msg) -> str:
    """YAML text of a message (block style; lists of numbers in flow style)."""
    import yaml

    return yaml.safe_dump(message_to_data(msg), sort_keys=False, default_flow_style=None,
                          allow_unicode=True, width=100)


# ----------------------------------------------------------------------------- calling


class CallError(CageError):
    """No service, or no answer in time."""


def discover_service_type(node, service: str, timeout: float) -> str:
    """Return the type of ``service`` as the graph reports it; waits up to ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        for name, types in node.get_service_names_and_types():
            if name == service and types:
                return types[0]
        if time.monotonic() >= deadline:
            raise CallError(f'service {service} not found within {timeout:g} s '
                            '(is the node running, in the same ROS_DOMAIN_ID?)')
        time.sleep(0.05)


def call_service(service: str, request_text: str | None, srv_type: str | None = None,
                 timeout: float = DEFAULT_TIMEOUT, context=None, log=None):
    """
    Call ``service`` with the YAML request; returns the response message.

    ``context`` is an initialised ``rclpy.Context`` (a private one is made and shut
    down if omitted).  Raises :class:`RequestError` or :class:`CallError`.
    """
    import rclpy

    log = log or (lambda text: None)
    values, mesh = take_mesh_file(parse_yaml(request_text))
    if srv_type is not None:  # check the request before touching the graph
        _set_mesh(fill_message(import_type(srv_type).Request(), values), mesh)
    own = context is None
    if own:
        context = rclpy.Context()
        from rclpy.signals import SignalHandlerOptions

        rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f'cage_ros_call_{_pid()}', context=context)
    try:
        deadline = time.monotonic() + timeout
        found = discover_service_type(node, service, timeout) if srv_type is None else srv_type
        cls = import_type(found)
        request = fill_message(cls.Request(), values)
        _set_mesh(request, mesh)
        client = node.create_client(cls, service)
        left = max(0.0, deadline - time.monotonic())
        if not client.wait_for_service(timeout_sec=left):
            for name, types in node.get_service_names_and_types():
                if name == service and types and found not in types:
                    raise CallError(f'service {service} has type {types[0]}, not {found}')
            raise CallError(f'service {service} not available within {timeout:g} s '
                            '(is the node running, in the same ROS_DOMAIN_ID?)')
        log(f"requester: making request: {type(request).__module__.split('.')[0]}/"
            f'{type(request).__name__}')
        future = client.call_async(request)
        from rclpy.executors import SingleThreadedExecutor

        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        try:
            executor.spin_until_future_complete(future,
                                                timeout_sec=max(0.0, deadline - time.monotonic()))
        finally:
            executor.shutdown(timeout_sec=1.0)
        if not future.done():
            client.remove_pending_request(future)
            raise CallError(f'no response from {service} within {timeout:g} s')
        return future.result()
    finally:
        node.destroy_node()
        if own:
            rclpy.try_shutdown(context=context)


def _pid() -> int:
    import os

    return os.getpid()


# ----------------------------------------------------------------------------- the command


def add_parser(subparsers) -> None:
    """Register ``cage-ros call`` (called from :func:`cage_ros.tools.cli.build_parser`)."""
    p = subparsers.add_parser(
        'call', help='call a service with a YAML request (like `ros2 service call`)',
        description='Call a ROS 2 service with a request in YAML flow syntax (like `ros2 service '
                    'call`) '
                    'and print the response as YAML. Example: cage-ros call /cage_node/check_cage '
                    '\"{object_pose: {pose: {position: {z: 0.015}}}, nominal: true}\"')
    p.add_argument('service', help='the service name, e.g. /cage_node/check_cage')
    p.add_argument('request', nargs='?', default='{}',
                   help='the request in YAML, e.g. \"{nominal: true}\" (default: {} = all '
                        'defaults)')
    p.add_argument('--type', dest='srv_type', default=None,
                   help='the service type (default: as the graph reports it, e.g. '
                        f'{DEFAULT_TYPE})')
    p.add_argument('--timeout', type=float, default=DEFAULT_TIMEOUT,
                   help='seconds to wait for the service and its answer (default '
                        f'{DEFAULT_TIMEOUT:g})')
    p.set_defaults(func=cmd_call)


def cmd_call(args) -> int:
    from .replay import ensure_local_dds

    if not (args.timeout > 0):
        print('cage-ros call: error: --timeout must be > 0', file=sys.stderr)
        return 2
    ensure_local_dds()
    try:
        response = call_service(args.service, args.request, args.srv_type, args.timeout,
                                log=lambda text: print(text, file=sys.stderr))
    except RequestError as exc:
        print(f'cage-ros call: error: {exc}', file=sys.stderr)
        return 2
    except CallError as exc:
        print(f'cage-ros call: error: {exc}', file=sys.stderr)
        return 4
    except KeyboardInterrupt:
        print('interrupted', file=sys.stderr)
        return 130
    sys.stdout.write(message_to_yaml(response))
    sys.stdout.flush()
    return 3 if getattr(response, 'success', True) is False else 0
