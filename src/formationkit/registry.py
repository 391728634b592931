"""Registries of laws, plants, measurement kinds and solvers: how a name in a file becomes a part.

A scenario or sweep file only *names* registered parts (``[law] name``, ``[plant]
model``, the kinds a law measures, ``[simulation] method``): reading a file never imports
or runs code. Parts are registered

* in Python, with :func:`register_law`, :func:`register_plant`,
  :func:`register_measurement` and :func:`register_solver` (each usable as a class
  decorator);
* by an installed package, through the entry-point groups ``formationkit.laws``,
  ``formationkit.plants``, ``formationkit.measurements`` and ``formationkit.solvers``
  (each entry point names a class, ``"package.module:ClassName"``; it is imported when
  its name is first looked up). formationkit registers its own
  parts this way (its ``pyproject.toml``), so a built-in part travels exactly the path
  a user's does;
* from a file, with :func:`load_plugin` (``--plugin FILE.py`` on every command): the
  file is imported as a module, and its ``register_*`` calls run. This runs the file's
  code, which the user asked for by naming it on the command line.
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import sys
import threading
from importlib.metadata import entry_points
from pathlib import Path

from formationkit.errors import FormationError


class Registry:
    """Name -> class for one role (law, plant or measurement kind).

    Parameters
    ----------
    role:
        What the parts are, for messages (``"law"``).
    group:
        The entry-point group of installed packages (``"formationkit.laws"``).
    base:
        ``"module:Class"`` of the role's abstract base; registered classes must be
        concrete subclasses of it.
    """

    def __init__(self, role: str, group: str, base: str):
        self.role = role
        self.group = group
        self._base_path = base
        self._classes: dict[str, type] = {}
        self._pending: dict[str, object] | None = None  # entry points not yet imported
        self._lock = threading.RLock()  # threads may look parts up for the first time at once

    def _base(self) -> type:
        module, _, name = self._base_path.partition(":")
        return getattr(importlib.import_module(module), name)

    def _entry_points(self) -> dict[str, object]:
        with self._lock:
            if self._pending is None:
                pending = {}
                for ep in entry_points(group=self.group):
                    pending.setdefault(ep.name, ep)
                self._pending = pending
            return self._pending

    def register(self, cls: type) -> type:
        """Register ``cls`` under its ``name`` class variable; returns ``cls`` (a decorator).

        Raises FormationError if ``cls`` is not a concrete subclass of the role's base,
        has no ``name``, or its name is taken by another class.
        """
        with self._lock:
            return self._register(cls)

    def _register(self, cls: type) -> type:
        base = self._base()
        if not (isinstance(cls, type) and issubclass(cls, base)):
            raise FormationError(
                f"register_{self.role}: {cls!r} is not a subclass of {base.__qualname__}"
            )
        missing = sorted(
            set(getattr(cls, "__abstractmethods__", ()))
            | set(getattr(cls, "__abstractclassvars__", ()))
            | set(getattr(cls, "__abstractvars__", ()))
        )
        if missing or inspect.isabstract(cls):
            raise FormationError(
                f"register_{self.role}: {cls.__qualname__} is abstract; it must give "
                f"{', '.join(missing)}"
            )
        name = cls.name
        if not (isinstance(name, str) and name.strip() and name == name.strip()):
            raise FormationError(
                f"register_{self.role}: {cls.__qualname__}.name must be a non-empty name, "
                f"got {name!r}"
            )
        have = self._classes.get(name)
        if have is not None and not _same_class(have, cls):
            raise FormationError(
                f"register_{self.role}: the name {name!r} is taken by "
                f"{have.__module__}.{have.__qualname__}"
            )
        ep = self._entry_points().get(name)
        if have is None and ep is not None and ep.value != f"{cls.__module__}:{cls.__qualname__}":
            where = ep.value.replace(":", ".")
            raise FormationError(
                f"register_{self.role}: the name {name!r} is taken by {where} (an installed "
                "entry point)"
            )
        self._classes[name] = cls
        return cls

    def get(self, name: str) -> type:
        """The class registered as ``name`` (importing its entry point the first time).

        Raises FormationError naming the known names when there is none.
        """
        with self._lock:
            return self._get(name)

    def _get(self, name: str) -> type:
        if name not in self._classes:
            ep = self._entry_points().get(name)
            if ep is not None:
                try:
                    cls = ep.load()
                except Exception as err:  # a broken plugin package: say which
                    raise FormationError(
                        f"{self.role} {name!r}: its entry point {ep.value!r} "
                        f"does not load ({type(err).__name__}: {err})"
                    ) from None
                self.register(cls)
                if cls.name != name:
                    raise FormationError(
                        f"{self.role} {name!r}: entry point {ep.value!r} names a class whose "
                        f"name is {cls.name!r}"
                    )
        try:
            return self._classes[name]
        except KeyError:
            raise FormationError(
                f"unknown {self.role} {name!r}, expected one of {self.names()}"
            ) from None

    def names(self) -> list[str]:
        """Every registered name, and those of installed entry points, sorted."""
        return sorted(set(self._classes) | set(self._entry_points()))

    def classes(self) -> list[type]:
        """Every registered class (importing every entry point), in name order."""
        return [self.get(name) for name in self.names()]

    def unregister(self, name: str) -> None:
        """Forget ``name`` (registered in Python; an entry point stays installed)."""
        self._classes.pop(name, None)


def _same_class(a: type, b: type) -> bool:
    """True if ``a`` and ``b`` are one class, or the same class loaded twice from one file."""
    if a is b:
        return True
    return a.__module__ == b.__module__ and a.__qualname__ == b.__qualname__


LAWS = Registry("law", "formationkit.laws", "formationkit.control.law:Law")
PLANTS = Registry("plant", "formationkit.plants", "formationkit.dynamics.plant:Plant")
MEASUREMENTS = Registry(
    "measurement", "formationkit.measurements", "formationkit.measurements:Measurement"
)
SOLVERS = Registry("solver", "formationkit.solvers", "formationkit.sim.solvers:Solver")


def register_law(cls: type) -> type:
    """Register a final :class:`formationkit.control.Law` subclass under its ``name``."""
    return LAWS.register(cls)


def register_plant(cls: type) -> type:
    """Register a final :class:`formationkit.dynamics.Plant` subclass under its ``name``."""
    return PLANTS.register(cls)


def register_solver(cls: type) -> type:
    """Register a final :class:`formationkit.sim.solvers.Solver` subclass under its ``name``.

    A scenario's ``simulation.method`` names it; :meth:`~formationkit.sim.solvers.Solver.
    from_simulation` makes it from the ``[simulation]`` table.
    """
    return SOLVERS.register(cls)


def register_measurement(cls: type) -> type:
    """Register a final :class:`formationkit.measurements.Measurement` kind under its ``name``.

    Refused also when its ``rows`` is not one of ``"agent"``, ``"edge"``, ``"station"``.
    """
    cls = MEASUREMENTS.register(cls)
    if cls.rows not in cls.ROWS:
        MEASUREMENTS.unregister(cls.name)
        raise FormationError(
            f"register_measurement: {cls.__qualname__}.rows must be one of {cls.ROWS}, got "
            f"{cls.rows!r}"
        )
    return cls


_LOADED: list[str] = []
"""Resolved paths of the plugin files loaded in this process, in load order."""


def loaded_plugins() -> tuple[str, ...]:
    """The plugin files this process has loaded (worker processes load them too)."""
    return tuple(_LOADED)


def load_plugins(paths) -> None:
    """:func:`load_plugin` of each path, in order (a worker process's initializer)."""
    for path in paths:
        load_plugin(path)


def load_plugin(path: str | Path):
    """Import the Python file ``path`` as a module, so that its ``register_*`` calls run.

    The same file loaded twice is imported once. Raises FormationError naming the
    file when it does not exist, is not a ``.py`` file, or fails on import (with
    the exception's type and message, no traceback).
    """
    path = Path(path)
    if path.suffix != ".py":
        raise FormationError(f"--plugin {path}: expected a Python file ending in .py")
    if not path.is_file():
        raise FormationError(f"--plugin {path}: no such file")
    resolved = path.resolve()
    digest = hashlib.sha1(str(resolved).encode()).hexdigest()[:12]
    module_name = f"formationkit_plugin_{resolved.stem}_{digest}"
    if module_name in sys.modules:
        return sys.modules[module_name]
    if str(resolved) not in _LOADED:
        _LOADED.append(str(resolved))
    spec = importlib.util.spec_from_file_location(module_name, resolved)
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    try:
        spec.loader.exec_module(module)
    except FormationError as err:
        del sys.modules[module_name]
        _LOADED.remove(str(resolved))
        raise FormationError(f"--plugin {path}: {err}") from None
    except Exception as err:
        del sys.modules[module_name]
        _LOADED.remove(str(resolved))
        where = _line_of(err, resolved)
        raise FormationError(
            f"--plugin {path}{where}: {type(err).__name__}: {err}".rstrip(": ")
        ) from None
    return module


def _line_of(err: BaseException, file: Path) -> str:
    """``", line N"`` of the deepest frame of ``err``'s traceback in ``file``, or ``""``."""
    tb, line = err.__traceback__, None
    while tb is not None:
        if Path(tb.tb_frame.f_code.co_filename).resolve() == file:
            line = tb.tb_lineno
        tb = tb.tb_next
    if line is None and isinstance(err, SyntaxError) and err.lineno:
        line = err.lineno
    return "" if line is None else f", line {line}"
