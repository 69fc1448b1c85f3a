"""Plugins: a user's submodels, K laws, percolation and diffusion models, picked by name like the built-ins.

A plugin is a Python file or an importable module whose classes subclass
a role's class with a ``name`` (:mod:`fipyseg.core.registry`); importing it
registers them. Three ways load one:

- ``--plugin FILE.py|module`` on the commands that build scenes (``run``,
  ``calibrate``, ``convergence``, ``stress``);
- a scene file's ``[plugins]`` table, ``load = ["my_laws.py", "package.module"]``
  (files relative to the scene file);
- an installed package's entry point in the group ``fipyseg.plugins``
  (:data:`ENTRY_POINT_GROUP`), loaded whenever a scene is validated.

Every resolved scene records what it loaded, files as absolute paths, in
its ``[plugins]`` table, so that its ``scene.toml`` re-runs (and a study's
worker processes rebuild it) with the same classes. A file is imported
once per process, however often it is named.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import importlib.util
import sys
from collections.abc import Sequence
from importlib.metadata import entry_points
from pathlib import Path

from .errors import SceneError

#: the entry-point group of installed plugins
ENTRY_POINT_GROUP = "fipyseg.plugins"
#: the scene key that lists plugins (a list of files and module names)
SCENE_KEY = ("plugins", "load")

_loaded_files: dict[Path, str] = {}  # resolved path -> the module name it was imported as
_entry_points_loaded = False


def is_file_spec(spec: str) -> bool:
    """True if ``spec`` names a Python file (``.py``, or a path), False for a module name."""
    return spec.endswith(".py") or "/" in spec or "\\" in spec


def absolute_spec(spec: str, base: Path | None = None) -> str:
    """``spec`` with a file made absolute (relative to ``base``, default the current folder)."""
    if not is_file_spec(spec):
        return spec
    path = Path(spec).expanduser()
    if not path.is_absolute():
        path = (base or Path.cwd()) / path
    return str(path.resolve())


def load_plugin(spec: str, field: str = "--plugin") -> str:
    """Import the plugin ``spec`` (an absolute or relative file, or a module name); return it absolute.

    Raises
    ------
    SceneError
        Naming ``field`` when the file does not exist or the import fails (one line).
    """
    spec = spec.strip()
    if not spec:
        raise SceneError(field, "is empty (expected FILE.py or a module name)")
    absolute = absolute_spec(spec)
    try:
        if is_file_spec(absolute):
            _import_file(Path(absolute), field)
        else:
            importlib.import_module(absolute)
    except SceneError:
        raise
    except Exception as exc:  # a plugin's own error: named, in one line
        text = " ".join(str(exc).split()) or type(exc).__name__
        raise SceneError(field, f"cannot load plugin {spec!r}: {type(exc).__name__}: {text}") from None
    return absolute


def _import_file(path: Path, field: str) -> None:
    if path in _loaded_files:
        return
    if not path.is_file():
        raise SceneError(field, f"plugin file {str(path)!r} does not exist")
    digest = hashlib.sha256(str(path).encode()).hexdigest()[:12]
    name = f"fipyseg_plugin_{path.stem}_{digest}"
    module_spec = importlib.util.spec_from_file_location(name, path)
    if module_spec is None or module_spec.loader is None:
        raise SceneError(field, f"plugin file {str(path)!r} is not a Python module")
    module = importlib.util.module_from_spec(module_spec)
    sys.modules[name] = module
    try:
        module_spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    _loaded_files[path] = name


def load_plugins(specs: Sequence[str], field: str = "--plugin") -> list[str]:
    """Import every plugin of ``specs`` (see :func:`load_plugin`); their absolute specs, in order, once each."""
    out: list[str] = []
    for spec in specs:
        absolute = load_plugin(spec, field)
        if absolute not in out:
            out.append(absolute)
    return out


def load_entry_points() -> None:
    """Import the installed plugins of :data:`ENTRY_POINT_GROUP`, once per process.

    A plugin that fails to import is reported on stderr in one line and
    skipped: its names are then refused like any unknown name.
    """
    global _entry_points_loaded
    if _entry_points_loaded:
        return
    _entry_points_loaded = True
    for point in entry_points(group=ENTRY_POINT_GROUP):
        try:
            point.load()
        except Exception as exc:  # one broken installed package must not stop every run
            text = " ".join(str(exc).split()) or type(exc).__name__
            sys.stderr.write(f"fipyseg: warning: plugin entry point {point.name!r} not loaded: {text}\n")


def assignment(specs: Sequence[str]) -> str:
    """The ``--set`` assignment that adds ``specs`` (absolute) to a scene's plugins."""
    import tomli_w

    quoted = ", ".join(tomli_w.dumps({"v": spec}).partition("=")[2].strip() for spec in specs)
    return f"{'.'.join(SCENE_KEY)}=[{quoted}]"


def command_line_assignments(specs: Sequence[str] | None) -> list[str]:
    """Load the plugins given with ``--plugin`` now and return the assignment that records them (or [])."""
    if not specs:
        return []
    return [assignment(load_plugins(specs))]


def add_option(parser: argparse.ArgumentParser) -> None:
    """``--plugin FILE.py|module`` (repeatable) on a command's parser."""
    parser.add_argument(
        "--plugin",
        dest="plugins",
        action="append",
        default=[],
        metavar="FILE.py|MODULE",
        help="load a plugin's classes first (submodels, K laws, percolation and diffusion models, outlet laws, cases, "
        "solver backends; repeatable)",
    )
