"""Formation graphs and their theory (thesis chapter 2): NumPy, SciPy and NetworkX only.

* :mod:`~formationkit.graphs.formation`: :class:`FormationGraph` over agents
  ``1..N``, degrees, DOF, cycles, sensing graph; input helpers.
* :mod:`~formationkit.graphs.rigidity`: rigidity matrix, infinitesimal,
  generic (pebble game / exact random rank) and minimal rigidity.
* :mod:`~formationkit.graphs.motions`: trivial motions and a basis of the flexes of a
  realisation that is not infinitesimally rigid.
* :mod:`~formationkit.graphs.pebble_game`: the (2,3) pebble game (generic
  rigidity in 2D).
* :mod:`~formationkit.graphs.persistence`: constraint consistence,
  persistence, minimal persistence, acyclic MPF roles.
* :mod:`~formationkit.graphs.henneberg`: Henneberg moves and random acyclic MPFs.
* :mod:`~formationkit.graphs.geometry`: circle/sphere intersections (flip
  ambiguity) and realisations of acyclic MPFs from distances.
"""

from formationkit.graphs.formation import FormationGraph, as_edge_list, as_positions, num_agents
from formationkit.graphs.geometry import (
    circle_intersections,
    closest_circle_intersection,
    closest_sphere_intersection,
    realize_mpf,
    sphere_intersections,
)
from formationkit.graphs.henneberg import HennebergMPF, edge_split, henneberg_mpf, vertex_addition
from formationkit.graphs.motions import nontrivial_flexes, trivial_motions
from formationkit.graphs.pebble_game import pebble_game_rank
from formationkit.graphs.persistence import (
    MPFRoles,
    is_constraint_consistent,
    is_minimally_persistent,
    is_persistent,
    mpf_roles,
)
from formationkit.graphs.rigidity import (
    generic_rank,
    is_infinitesimally_rigid,
    is_minimally_rigid,
    is_rigid,
    rigidity_matrix,
    rigidity_rank_target,
)

__all__ = [
    "FormationGraph",
    "HennebergMPF",
    "MPFRoles",
    "as_edge_list",
    "as_positions",
    "circle_intersections",
    "closest_circle_intersection",
    "closest_sphere_intersection",
    "edge_split",
    "generic_rank",
    "henneberg_mpf",
    "is_constraint_consistent",
    "is_infinitesimally_rigid",
    "is_minimally_persistent",
    "is_minimally_rigid",
    "is_persistent",
    "is_rigid",
    "mpf_roles",
    "nontrivial_flexes",
    "num_agents",
    "pebble_game_rank",
    "realize_mpf",
    "rigidity_matrix",
    "rigidity_rank_target",
    "sphere_intersections",
    "trivial_motions",
    "vertex_addition",
]
