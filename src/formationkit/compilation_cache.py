"""XLA's persistent compilation cache for the ``formationkit`` command: a loop compiled once is
loaded from disk the next time.

Much of a run's time is the compile of its loop (``ch5-3d`` on a 2-core machine: about 17 s
of compile for 4-6 s of solving). The ``formationkit`` command calls
:func:`enable_compilation_cache` before anything imports jax, so every run, sweep and
reproduce, and every process they start (sweep and reproduce workers, deployment agents:
they inherit the environment), keeps its compiled programs on disk, and the next run of
the same programs loads them. jax keys each entry by the program, the jax and jaxlib
versions, the backend and the compile options, so a loaded executable is the one the
compile would make: results are bit-identical.

Where it lives, first match wins:

* ``JAX_COMPILATION_CACHE_DIR`` (jax's own variable) when set: left to jax;
* ``FORMATIONKIT_COMPILATION_CACHE``: a folder, or ``off`` for no cache;
* else ``$XDG_CACHE_HOME/formationkit/xla`` (``~/.cache/formationkit/xla``).

Every compile is kept (jax's ``JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS`` is 0 unless set),
and jax evicts the least recently used entries beyond :data:`MAX_BYTES`. Python code that
uses formationkit as a library decides for itself (jax's own options).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

VARIABLE = "FORMATIONKIT_COMPILATION_CACHE"
MAX_BYTES = 2 * 1024**3
"""The cache's size, beyond which jax evicts the least recently used entries."""
_OPTIONS = {
    "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
    "JAX_COMPILATION_CACHE_MAX_SIZE": str(MAX_BYTES),
}


def cache_folder() -> Path | None:
    """The folder :func:`enable_compilation_cache` would use, or None (``off``, or
    ``JAX_COMPILATION_CACHE_DIR`` chose already)."""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return None
    chosen = os.environ.get(VARIABLE, "").strip()
    if chosen.lower() == "off":
        return None
    if chosen:
        return Path(chosen).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "formationkit" / "xla"


def enable_compilation_cache() -> Path | None:
    """Turn jax's persistent compilation cache on at :func:`cache_folder`, for this process
    and the ones it starts (through their environment); that folder, or None when there is
    none to set.

    A folder that cannot be created leaves the cache off: a run is never refused for it.
    """
    folder = cache_folder()
    if folder is None:
        return None
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(folder)
    for name, value in _OPTIONS.items():
        os.environ.setdefault(name, value)
    if "jax" in sys.modules:  # imported already: its options read the environment no more
        import jax

        jax.config.update("jax_compilation_cache_dir", str(folder))
        for name in _OPTIONS:
            option, text = name.lower(), os.environ[name]
            jax.config.update(option, type(getattr(jax.config, option))(text))
    return folder
