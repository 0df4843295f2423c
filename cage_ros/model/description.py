"""
Robot descriptions as users have them: URDF files, xacro files with arguments, URDF text.

:func:`load_hand` is the one place the scene files, the command line and the node turn a
hand specification into a :class:`cage_ros.model.hand.Hand`:

* ``paper`` — the built-in hand;
* URDF XML text (what ``robot_state_publisher`` publishes on ``robot_description``);
* a ``.urdf`` file;
* a ``.xacro`` / ``.urdf.xacro`` file, expanded by the ``xacro`` package (PyPI, no ROS
  needed) with the given arguments (``name:=value``); ``$(find NAME)`` is the folder the
  :class:`cage_ros.model.packages.PackageResolver` finds for ``NAME`` (the same lookup as
  ``package://NAME/`` meshes).

A description whose hand has no collision geometry is refused here, with the reason (a
caging query needs something to cage with).

xacro runs the file's ``${...}`` expressions (in xacro's restricted evaluator) and reads the
files it includes: expand only xacro files you trust, as with ``ros2 run xacro xacro``.  Its
output is held to :data:`cage_ros.model.hand.MAX_URDF_BYTES` like any URDF.

No ROS import here.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
import os
from pathlib import Path
import re
import threading

from .packages import PackageError, PackageResolver, parse_package_items
from ..engine.errors import OneLineError

__all__ = ['DescriptionError', 'DescriptionOptions', 'load_hand', 'scene_hand', 'expand_xacro',
           'parse_xacro_args', 'is_xacro', 'add_arguments', 'options_from_args']

#: xacro keeps its state in module globals: one expansion at a time in this process
_XACRO_LOCK = threading.Lock()
_ARG_NAME = re.compile(r'^[A-Za-z_][A-Za-z0-9_\-]*$')


class DescriptionError(OneLineError, ValueError):
    """A robot description that cannot be used; the message says why, on one line."""


def is_xacro(path: str | os.PathLike) -> bool:
    """Return True for ``*.xacro`` file names (``hand.urdf.xacro``, ``hand.xacro``)."""
    return str(path).lower().endswith('.xacro')


def parse_xacro_args(items: str | Iterable[str] | Mapping[str, object]) -> dict[str, str]:
    """
    Return the xacro arguments ``{name: value}`` of items or a mapping.

    ``{name: value}`` from ``name:=value`` items (a list, or one string of items separated
    by white space, as the node's ``xacro_args`` parameter holds them), or from a mapping
    (a scene file's ``xacro_args``; values become text as xacro takes them).
    """
    out: dict[str, str] = {}
    if isinstance(items, Mapping):
        pairs = []
        for k, v in items.items():
            if isinstance(v, bool):
                v = 'true' if v else 'false'
            elif not isinstance(v, (str, int, float)):
                raise DescriptionError(f'xacro argument {str(k)[:60]!r} must be text or a number, '
                                       f'got {type(v).__name__}')
            pairs.append((str(k), str(v)))
    else:
        if isinstance(items, str):
            items = items.split()
        pairs = []
        for item in items:
            name, sep, value = str(item).partition(':=')
            if not sep:
                raise DescriptionError(f'xacro argument {str(item)[:80]!r} must be name:=value')
            pairs.append((name.strip(), value))
    for name, value in pairs:
        if not _ARG_NAME.match(name):
            raise DescriptionError(f'{name[:60]!r} is not a xacro argument name')
        if name in out:
            raise DescriptionError(f'xacro argument {name!r} is given twice')
        out[name] = value
    return out


def expand_xacro(path: str | os.PathLike, args: Mapping[str, str] | None = None,
                 packages: PackageResolver | None = None) -> str:
    """
    Return the URDF text of a xacro file, expanded with ``args``.

    ``$(find NAME)`` through ``packages`` (default: a resolver of the environment).

    Raises
    ------
    DescriptionError : the file is missing, xacro is not installed, or xacro refuses the file
        (its message, one line).

    """
    from .hand import MAX_URDF_BYTES

    path = Path(path)
    try:
        if not path.is_file():
            raise DescriptionError(f'xacro file not found: {str(path)[:200]!r}')
        if path.stat().st_size > MAX_URDF_BYTES:
            raise DescriptionError(f'xacro file {str(path)[:200]!r} is larger than '
                                   f'{MAX_URDF_BYTES} bytes')
    except (OSError, ValueError) as e:  # ValueError: a NUL byte in the name
        why = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
        raise DescriptionError(f'cannot read xacro file {str(path)[:200]!r}: {why}') from None
    try:
        import xacro
        from xacro import substitution_args
    except ImportError:
        raise DescriptionError(f"{path.name}: expanding xacro files needs the 'xacro' Python "
                               'package '
                               '(pip install xacro)') from None
    resolver = packages if packages is not None else PackageResolver()

    missing: list[
        str
    ] = []  # why $(find) failed (xacro's own message repeats it, with class names)

    def find(name: str) -> str:
        try:
            return str(resolver.find(str(name)))
        except PackageError as e:
            missing.append(str(e))
            raise substitution_args.SubstitutionException(str(e)) from None

    mappings = {str(k): str(v) for k, v in (args or {}).items()}
    with _XACRO_LOCK:
        saved = (substitution_args._eval_find, substitution_args._eval_dict.get('find'))
        substitution_args._eval_find = find
        substitution_args._eval_dict['find'] = find
        try:
            doc = xacro.process_file(str(path), mappings=mappings)
            text = doc.toxml()
        except RecursionError:
            raise DescriptionError(f'{path.name}: xacro: macros nested too deeply') from None
        except Exception as e:  # noqa: BLE001 - XacroException, ExpatError, NameError …
            if missing:
                raise DescriptionError(f'{path.name}: xacro $(find): {missing[0]}') from None
            msg = str(e) or type(e).__name__
            raise DescriptionError(f'{path.name}: xacro: {msg[:400]}') from None
        finally:
            substitution_args._eval_find, found = saved
            substitution_args._eval_dict['find'] = found
    if len(text) > MAX_URDF_BYTES:
        raise DescriptionError(f'{path.name}: the xacro output is {len(text)} characters; at most '
                               f'{MAX_URDF_BYTES} are supported')
    return text


def load_hand(spec: str | os.PathLike, *, base_dir: str | os.PathLike | None = None,
              packages: PackageResolver | None = None,
              xacro_args: Mapping[str, str] | None = None):
    """
    Return a :class:`cage_ros.model.hand.Hand` from ``paper``, URDF text.

    A URDF file or a xacro file.

    ``base_dir``: relative file names are taken against it (a scene file's folder).
    ``packages``: where ``package://`` and ``$(find)`` point (default: the environment).
    ``xacro_args``: arguments of a xacro file (refused for anything else).

    Raises
    ------
    cage_ros.model.hand.HandError : the URDF or a mesh is refused.
    DescriptionError : a xacro problem, xacro arguments for a non-xacro hand, a hand without
        collision geometry.

    """
    from .hand import _is_xml_text, Hand

    resolver = packages if packages is not None else PackageResolver()
    text = str(spec) if isinstance(spec, (str, os.PathLike)) else spec
    if isinstance(text, str) and text.strip() == 'paper':
        if xacro_args:
            raise DescriptionError("xacro_args are given but the hand is 'paper', not a xacro "
                                   'file')
        return Hand.paper()
    if isinstance(text, str) and _is_xml_text(text):
        if xacro_args:
            raise DescriptionError('xacro_args are given but the hand is URDF text, not a xacro '
                                   'file')
        hand = Hand.from_urdf(text, base_dir=base_dir, package_dirs=resolver)
        label = 'the URDF text'
    else:
        path = Path(text)
        if base_dir is not None and not path.is_absolute():
            path = Path(base_dir) / path
        if is_xacro(path):
            urdf = expand_xacro(path, xacro_args, resolver)
            hand = Hand.from_urdf(urdf, base_dir=path.parent, package_dirs=resolver)
        else:
            if xacro_args:
                raise DescriptionError(f'xacro_args are given but {path.name} is not a .xacro '
                                       'file')
            hand = Hand.load(str(path), package_dirs=resolver)
        label = path.name
    geometry = hand.geometry()
    if not geometry.pieces and not len(geometry.spheres):
        raise DescriptionError(f'{label}: hand {hand.name!r} has no collision geometry (none of '
                               'its '
                               f'{len(hand.link_names)} links has a <collision> element); a '
                               'caging '
                               "query needs the hand's collision shapes")
    return hand


# --------------------------------------------------------------------------- scenes and the CLI


@dataclass(frozen=True)
class DescriptionOptions:
    """
    Where packages are and the xacro arguments, as given on the command line.

    (they win over a scene file's ``packages`` and ``xacro_args``). Relative folders: from the
    current one.
    """

    packages: dict[str, str] = field(default_factory=dict)
    xacro_args: dict[str, str] = field(default_factory=dict)


def scene_hand(spec: str, packages, xacro_args, base_dir: str | os.PathLike | None,
               options: DescriptionOptions | None = None):
    """
    Return the hand of a scene file.

    Its ``hand``, ``packages`` (``{NAME: DIR}``, relative to the scene's folder) and ``xacro_args``
    (``{name: value}``), with ``options`` on top.

    Raises HandError (the hand itself) or DescriptionError naming the scene key.
    """
    options = options or DescriptionOptions()
    if packages is None:
        packages = {}
    if not isinstance(packages, Mapping) or not all(isinstance(k, str) and isinstance(v, str) and v
                                                    for k, v in packages.items()):
        raise DescriptionError(f"'packages' must be a mapping of package name to folder, got "
                               f'{str(packages)[:80]!r}')
    try:
        resolver = PackageResolver(dict(packages), base_dir=base_dir).with_explicit(
            options.packages, base_dir=Path.cwd())
    except PackageError as e:
        raise DescriptionError(f"'packages': {e}") from None
    args = {}
    if xacro_args is not None:
        if not isinstance(xacro_args, Mapping):
            raise DescriptionError("'xacro_args' must be a mapping of argument name to value, "
                                   'got '
                                   f'{str(xacro_args)[:80]!r}')
        try:
            args = parse_xacro_args(xacro_args)
        except DescriptionError as e:
            raise DescriptionError(f"'xacro_args': {e}") from None
    args.update(options.xacro_args)
    try:
        return load_hand(spec, base_dir=base_dir, packages=resolver, xacro_args=args or None)
    except DescriptionError as e:
        raise DescriptionError(f"'hand': {e}") from None


def _package_item(text: str) -> tuple[str, str]:
    import argparse

    try:
        ((name, folder),) = parse_package_items([text]).items()
    except PackageError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return name, folder


def _xacro_item(text: str) -> tuple[str, str]:
    import argparse

    try:
        ((name, value),) = parse_xacro_args([text]).items()
    except DescriptionError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return name, value


def add_arguments(parser) -> None:
    """
    Add the description options to a subcommand's argparse parser.

    ``--package NAME=DIR`` and ``--xacro-arg NAME:=VALUE`` (both repeatable) on an argparse
    parser of a subcommand that reads a scene.
    """
    parser.add_argument('--package', dest='packages', action='append', type=_package_item,
                        default=[],
                        metavar='NAME=DIR',
                        help='folder of ROS package NAME, for package://NAME/ and '
                        '$(find NAME) (repeatable; before the ament index and ROS_PACKAGE_PATH)')
    parser.add_argument('--xacro-arg', dest='xacro_args', action='append', type=_xacro_item,
                        default=[],
                        metavar='NAME:=VALUE',
                        help='an argument of a xacro hand (repeatable; over '
                        "the scene's xacro_args)")


def options_from_args(args) -> DescriptionOptions:
    """Return the :class:`DescriptionOptions` of parsed :func:`add_arguments` arguments."""
    packages: dict[str, str] = {}
    for name, folder in getattr(args, 'packages', None) or []:
        if name in packages:
            raise DescriptionError(f'--package {name}= is given twice')
        packages[name] = folder
    return DescriptionOptions(packages, dict(getattr(args, 'xacro_args', None) or []))


# --------------------------------------------------------------------------- the node's parameters


def hand_from_parameters(hand: str, robot_description: str = '', packages: str = '',
                         xacro_args: str = ''):
    """
    Return the node's hand from its parameters.

    ``robot_description`` (URDF text) when it is not empty, else ``hand``; ``packages`` holds
    ``NAME=DIR`` items, ``xacro_args`` ``name:=value`` items (both separated by white space).

    Raises DescriptionError (or HandError) whose message starts with the parameter's name.
    """
    from .hand import HandError

    try:
        resolver = PackageResolver(parse_package_items(packages))
    except PackageError as e:
        raise DescriptionError(f'packages: {e}') from None
    try:
        args = parse_xacro_args(xacro_args)
    except DescriptionError as e:
        raise DescriptionError(f'xacro_args: {e}') from None
    if robot_description.strip():
        which, spec = 'robot_description', robot_description
        if not robot_description.lstrip('\ufeff \t\r\n').startswith('<'):
            raise DescriptionError('robot_description must be the URDF XML text (it starts with '
                                   "'<')")
    else:
        which, spec = 'hand', hand
        if not spec.strip():
            raise DescriptionError("hand must be 'paper', a URDF or xacro file path or URDF XML "
                                   "text, got ''")
    try:
        return load_hand(spec, packages=resolver, xacro_args=args or None)
    except (HandError, DescriptionError) as e:
        raise DescriptionError(f'{which}: {e}') from None


# ------------------------------------------------------------------------ a hand of a whole robot


def subtree(urdf_text: str, root_link: str, name: str | None = None) -> str:
    """
    Return the URDF text of the links at and below ``root_link`` and the joints between them.

    (the hand of a whole robot's description, e.g. a humanoid's wrist link). The XML is parsed as
    safely as :mod:`cage_ros.model.hand` parses a URDF.

    Raises DescriptionError when ``root_link`` is not a link of the description.
    """
    from lxml import etree

    from .hand import _parse_xml, HandError

    try:
        root = _parse_xml(urdf_text.encode('utf-8'), 'the URDF text')
    except HandError as e:
        raise DescriptionError(str(e)) from None
    links = {el.get('name'): el for el in root.findall('link')}
    if root_link not in links:
        raise DescriptionError(f'link {root_link[:80]!r} is not in the description '
                               f'({len(links)} links)')
    joints = root.findall('joint')

    def ends(j):
        p, c = j.find('parent'), j.find('child')
        return (None if p is None else p.get('link')), (None if c is None else c.get('link'))

    keep, grew = {root_link}, True
    while grew:
        grew = False
        for j in joints:
            parent, child = ends(j)
            if parent in keep and child not in keep and child in links:
                keep.add(child)
                grew = True
    out = etree.Element('robot', name=name or root.get('name', 'robot'))
    out.extend(links[n] for n in links if n in keep)
    out.extend(j for j in joints if ends(j)[0] in keep)
    return etree.tostring(out).decode('utf-8')
