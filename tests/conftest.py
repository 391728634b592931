"""Shared test set-up: each test module starts from formationkit's own registered parts.

A module that registers a user's law or measurement kind (a plugin file, a tutorial) would
otherwise leave it registered for the modules that run after it in the same worker, where
the tutorial registering the same name from its own copy of the file is refused.
"""

from __future__ import annotations

import sys

import pytest

from formationkit import registry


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
