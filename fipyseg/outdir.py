"""Output folders that never cost a user a file.

Every folder fipyseg writes (a run, a mesh, a calibration) holds a marker
file, :data:`MARKER`. The rules, applied before any work starts:

- the target is resolved first (``..`` and symbolic links), and may not be
  the file-system root, the home folder, the current folder or an ancestor
  of any of them;
- an existing non-empty target is replaced only when asked
  (``--overwrite``/``--force``) *and* it carries the marker: a folder
  fipyseg did not write is never replaced;
- a run works in a staging folder beside the target (never inside it) and
  moves it into place only when it has finished; an earlier result is moved
  aside first and deleted only once the new one is in place.

Path problems (under a file, no permission) are reported as one line
(:class:`~fipyseg.errors.SceneError`) before anything is written.
"""

from __future__ import annotations

import datetime
import json
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from .errors import FipysegError, SceneError

#: the marker file of every folder fipyseg writes
MARKER = ".fipyseg"


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("fipyseg")
    except PackageNotFoundError:  # a source tree that is not installed
        return "unknown"


def resolve_target(out: str | Path, option: str = "--out") -> Path:
    """The absolute, symlink-free path of an output folder; refuses the places a result may never replace.

    Raises
    ------
    SceneError
        For an empty path, ``/``, the home folder, the current folder or an
        ancestor of one of them, a path under a file, or a place this user
        cannot write in.
    """
    if str(out).strip() == "":
        raise SceneError(option, "is empty: name a new folder for the results")
    target = Path(out).expanduser().resolve()
    cwd = Path.cwd().resolve()
    home = Path.home().resolve()
    if target.parent == target:
        raise SceneError(option, f"{str(out)!r} is the file-system root: name a new folder for the results")
    for place, what in ((cwd, "the current folder"), (home, "the home folder")):
        if place == target or place.is_relative_to(target):
            whose = what if place == target else f"an ancestor of {what}"
            raise SceneError(option, f"{str(out)!r} is {whose} ({target}): name a new folder for the results")
    existing = target
    while not existing.exists():
        if existing.is_symlink():  # a dangling link on the way
            raise SceneError(option, f"{str(out)!r} goes through the broken link {str(existing)!r}")
        existing = existing.parent
    if not existing.is_dir():
        where = "is" if existing == target else "is under"
        raise SceneError(option, f"{str(out)!r} {where} the file {str(existing)!r}, not a folder")
    writable_in = existing.parent if existing == target else existing
    if not os.access(writable_in, os.W_OK | os.X_OK):
        raise SceneError(option, f"cannot write in {str(writable_in)!r} (permission denied)")
    return target


def is_fipyseg_folder(folder: Path) -> bool:
    """True when ``folder`` carries fipyseg's marker (it was written by fipyseg)."""
    marker = Path(folder) / MARKER
    if not marker.is_file() or marker.is_symlink():
        return False
    try:
        return json.loads(marker.read_text(encoding="utf-8")).get("written_by") == "fipyseg"
    except (OSError, ValueError, AttributeError):
        return False


def marker_kind(folder: Path) -> str | None:
    """The kind of result fipyseg's marker in ``folder`` names (``run``, ``mesh``, ...), None without one."""
    if not is_fipyseg_folder(folder):
        return None
    return json.loads((Path(folder) / MARKER).read_text(encoding="utf-8")).get("kind")


def write_marker(folder: Path, kind: str) -> None:
    """Mark ``folder`` as written by fipyseg (``kind``: ``run``, ``mesh``, ``calibration``, ...)."""
    info = {
        "written_by": "fipyseg",
        "version": _version(),
        "kind": kind,
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }
    (Path(folder) / MARKER).write_text(json.dumps(info) + "\n", encoding="utf-8")


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` through a hidden temporary file beside it: never half-written."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def _is_empty_dir(folder: Path) -> bool:
    return folder.is_dir() and not folder.is_symlink() and not any(folder.iterdir())


def check_target(out: str | Path, replace: bool, option: str = "--out", flag: str = "--overwrite") -> Path:
    """Check that results may be written to ``out``; return its resolved path.

    A missing or empty folder is fine. An existing non-empty one needs
    ``replace`` (the command's ``flag``) and fipyseg's marker.
    """
    target = resolve_target(out, option)
    if target.exists() and not target.is_dir():
        raise SceneError(option, f"{str(out)!r} exists and is not a folder")
    if target.is_dir() and not _is_empty_dir(target):
        if not replace:
            raise SceneError(option, f"{str(out)!r} exists and is not empty (use {flag} to replace an earlier result)")
        if not is_fipyseg_folder(target):
            raise SceneError(
                option,
                f"{str(out)!r} was not written by fipyseg (no {MARKER} marker): {flag} replaces only fipyseg's own "
                "results; choose another folder",
            )
    return target


def staging_dir(target: Path) -> Path:
    """The sibling folder where results for ``target`` are written until they are complete."""
    target = Path(target)
    return target.parent / f".{target.name}.partial"


def new_stage(target: Path, kind: str) -> Path:
    """Create the (marked) staging folder beside ``target``; an earlier one is removed only if fipyseg wrote it."""
    stage = staging_dir(target)
    if stage.is_symlink() or (stage.exists() and not (_is_empty_dir(stage) or is_fipyseg_folder(stage))):
        raise SceneError("--out", f"{str(stage)!r} is in the way and was not written by fipyseg: move it away")
    if stage.exists():
        shutil.rmtree(stage)
    try:
        stage.mkdir(parents=True)
        write_marker(stage, kind)
    except OSError as exc:
        shutil.rmtree(stage, ignore_errors=True)
        raise SceneError("--out", f"cannot create {str(stage)!r}: {exc.strerror or exc}") from None
    return stage


def remove_stage(stage: Path) -> None:
    """Delete a staging folder, only if fipyseg wrote it."""
    if stage.is_dir() and not stage.is_symlink() and (is_fipyseg_folder(stage) or _is_empty_dir(stage)):
        shutil.rmtree(stage, ignore_errors=True)


def publish(stage: Path, target: Path, replace: bool) -> None:
    """Move a finished ``stage`` into place as ``target``.

    The target's state is checked again (it may have changed during a long
    run): a non-empty target is replaced only with ``replace`` and the
    marker, and then only after the new result is in place. Otherwise the
    results stay in ``stage`` and :class:`~fipyseg.errors.FipysegError` says so.
    """
    if target.is_symlink() or (target.exists() and not target.is_dir()):
        raise FipysegError(f"{str(target)!r} changed during the run; the results are kept in {str(stage)!r}")
    if not target.exists() or _is_empty_dir(target):
        os.replace(stage, target)
        return
    if not (replace and is_fipyseg_folder(target)):
        raise FipysegError(
            f"{str(target)!r} was filled during the run by something other than an earlier fipyseg result; "
            f"the results are kept in {str(stage)!r}"
        )
    old = target.parent / f".{target.name}.replaced-{os.getpid()}"
    os.replace(target, old)
    os.replace(stage, target)
    shutil.rmtree(old, ignore_errors=True)


@contextmanager
def staged_output(
    out: str | Path, replace: bool, kind: str, option: str = "--out", flag: str = "--overwrite"
) -> Iterator[Path]:
    """Write results for ``out`` in a staging folder (yielded) and move it into place when the block succeeds.

    The checks of :func:`check_target` run first; on any error or interrupt
    the staging folder is removed and ``out`` is left as it was.
    """
    target = check_target(out, replace, option, flag)
    stage = new_stage(target, kind)
    try:
        yield stage
    except BaseException:
        remove_stage(stage)
        raise
    publish(stage, target, replace)
