"""
Joint-name mapping: the names a recording or a driver uses → the hand's URDF joint names.

A :class:`JointNameMap` has two parts, applied to each name once:

1. a **rename table** of exact names (``q0`` → ``finger0_joint1``): a name in the table
   becomes its target, as written (the prefix rule is not applied to it);
2. a **prefix rule** for every other name: a name that starts with ``strip_prefix`` (every
   name, when ``strip_prefix`` is empty) has that prefix replaced by ``add_prefix``
   (``right_hand_finger0_joint1`` → ``finger0_joint1`` with ``strip_prefix: right_hand_``).
   Names without the prefix (an arm's joints, say) are left alone.

The table is applied once, not chained (``a:=b`` and ``b:=c`` map ``a`` to ``b``).  Two
sources that would become the same name are an error when the map is built (two targets
alike) or when it is applied (a renamed name meets a name that already had it).

Where the map comes from: ``FROM:=TO`` items (the ROS remapping convention; the command
line's ``--rename``, the node's ``joint_renames`` parameter), a YAML file that maps ``FROM:
TO`` (``--rename-file``, ``joint_renames_file``), and a prefix rule ``STRIP:=ADD``
(``--joint-prefix``) or its two halves (``joint_prefix_strip``, ``joint_prefix_add``).
Items given directly override the file's entries for the same source.

Names left unknown after mapping are reported once each, with the closest joint names of
the hand (:class:`UnknownNames`, :func:`closest_names`).

This module is ROS-free (no rclpy); errors are :class:`JointNameError` with a one-line
message.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
import difflib
from pathlib import Path

from .safe_yaml import read_yaml_file
from ..engine.errors import OneLineError

#: the largest rename file read (bytes)
MAX_RENAME_FILE_BYTES = 1_000_000
#: most entries in a rename table
MAX_RENAMES = 10_000
#: longest joint name or prefix accepted (characters)
MAX_NAME_CHARS = 256
#: :class:`UnknownNames` remembers at most this many names (then it stops reporting)
MAX_REPORTED = 1000


class JointNameError(OneLineError, ValueError):
    """A rename table, prefix or mapped message that cannot be used; one line."""


def _shown(text, limit: int = 60) -> str:
    text = repr(str(text))
    return text if len(text) <= limit else text[:limit - 4] + "...'"


def check_name(name, what: str, allow_empty: bool = False) -> str:
    """
    ``name`` if it can be a joint name (or a prefix).

    A string without white space or control characters, at most :data:`MAX_NAME_CHARS` long; else
    :class:`JointNameError`.
    """
    if not isinstance(name, str):
        raise JointNameError(f'{what} must be a string, got {type(name).__name__} {_shown(name)}')
    if not name and not allow_empty:
        raise JointNameError(f'{what} is empty')
    if len(name) > MAX_NAME_CHARS:
        raise JointNameError(f'{what} is longer than {MAX_NAME_CHARS} characters: {_shown(name)}')
    if any(c.isspace() or not c.isprintable() for c in name):
        raise JointNameError(f'{what} must not contain white space or control characters: '
                             f'{_shown(name)}')
    return name


def parse_item(item: str, what: str = 'rename', form: str = 'FROM:=TO') -> tuple[str, str]:
    """``'FROM:=TO'`` → ``('FROM', 'TO')`` (either side may be empty; the caller checks)."""
    if not isinstance(item, str):
        raise JointNameError(f'{what} must be a string {form}, got {type(item).__name__}')
    src, sep, dst = item.partition(':=')
    if not sep:
        raise JointNameError(f'{what} must be {form}, got {_shown(item)}')
    return src.strip(), dst.strip()


def split_items(text: str) -> list[str]:
    """
    ``'q0:=a q1:=b'`` or ``'q0:=a, q1:=b'`` → ``['q0:=a', 'q1:=b']``.

    (a string parameter's items: separated by white space or commas, which joint names never
    contain here).
    """
    if not isinstance(text, str):
        raise JointNameError('renames must be a string of FROM:=TO items, got '
                             f'{type(text).__name__}')
    return [item for item in text.replace(',', ' ').split() if item]


def parse_rename(item: str) -> tuple[str, str]:
    """``'q0:=finger0_joint1'`` → ``('q0', 'finger0_joint1')``; both names required."""
    src, dst = parse_item(item, 'rename')
    check_name(src, f'rename {_shown(item)}: the recorded name (before :=)')
    check_name(dst, f"rename {_shown(item)}: the hand's joint name (after :=)")
    return src, dst


def parse_prefix(item: str) -> tuple[str, str]:
    """``'STRIP:=ADD'`` → ``(strip, add)``: ``'right_hand_:='`` strips, ``':=left_'`` adds."""
    strip, add = parse_item(item, 'joint prefix',
                            'STRIP:=ADD (right_hand_:= strips, :=left_ adds)')
    check_name(strip, 'joint prefix to strip (before :=)', allow_empty=True)
    check_name(add, 'joint prefix to add (after :=)', allow_empty=True)
    return strip, add


def rename_table(data, what: str = 'rename table') -> dict[str, str]:
    """
    Return a rename table from parsed YAML.

    A mapping ``FROM: TO`` of strings (or ``None``/``{}`` for none).
    """
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise JointNameError(f"{what} must be a mapping of recorded name to the hand's joint name "
                             f'(q0: finger0_joint1), got {type(data).__name__}')
    if len(data) > MAX_RENAMES:
        raise JointNameError(f'{what} has {len(data)} entries, more than {MAX_RENAMES}')
    out = {}
    for src, dst in data.items():
        check_name(src, f'{what}: a recorded name')
        check_name(dst, f'{what}: the target of {_shown(src)}')
        out[src] = dst
    return out


def load_rename_file(path) -> dict[str, str]:
    """
    Read a YAML rename file (``q0: finger0_joint1`` per line).

    :class:`JointNameError` if it is missing, not a regular file, larger than
    :data:`MAX_RENAME_FILE_BYTES` or not such a mapping. Read as scene files are
    (:func:`cage_ros.model.safe_yaml.read_yaml_file`: no aliases, no tags).
    """
    data = read_yaml_file(path, 'rename file', MAX_RENAME_FILE_BYTES, error=JointNameError)
    return rename_table(data, f'rename file {Path(path).name}')


@dataclass(frozen=True)
class JointNameMap:
    """
    Recorded names → the hand's names (see the module docstring); immutable and hashable.

    ``renames`` holds ``(from, to)`` pairs (in the order given); build one with :func:`build_map`.
    """

    renames: tuple[tuple[str, str], ...] = ()
    strip_prefix: str = ''
    add_prefix: str = ''
    _table: dict = field(default=None, init=False, repr=False, compare=False, hash=False)

    def __post_init__(self):
        object.__setattr__(self, '_table', dict(self.renames))

    @property
    def is_identity(self) -> bool:
        """Return True when every name maps to itself."""
        return not self._table and self.strip_prefix == self.add_prefix

    def map_name(self, name: str) -> str:
        """One name through the table, else through the prefix rule."""
        target = self._table.get(name)
        if target is not None:
            return target
        if self.strip_prefix:
            if not name.startswith(self.strip_prefix):
                return name
            name = name[len(self.strip_prefix):]
        return self.add_prefix + name if self.add_prefix else name

    def apply(self, names: Sequence[str]) -> list[str]:
        """
        ``names`` mapped, in order.

        The identity map returns ``names`` itself (as given: any sequence).

        Raises
        ------
        JointNameError : two different names became the same name (``q0 and finger0_joint1
            both become 'finger0_joint1'``); a message that names a joint twice already is
            left for the caller to refuse.

        """
        if self.is_identity:
            return names
        out = [self.map_name(n) if isinstance(n, str) else n for n in names]
        if len(set(out)) != len(out) and len(set(names)) == len(names):
            first: dict[str, str] = {}
            for src, dst in zip(names, out):
                if dst in first:
                    raise JointNameError(f'{_shown(first[dst])} and {_shown(src)} both become '
                                         f'{_shown(dst)} after the joint-name mapping')
                first[dst] = src
        return out

    def describe(self) -> str:
        """Return a short human description (``'3 renames, prefix 'right_' -> ''``)."""
        if self.is_identity:
            return 'no joint-name mapping'
        parts = []
        if self._table:
            shown = ', '.join(f'{a}:={b}' for a, b in self.renames[:3])
            more = f', … ({len(self.renames)} in all)' if len(self.renames) > 3 else ''
            parts.append(f'renames {shown}{more}')
        if self.strip_prefix or self.add_prefix:
            parts.append(f'prefix {self.strip_prefix!r} -> {self.add_prefix!r}')
        return '; '.join(parts)


#: the map that changes nothing
IDENTITY = JointNameMap()


def build_map(renames: Iterable[str] = (), rename_file=None, strip_prefix: str = '',
              add_prefix: str = '', table: Mapping[str, str] | None = None) -> JointNameMap:
    """
    Validate and build a :class:`JointNameMap` (the one place this is done).

    Parameters
    ----------
    renames
        ``'FROM:=TO'`` items; they override ``rename_file``'s and ``table``'s entries.
    rename_file
        a YAML rename file (``None`` or ``''``: none).
    strip_prefix, add_prefix
        the prefix rule.
    table
        a rename mapping already parsed (a scene file's ``joint_names.renames``).

    Raises
    ------
    JointNameError : a malformed item, a bad name, a file that cannot be read, the same source
        given twice with different targets in ``renames``, or two sources with the same target.

    """
    merged: dict[str, str] = {}
    if rename_file:
        merged.update(load_rename_file(rename_file))
    if table:
        merged.update(rename_table(table))
    given: dict[str, str] = {}
    for item in renames or ():
        src, dst = parse_rename(item)
        if given.get(src, dst) != dst:
            raise JointNameError(f'rename: {src!r} is renamed twice, to {given[src]!r} and '
                                 f'{dst!r}')
        given[src] = dst
    merged.update(given)
    if len(merged) > MAX_RENAMES:
        raise JointNameError(f'the rename table has {len(merged)} entries, more than '
                             f'{MAX_RENAMES}')
    check_name(strip_prefix, 'joint prefix to strip', allow_empty=True)
    check_name(add_prefix, 'joint prefix to add', allow_empty=True)
    sources: dict[str, str] = {}
    for src, dst in sorted(merged.items()):
        if dst in sources:
            raise JointNameError(f'rename: {sources[dst]!r} and {src!r} both rename to {dst!r}')
        sources[dst] = src
    return JointNameMap(tuple((s, d) for s, d in merged.items() if s != d), strip_prefix,
                        add_prefix)


# ----------------------------------------------------------------------------- unknown names


def closest_names(name: str, known: Sequence[str], n: int = 3) -> list[str]:
    """Up to ``n`` names of ``known`` most like ``name`` (difflib's ratio >= 0.6), best first."""
    return difflib.get_close_matches(name, list(known), n=n, cutoff=0.6)


def unknown_names_message(unknown: Sequence[str], known: Sequence[str], limit: int = 6) -> str:
    """
    Return the unknown names with the closest known ones, for a message.

    ``'q0 (closest: none), finger0_joint_1 (closest: finger0_joint1)'`` for the first
    ``limit`` of ``unknown`` (and how many more).
    """
    parts = []
    for name in list(unknown)[:limit]:
        near = closest_names(name, known)
        parts.append(f"{_shown(name)[1:-1]} (closest: {', '.join(near) if near else 'none'})")
    more = f', … ({len(unknown)} in all)' if len(unknown) > limit else ''
    return ', '.join(parts) + more


class UnknownNames:
    """
    Remembers which unknown names were reported, so that each is reported once.

    Not thread-safe: call it from one thread (the node's intake group) or under a lock.
    """

    def __init__(self, limit: int = MAX_REPORTED):
        self._seen: set[str] = set()
        self._limit = limit

    def new(self, names: Iterable[str]) -> list[str]:
        """
        Return the names not reported before (now remembered).

        None once :data:`MAX_REPORTED` names have been seen (a stream of ever-new names must not
        grow memory).
        """
        fresh = []
        for name in names:
            if len(self._seen) >= self._limit:
                break
            if isinstance(name, str) and name not in self._seen:
                self._seen.add(name)
                fresh.append(name)
        return fresh

    def report(self, names: Iterable[str], known: Sequence[str]) -> str | None:
        """
        Return a one-line report of the names not reported before.

        With the closest of ``known`` for each, or ``None`` when there is nothing new.
        """
        fresh = self.new(names)
        if not fresh:
            return None
        return (f'{len(fresh)} joint name(s) not of the hand, ignored (reported once): '
                f'{unknown_names_message(fresh, known)}')

    def clear(self) -> None:
        """Forget what was reported (the hand changed, or the mapping did)."""
        self._seen.clear()
