"""Output places that keep their word: checked before a run, and a run's folder written whole.

A run's folder (``formationkit run --out DIR``, ``compare --out DIR``) is written into a
staging folder beside it (``.DIR.partial-<pid>-...``) and renamed onto ``DIR`` once every
file is in it, so a folder named ``DIR`` always holds one whole run: a failed or killed run
leaves ``DIR`` as it was, and the staging folder of a killed run is removed by the next run
into the same place. An existing ``DIR`` that holds files is refused unless ``force`` is
given, and even then only a folder that holds a formationkit result (``result.nc`` or
``compare.md``) is replaced, never a folder of other files.

Every check runs before the simulation, and each refusal is one
:class:`~formationkit.errors.FormationError` naming the option (``--out``) and the place.
Replacing an existing folder is two renames (the old folder aside, the new one in its
place): a kill between them leaves the old run in ``.DIR.old-<pid>-...`` and no ``DIR``,
never a mixture of two runs.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from formationkit.errors import FormationError

__all__ = ["check_output_file", "check_output_place", "output_folder", "writable_folder"]

RUN_MARKERS = ("result.nc", "compare.md")
"""Files whose presence makes a folder one that ``force`` may replace."""


def _place(path: str | os.PathLike, option: str) -> Path:
    text = os.fspath(path)
    if not str(text).strip():
        raise FormationError(f"must name a place to write, got {str(text)!r}", field=option)
    return Path(text)


def _under_a_file(path: Path, option: str) -> None:
    """Refuse a path one of whose existing ancestors is not a folder."""
    for parent in path.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise FormationError(f"{path} is under {parent}, which is a file", field=option)
            return


def writable_folder(folder: Path, option: str) -> Path:
    """Create ``folder`` (and its parents) and prove it writable with a temporary file."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".formationkit-probe-", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise FormationError(
            f"cannot write in {folder} ({err.strerror or type(err).__name__})", field=option
        ) from None
    return folder


def check_output_file(path: str | os.PathLike, option: str = "--out") -> Path:
    """``path`` as a file that can be written: not a folder, not under a file, its folder writable.

    An existing file is replaced (atomically, by the writer).
    """
    path = _place(path, option)
    if path.is_dir():
        raise FormationError(f"{path} is a folder; give a file name", field=option)
    _under_a_file(path, option)
    writable_folder(path.absolute().parent, option)
    return path


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: alive
        return True
    return True


def _remove_stale(parent: Path, name: str) -> None:
    """Remove staging and set-aside folders of ``name`` left by processes that are gone."""
    for kind in ("partial", "old"):
        for stale in parent.glob(f".{name}.{kind}-*"):
            pid = stale.name.removeprefix(f".{name}.{kind}-").split("-")[0]
            if pid.isdigit() and not _pid_alive(int(pid)):
                shutil.rmtree(stale, ignore_errors=True)


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextmanager
def output_folder(
    path: str | os.PathLike, *, force: bool = False, option: str = "--out"
) -> Iterator[Path]:
    """Check ``path`` now; yield a staging folder; on success it takes ``path``'s place whole.

    Raises FormationError (field ``option``), before anything runs, for an empty path, a
    path that is a file or under a file, a place that cannot be written, and an existing
    folder that holds files (unless ``force``, and then only a formationkit result's folder
    is replaced). On an exception in the block the staging folder is removed and ``path``
    is left as it was.
    """
    path = _place(path, option)
    if Path(os.path.normpath(path)).name in ("", ".."):
        raise FormationError(
            f"{str(path)!r} cannot be written whole (it is the current folder or above it); "
            "name a folder of its own",
            field=option,
        )
    if path.exists() and not path.is_dir():
        raise FormationError(f"{path} is a file, not a folder", field=option)
    _under_a_file(path, option)
    if path.is_dir() and any(path.iterdir()):
        if not force:
            raise FormationError(
                f"{path} exists and holds files; a run's folder is written whole: choose "
                "another place, or add --force to replace it",
                field=option,
            )
        if not any((path / marker).is_file() for marker in RUN_MARKERS):
            raise FormationError(
                f"{path} holds files that are not a formationkit result; --force replaces "
                f"only a folder holding {' or '.join(RUN_MARKERS)}",
                field=option,
            )
    parent = writable_folder(path.absolute().parent, option)
    _remove_stale(parent, path.name)
    stage = Path(tempfile.mkdtemp(prefix=f".{path.name}.partial-{os.getpid()}-", dir=parent))
    try:
        yield stage
        os.chmod(stage, 0o777 & ~_umask())  # mkdtemp's 0700 would hide results
        if path.is_dir() and not any(path.iterdir()):
            path.rmdir()
        if path.exists():
            aside = Path(tempfile.mkdtemp(prefix=f".{path.name}.old-{os.getpid()}-", dir=parent))
            os.replace(path, aside / path.name)
            os.replace(stage, path)
            shutil.rmtree(aside, ignore_errors=True)
        else:
            os.replace(stage, path)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise


def check_output_place(path: str | os.PathLike, option: str = "--out") -> Path:
    """``path`` as a folder that may exist and that a command will write into (a sweep's
    store, a results folder); nothing is created.

    Raises FormationError (field ``option``) for an empty path, a file, a path under a
    file, or a place whose nearest existing folder cannot be written.
    """
    path = _place(path, option)
    if path.exists() and not path.is_dir():
        raise FormationError(f"{path} is a file, not a folder", field=option)
    _under_a_file(path, option)
    existing = next(p for p in (path.absolute(), *path.absolute().parents) if p.exists())
    writable_folder(existing, option)
    return path
