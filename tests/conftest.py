"""Shared test set-up: each test module starts from formationkit's own registered parts.

A module that registers a user's law or measurement kind (a plugin file, a tutorial) would
otherwise leave it registered for the modules that run after it in the same worker, where
the tutorial registering the same name from its own copy of the file is refused.

One run of the suite shares one persistent XLA compilation cache, new for the run (its
workers and the processes they start, the CLI's and the deploy's agents, compile the same
programs again and again): :func:`_one_compilation_cache`. It is removed when the run ends.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path

import pytest

from formationkit import registry

CACHE = "JAX_COMPILATION_CACHE_DIR"


def _one_compilation_cache() -> None:
    """Point this process (and the ones it starts) at the run's compilation cache, unless the
    environment names one: a folder of its own per run (xdist's run id, or this process)."""
    if CACHE in os.environ:
        return
    run = os.environ.get("PYTEST_XDIST_TESTRUNUID") or f"pid{os.getpid()}"
    os.environ[CACHE] = str(Path(tempfile.gettempdir()) / f"formationkit-tests-xla-{run}")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    os.environ["FORMATIONKIT_TESTS_OWN_CACHE"] = "1"
    if "jax" in sys.modules:
        jax = sys.modules["jax"]
        jax.config.update("jax_compilation_cache_dir", os.environ[CACHE])
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


_one_compilation_cache()


def pytest_sessionfinish(session):
    """The run's own cache goes when the run ends (in the controller, not in a worker)."""
    if hasattr(session.config, "workerinput") or not os.environ.get("FORMATIONKIT_TESTS_OWN_CACHE"):
        return
    shutil.rmtree(os.environ[CACHE], ignore_errors=True)


@pytest.fixture(autouse=True, scope="module")
def registries_as_they_were():
    """After the module, every registry holds what it held before it; the plugin files it
    loaded are forgotten (unimported, and off the list that worker processes load again),
    so that a later module loading the same file imports and registers it afresh."""
    registries = (registry.LAWS, registry.PLANTS, registry.MEASUREMENTS, registry.SOLVERS)
    saved = [dict(r._classes) for r in registries]
    loaded = list(registry._LOADED)
    modules = set(sys.modules)
    yield
    for parts, classes in zip(registries, saved, strict=True):
        parts._classes.clear()
        parts._classes.update(classes)
    registry._LOADED[:] = loaded
    for name in set(sys.modules) - modules:
        if name.startswith("formationkit_plugin_"):
            del sys.modules[name]
