"""
Small YAML files read safely: scene files, rename files, bag metadata, service requests.

A file is read only if it is a regular file of at most ``max_bytes``, UTF-8; YAML
anchors/aliases ("billion laughs"), tags that are not plain YAML data and nesting deeper
than :data:`MAX_YAML_DEPTH` are refused before anything is built.  Every refusal is one
line and quotes at most a short excerpt of the input; it is raised as the caller's error
class (``error=``, default :class:`YamlError`), so a scene file refuses with a
``SceneError`` and a rename file with a ``JointNameError``.
"""

from __future__ import annotations

import os
from pathlib import Path

import yaml

from ..engine.errors import OneLineError

#: the default size limit of a YAML text or file (bytes)
MAX_YAML_BYTES = 1_000_000
#: YAML documents nested deeper than this are refused (a scene needs 3 levels)
MAX_YAML_DEPTH = 64


class YamlError(OneLineError, ValueError):
    """A YAML text or file that cannot be read; the message is one line."""


class _Refused(Exception):
    """Raised inside the parse; :func:`load_yaml_text` raises the caller's error class."""


def _show(value, limit: int = 80) -> str:
    """``repr(value)``, cut to ``limit`` characters (error messages stay one short line)."""
    try:
        text = repr(value)
    except Exception:  # noqa: BLE001 - e.g. a recursive structure's repr
        text = f'<{type(value).__name__}>'
    return text if len(text) <= limit else text[:limit - 3] + '...'


class _NoAliasLoader(yaml.SafeLoader):
    """
    SafeLoader that refuses anchors/aliases (no 'billion laughs') and deep nesting.

    (the pure-Python composer is recursive).
    """

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise _Refused(f'YAML aliases are not allowed (alias *{_show(event.anchor, 40)[1:-1]} '
                           f'at line {event.start_mark.line + 1})')
        depth = getattr(self, '_cage_depth', 0)
        if depth >= MAX_YAML_DEPTH:
            mark = self.peek_event().start_mark
            raise _Refused(f'YAML nested deeper than {MAX_YAML_DEPTH} levels (line '
                           f'{mark.line + 1})')
        self._cage_depth = depth + 1
        try:
            return super().compose_node(parent, index)
        finally:
            self._cage_depth = depth


def _compose(text: str):
    """
    Return the YAML node tree of ``text`` (one document, or None if empty).

    With libyaml (PyYAML's C extension) the text is composed in C (several times faster;
    libyaml refuses nesting beyond 1000 levels itself) and the tree is then checked here for
    aliases (a node reached twice) and depth; without it, by :class:`_NoAliasLoader`.
    """
    if not getattr(yaml, '__with_libyaml__', False):
        loader = _NoAliasLoader(text)
        try:
            return loader.get_single_node()
        finally:
            loader.dispose()
    node = yaml.compose(text, Loader=yaml.CSafeLoader)
    if node is None:
        return None
    seen: set[int] = set()
    stack = [(node, 1)]
    while stack:
        n, depth = stack.pop()
        if id(n) in seen:
            raise _Refused('YAML aliases are not allowed (the node at line '
                           f'{n.start_mark.line + 1}, '
                           f'column {n.start_mark.column + 1} is used again through an alias)')
        seen.add(id(n))
        if depth > MAX_YAML_DEPTH:
            raise _Refused(f'YAML nested deeper than {MAX_YAML_DEPTH} levels '
                           f'(line {n.start_mark.line + 1})')
        if isinstance(n, yaml.SequenceNode):
            stack.extend((child, depth + 1) for child in n.value)
        elif isinstance(n, yaml.MappingNode):
            for key, value in n.value:
                stack.append((key, depth + 1))
                stack.append((value, depth + 1))
    return node


def _yaml_problem(exc: yaml.YAMLError) -> str:
    """Return a PyYAML error as one line: where, what, and in which construct."""
    if isinstance(exc, yaml.MarkedYAMLError):
        parts = []
        mark = exc.problem_mark or exc.context_mark
        if mark is not None:
            parts.append(f'line {mark.line + 1}, column {mark.column + 1}:')
        parts.append(exc.problem or exc.context or 'syntax error')
        if exc.context and exc.problem:
            where = ''
            if exc.context_mark is not None and exc.context_mark is not mark:
                where = (
                    f' (line {exc.context_mark.line + 1}, column {exc.context_mark.column + 1})'
                )
            parts.append(f'[{exc.context}{where}]')
        text = ' '.join(parts)
    else:
        text = str(exc)
    return ' '.join(text.split())


def load_yaml_text(text: str, what: str = 'YAML', max_bytes: int = MAX_YAML_BYTES,
                   error: type = None):
    """
    Parse YAML safely: no aliases, no Python objects, nesting at most MAX_YAML_DEPTH.

    Raises
    ------
    error (default :class:`YamlError`) : one line saying what is wrong and where.

    """
    error = YamlError if error is None else error
    if len(text) > max_bytes:
        raise error(f'{what} is larger than {max_bytes} bytes')
    try:
        node = _compose(text)
        if node is None:
            return None
        return yaml.constructor.SafeConstructor().construct_document(node)
    except _Refused as exc:
        raise error(str(exc)) from None
    except yaml.YAMLError as exc:
        raise error(f'{what} is not valid YAML: {_yaml_problem(exc)}') from None
    except RecursionError:
        raise error(f'{what}: YAML nested too deeply') from None
    except (ValueError, TypeError, OverflowError) as exc:  # e.g. a !!timestamp out of range
        raise error(f'{what} is not valid YAML: {type(exc).__name__}: '
                    f'{_show(str(exc), 120)}') from None


def read_yaml_file(path: str | Path, what: str = 'YAML file', max_bytes: int = MAX_YAML_BYTES,
                   error: type = None):
    """
    Read a small YAML file safely.

    Read a small YAML file safely (see the module docstring: a regular file of at most
    ``max_bytes``, UTF-8, parsed by :func:`load_yaml_text`); ``error`` (default
    :class:`YamlError`) saying what.
    """
    import stat

    error = YamlError if error is None else error
    path = Path(path)
    try:
        st = os.stat(path)
    except (OSError, ValueError):
        raise error(f'{what} not found: {_show(str(path), 200)[1:-1]}') from None
    if not stat.S_ISREG(st.st_mode):
        raise error(f'{what} {path} is not a regular file')
    if st.st_size > max_bytes:
        raise error(f'{what} {path} is larger than {max_bytes} bytes')
    try:
        with open(path, 'rb') as fh:
            data = fh.read(max_bytes + 1)
        text = data.decode('utf-8')
    except OSError as exc:
        raise error(f'cannot read {what} {path}: {exc.strerror or exc}') from None
    except UnicodeDecodeError as exc:
        raise error(f'{what} {path} is not UTF-8 text (byte {exc.start}: {exc.reason})') from None
    return load_yaml_text(text, f'{what} {path.name}', max_bytes=max_bytes, error=error)
