"""
What the ``cage-ros`` commands share (:mod:`cage_ros.tools.cli`, :mod:`cage_ros.tools.render`).

A progress bar and "load a scene file and answer it". Imports nothing heavy at module level.
"""

from __future__ import annotations

from pathlib import Path
import sys


class Progress:
    """A one-line progress bar on stderr, shown only when stderr is a terminal."""

    def __init__(self, label: str, enabled: bool | None = None):
        self.label = label
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.shown = False

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled or total <= 0:
            return
        width = 30
        filled = int(width * done / total)
        sys.stderr.write(f"\r{self.label} [{'#' * filled}{'.' * (width - filled)}] {done}/{total}")
        sys.stderr.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown:
            sys.stderr.write('\n')
            sys.stderr.flush()


def run_scene(path: str | Path, mode: str | None = None, orientations: int | None = None,
              progress=None, description=None):
    """
    Load a scene file and answer it; returns ``(scene, result)``.

    ``description``: the ``--package`` / ``--xacro-arg`` options
    (:class:`cage_ros.model.description.DescriptionOptions`).
    """
    from dataclasses import replace

    from ..engine.query import check_cage
    from ..model.scene import load_scene

    scene = load_scene(path, description)
    grid = scene.grid if orientations is None else replace(scene.grid, orientations=orientations)
    result = check_cage(scene.geometry(), scene.obj, scene.position, scene.orientation, grid=grid,
                        mode=mode or scene.mode, progress=progress)
    return scene, result
