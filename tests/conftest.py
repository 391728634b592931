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


def pytest_collection_modifyitems(items):
    """Modules with slow tests first, each module's tests kept together (its module fixtures
    made once): two workers then finish together instead of one waiting on a long test
    collected last (make test runs them all in about 15 minutes on 2 cores)."""
    slow = {item.module.__name__ for item in items if item.get_closest_marker("slow")}
    order = {id(item): k for k, item in enumerate(items)}
    items.sort(key=lambda item: (item.module.__name__ not in slow, order[id(item)]))
