"""Infinitesimal motions and flexes, against closed forms and PyRigi 1.3.0's frameworks."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from formationkit.errors import GraphError
from formationkit.graphs import rigidity_matrix, rigidity_rank_target
from formationkit.graphs.motions import nontrivial_flexes, trivial_motions
from tests.test_cli import cli

SQUARE = [(1, 2), (2, 3), (3, 4), (4, 1)]
UNIT_SQUARE = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]


def test_the_square_has_one_flex_the_shear():
    (flex,) = nontrivial_flexes(SQUARE, UNIT_SQUARE)
    # the only flex of the unit square keeps every side: (1,1)-scaled diagonal shear
    shear = np.array([[-1, -1], [-1, 1], [1, 1], [1, -1]]) / np.sqrt(8)
    assert abs(abs(float(np.sum(flex * shear))) - 1) < 1e-12
    assert np.abs(rigidity_matrix(SQUARE, UNIT_SQUARE) @ flex.reshape(-1)).max() < 1e-12
    assert nontrivial_flexes([*SQUARE, (1, 3)], UNIT_SQUARE).shape == (0, 4, 2)


@pytest.mark.parametrize(
    ("positions", "count"),
    [
        (np.random.default_rng(0).normal(size=(5, 2)), 3),
        (np.random.default_rng(1).normal(size=(5, 3)), 6),
        ([[0, 0, 0], [1, 0, 0], [3, 0, 0]], 5),  # collinear in 3D: the axis rotation is no motion
        ([[0, 0], [0, 0]], 2),  # one point: translations only
    ],
)
def test_trivial_motions_are_orthonormal_and_keep_every_distance(positions, count):
    basis = trivial_motions(positions)
    n, d = np.asarray(positions).shape
    assert basis.shape == (count, n, d)
    flat = basis.reshape(count, -1)
    np.testing.assert_allclose(flat @ flat.T, np.eye(count), atol=1e-12)
    complete = list(itertools.combinations(range(1, n + 1), 2))
    r = rigidity_matrix(complete, positions)
    assert np.abs(r @ flat.T).max() < 1e-10  # no distance changes, even of non-edges


def _span_rank(*bases):
    return np.linalg.matrix_rank(np.vstack([b.reshape(len(b), -1) for b in bases if len(b)]), 1e-8)


@pytest.mark.parametrize("seed", range(12))
def test_flexes_span_what_pyrigi_finds(seed):
    """Random sparse graphs at random positions: the flexes and the trivial motions span the
    null space of R(p), as PyRigi's non-trivial flexes and its trivial ones do."""
    from pyrigi import Framework, Graph

    rng = np.random.default_rng(seed)
    dim = 2 if seed % 3 else 3
    n = int(rng.integers(4, 8))
    pairs = list(itertools.combinations(range(1, n + 1), 2))
    m = int(rng.integers(n - 1, max(n, rigidity_rank_target(n, dim)) + 1))
    edges = [pairs[k] for k in rng.choice(len(pairs), size=min(m, len(pairs)), replace=False)]
    p = rng.normal(size=(n, dim))
    ours = nontrivial_flexes(edges, p)
    graph = Graph.from_vertices_and_edges(list(range(1, n + 1)), [list(e) for e in edges])
    framework = Framework(graph, {k + 1: list(p[k]) for k in range(n)})
    theirs = [np.array(v, dtype=float).reshape(-1) for v in
              framework.nontrivial_inf_flexes(numerical=True)]  # fmt: skip
    theirs = np.array(theirs).reshape(len(theirs), n, dim) if theirs else np.zeros((0, n, dim))
    trivial = trivial_motions(p)
    null_dim = n * dim - np.linalg.matrix_rank(rigidity_matrix(edges, p), 1e-9)
    print(seed, dim, n, len(edges), "flexes", len(ours), "pyrigi", len(theirs))
    assert len(ours) == len(theirs) == null_dim - len(trivial)
    assert _span_rank(ours, trivial) == _span_rank(ours, theirs, trivial) == null_dim
    if len(ours):
        flat = ours.reshape(len(ours), -1)
        np.testing.assert_allclose(flat @ flat.T, np.eye(len(ours)), atol=1e-9)
        assert np.abs(flat @ trivial.reshape(len(trivial), -1).T).max() < 1e-9


def test_bad_input_is_refused():
    with pytest.raises(GraphError, match="tol"):
        nontrivial_flexes(SQUARE, UNIT_SQUARE, tol=2)
    with pytest.raises(GraphError):
        nontrivial_flexes([(1, 5)], UNIT_SQUARE)


def test_graph_shows_the_flexes_of_a_formation_that_is_not_rigid(monkeypatch, capsys, tmp_path):
    path = tmp_path / "square.toml"
    path.write_text(
        "[formation]\nedges = [[2, 1], [3, 2], [4, 3], [4, 1]]\n"
        "shape = [[0, 0], [1, 0], [1, 1], [0, 1]]\n"
    )
    plot = tmp_path / "square.png"
    code, stdout, stderr = cli(monkeypatch, capsys, "graph", path, "--plot", plot)
    assert code == 0, stderr
    assert "infinitesimally rigid at formation.shape" in stdout and "1 flex" in stdout
    assert "flex 1" in stdout and "agent 4" in stdout
    from PIL import Image

    with Image.open(plot) as image:
        assert image.size[0] > 300 and image.size[1] > 300
        colours = image.convert("RGB").getcolors(maxcolors=1 << 20)
    assert len(colours) > 10  # drawn, not blank
    code, stdout, _ = cli(monkeypatch, capsys, "graph", "fig3.6")
    assert code == 0 and "infinitesimally rigid at formation.shape" in stdout
    assert "flex 1" not in stdout
