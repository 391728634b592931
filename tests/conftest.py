"""Shared test set-up: each test module starts from formationkit's own registered parts.

A module that registers a user's law or measurement kind (a plugin file, a tutorial) would
otherwise leave it registered for the modules that run after it in the same worker, where
the tutorial registering the same name from its own copy of the file is refused.
"""

from __future__ import annotations

import pytest

from formationkit.registry import LAWS, MEASUREMENTS, PLANTS, SOLVERS


@pytest.fixture(autouse=True, scope="module")
def registries_as_they_were():
    """Restore every registry after the module to what it held before it."""
    registries = (LAWS, PLANTS, MEASUREMENTS, SOLVERS)
    saved = [dict(r._classes) for r in registries]
    yield
    for registry, classes in zip(registries, saved, strict=True):
        registry._classes.clear()
        registry._classes.update(classes)
