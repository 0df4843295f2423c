"""
Where a ROS package is: ``package://NAME/...`` and ``$(find NAME)`` as ROS resolves them.

A :class:`PackageResolver` finds the folder of a package ``NAME``, looking in this order:

1. the folders given explicitly (``packages: {NAME: DIR}`` in a scene file,
   ``--package NAME=DIR`` on the command line, the node's ``packages`` parameter) — what the
   user says wins;
2. ``cage_ros``: this Python package's folder (the built-in hands' meshes);
3. the ament index, as ``ament_index_python`` does: for each prefix of
   ``AMENT_PREFIX_PATH``, ``PREFIX/share/NAME`` when
   ``PREFIX/share/ament_index/resource_index/packages/NAME`` exists (or, for prefixes that
   install packages without an index, e.g. a ``cmeel.prefix``, when
   ``PREFIX/share/NAME`` is a folder);
4. ``ROS_PACKAGE_PATH`` (ROS 1 style): each entry that is itself the package (the
   ``<name>`` of its ``package.xml`` is ``NAME``), or a folder holding it at
   most :data:`MAX_CRAWL_DEPTH` levels down (at most :data:`MAX_CRAWL_DIRS` folders looked at
   per entry; symbolic links are not followed while crawling).

:class:`PackageNotFound` says every place that was searched.  Nothing here reads a mesh:
the caller (``cage_ros.model.hand``) keeps its own file-safety rules (regular files, size limits)
and allows reading only below the folders this module returns.

No ROS import: the environment variables are read as ``ament_index_python`` reads them.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
import os
from pathlib import Path
import re

from ..engine.errors import CageError

__all__ = ['PackageError', 'PackageNotFound', 'PackageResolver', 'parse_package_items',
           'enclosing_package', 'MAX_CRAWL_DEPTH', 'MAX_CRAWL_DIRS']

#: ROS_PACKAGE_PATH entries are crawled at most this many folder levels down
MAX_CRAWL_DEPTH = 4
#: at most this many folders are looked at per ROS_PACKAGE_PATH entry
MAX_CRAWL_DIRS = 5000
#: a package.xml larger than this is not read for its <name>
_MAX_PACKAGE_XML = 256 * 1024
#: ROS package names (REP 144, relaxed: '-' as example-robot-data uses it)
_NAME = re.compile(r'^[A-Za-z0-9][A-Za-z0-9_.\-]*$')
_CAGE_ROS_DIR = Path(__file__).resolve().parents[1]


class PackageError(CageError, ValueError):
    """A package specification that cannot be used (one line)."""


class PackageNotFound(PackageError):
    """A package that is in none of the searched places; the message lists them."""


def _short(text: str, limit: int = 120) -> str:
    text = str(text)
    return text if len(text) <= limit else text[:limit - 3] + '...'


def _check_name(name: str) -> str:
    if not isinstance(name, str) or not _NAME.match(name) or len(name) > 200:
        raise PackageError(f'{_short(repr(name), 80)} is not a ROS package name')
    return name


def parse_package_items(items: str | Iterable[str]) -> dict[str, str]:
    """
    ``{NAME: DIR}`` from ``NAME=DIR`` items.

    (a list, or one string of items separated by white space or commas, as the node's ``packages``
    parameter holds them).

    Raises PackageError for an item without ``=``, a bad name, an empty folder or a name
    given twice.
    """
    if isinstance(items, str):
        items = [i for i in re.split(r'[\s,]+', items) if i]
    out: dict[str, str] = {}
    for item in items:
        name, sep, folder = str(item).partition('=')
        name = name.strip()
        if not sep or not folder.strip():
            raise PackageError(f'package item {_short(repr(item), 80)} must be NAME=DIR')
        _check_name(name)
        if name in out:
            raise PackageError(f'package {name!r} is given twice')
        out[name] = folder.strip()
    return out


def _package_xml_name(folder: Path) -> str | None:
    """Return the ``<name>`` in ``folder/package.xml`` (None when absent or unreadable)."""
    path = folder / 'package.xml'
    try:
        if not path.is_file() or path.stat().st_size > _MAX_PACKAGE_XML:
            return None
        text = path.read_text(encoding='utf-8', errors='replace')
    except OSError:
        return None
    m = re.search(r'<name>\s*([^<\s]+)\s*</name>', text)
    return m.group(1) if m else None


def enclosing_package(path: str | os.PathLike, max_levels: int = 8) -> Path | None:
    """
    Return the package folder holding ``path``'s folder, or None.

    Return the nearest folder at or above ``path``'s folder holding a ``package.xml`` (at most
    ``max_levels`` up), or None: a URDF inside a package may use ``../meshes/...``.
    """
    folder = Path(path).resolve()
    if not folder.is_dir():
        folder = folder.parent
    for _ in range(max_levels + 1):
        if (folder / 'package.xml').is_file():
            return folder
        if folder.parent == folder:
            return None
        folder = folder.parent
    return None


@dataclass
class PackageResolver:
    """
    Finds package folders (see the module docstring for the order).

    ``explicit``: ``{NAME: DIR}`` given by the user (relative folders are taken against
    ``base_dir``, e.g. the scene file's folder).  ``ament_prefix_path`` / ``ros_package_path``
    default to the environment variables at construction time.
    """

    explicit: Mapping[str, str | os.PathLike] = field(default_factory=dict)
    base_dir: str | os.PathLike | None = None
    ament_prefix_path: str | None = None
    ros_package_path: str | None = None
    _cache: dict = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self):
        if self.ament_prefix_path is None:
            self.ament_prefix_path = os.environ.get('AMENT_PREFIX_PATH', '')
        if self.ros_package_path is None:
            self.ros_package_path = os.environ.get('ROS_PACKAGE_PATH', '')
        explicit = {}
        for name, folder in dict(self.explicit).items():
            _check_name(str(name))
            p = Path(folder).expanduser()
            if not p.is_absolute() and self.base_dir is not None:
                p = Path(self.base_dir) / p
            explicit[str(name)] = p
        self.explicit = explicit

    def with_explicit(self, more: Mapping[str, str | os.PathLike],
                      base_dir: str | os.PathLike | None = None) -> 'PackageResolver':
        """
        Return a new resolver with ``more`` explicit folders added.

        (they win over this one's).
        """
        explicit = dict(self.explicit)
        for name, folder in more.items():
            p = Path(folder).expanduser()
            if not p.is_absolute() and base_dir is not None:
                p = Path(base_dir) / p
            explicit[str(name)] = p
        return PackageResolver(explicit, None, self.ament_prefix_path, self.ros_package_path)

    def key(self) -> tuple:
        """Return a hashable summary (to tell whether two resolvers would answer alike)."""
        return (tuple(sorted((k, str(v)) for k, v in self.explicit.items())),
                self.ament_prefix_path, self.ros_package_path)

    def find(self, name: str) -> Path:
        """
        Return the real path of package ``name``'s folder.

        Raises
        ------
        PackageNotFound : listing the places searched.
        PackageError : ``name`` is not a package name, or an explicit folder is missing.

        """
        _check_name(name)
        if name in self._cache:
            return self._cache[name]
        found = self._find(name)
        self._cache[name] = found
        return found

    def _find(self, name: str) -> Path:
        searched: list[str] = []
        if name in self.explicit:
            folder = self.explicit[name]
            if not folder.is_dir():
                raise PackageError(f'package {name!r}: the folder given for it, '
                                   f'{_short(str(folder))}, '
                                   'is not a folder')
            return folder.resolve()
        searched.append('explicit packages: ' + (', '.join(sorted(self.explicit)) or 'none'))
        if name == 'cage_ros':
            return _CAGE_ROS_DIR
        prefixes = [p for p in (self.ament_prefix_path or '').split(os.pathsep) if p]
        for prefix in prefixes:
            share = Path(prefix) / 'share'
            marker = share / 'ament_index' / 'resource_index' / 'packages' / name
            folder = share / name
            if (marker.is_file() or not (share / 'ament_index').is_dir()) and folder.is_dir():
                return folder.resolve()
            if marker.is_file():  # indexed but its share folder is missing
                continue
        searched.append('AMENT_PREFIX_PATH: ' + (', '.join(f'{p}/share/{name}' for p in prefixes)
                                                 or 'unset'))
        entries = [p for p in (self.ros_package_path or '').split(os.pathsep) if p]
        for entry in entries:
            hit = self._crawl(Path(entry), name)
            if hit is not None:
                return hit.resolve()
        searched.append('ROS_PACKAGE_PATH: ' + (', '.join(entries) or 'unset'))
        raise PackageNotFound(f'package {name!r} not found (searched '
                              f"{_short('; '.join(searched), 600)}); "
                              f'give its folder with packages: {{{name}: DIR}} in the scene, '
                              f"--package {name}=DIR or the node's packages parameter")

    @staticmethod
    def _crawl(root: Path, name: str) -> Path | None:
        """``root`` or a folder below it (breadth first, bounded) that is package ``name``."""
        try:
            if not root.is_dir():
                return None
        except OSError:
            return None
        level = [root]
        looked = 0
        for _depth in range(MAX_CRAWL_DEPTH + 1):
            nxt = []
            for folder in level:
                looked += 1
                if looked > MAX_CRAWL_DIRS:
                    return None
                declared = _package_xml_name(folder)
                if declared == name:
                    return folder
                if declared is not None:
                    continue  # a package: ROS does not look for packages inside packages
                try:
                    with os.scandir(folder) as it:
                        children = sorted(
                            e.path
                            for e in it
                            if e.is_dir(follow_symlinks=False) and not e.name.startswith('.')
                        )
                except OSError:
                    continue
                nxt.extend(Path(c) for c in children)
            level = nxt
            if not level:
                break
        return None
