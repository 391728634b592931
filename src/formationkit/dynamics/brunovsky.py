"""Brunovsky chains with unknown drift and high-frequency gain, eq. (4.22) (and (4.2)).

Agent i has ``r`` blocks ``x_{i,1}, ..., x_{i,r}`` in R^m::

    x_{i,k}' = x_{i,k+1}   (k < r),    x_{i,r}' = alpha_i(t) + beta_i u_i,    p_i = x_{i,1}.

The unknowns are checked against Assumption 4.2.1 at construction (see
:func:`check_assumption_4_2_1`).
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from formationkit.dynamics.assumption_4_2_1 import (
    ASSUMPTION,
    BetaBounds,
    beta_array,
    check_assumption_4_2_1,
)
from formationkit.dynamics.integrators import VELOCITY_VARIABLE
from formationkit.dynamics.plant import Input, Plant, as_agents, check_size, derivative, is_int
from formationkit.errors import FormationError
from formationkit.references import Expression, parse_expression
from formationkit.variables import Variable


def state_names(order: int) -> tuple[str, ...]:
    """State dict keys of a chain of ``order`` blocks: position, velocity, x3, ..., xr."""
    return ("position", "velocity", *(f"x{k}" for k in range(3, order + 1)))


def _fmt(x: float) -> str:
    return f"{float(x):.6g}"


def _expression(value, field: str) -> Expression:
    if isinstance(value, str):
        return parse_expression(value, field=field)
    return Expression.constant(value, field=field)


def _alpha_table(alpha, n_agents: int, m: int):
    """Per agent and axis a parsed Expression: ``None``, one list for all, or one per agent."""
    if alpha is None:
        alpha = [0.0] * m
    if isinstance(alpha, (str, int, float, np.number)) or not isinstance(
        alpha, Sequence | np.ndarray
    ):
        raise FormationError(
            f"alpha: expected a list of {m} expressions (or one per agent), got {alpha!r}"
        )
    rows = list(alpha)
    per_agent = bool(rows) and all(
        isinstance(r, Sequence | np.ndarray) and not isinstance(r, str) for r in rows
    )
    if not per_agent:
        rows = [rows] * n_agents
    if len(rows) != n_agents:
        raise FormationError(f"alpha: expected one list per agent ({n_agents}), got {len(rows)}")
    table = []
    for a, row in enumerate(rows):
        row = list(row)
        name = f"alpha[{a + 1}]" if per_agent else "alpha"
        if len(row) != m:
            raise FormationError(f"expected {m} entries (one per axis), got {len(row)}", field=name)
        table.append([_expression(v, f"{name}[{j + 1}]") for j, v in enumerate(row)])
    return table, per_agent


class Brunovsky(Plant):
    """Agents in Brunovsky canonical form of relative degree r, eq. (4.22).

    ``x_{i,k}' = x_{i,k+1}`` (k < r), ``x_{i,r}' = alpha_i(t) + beta_i u_i``, ``y_i = p_i``.
    With ``alpha = 0``, ``beta = I`` and ``r = 2`` it is the double integrator (2.2).

    Parameters
    ----------
    n_agents:
        N.
    order:
        Relative degree r >= 2.
    dim:
        m, the width of position and input (1..3; axes x, y, z).
    alpha:
        The drift alpha_i(t): ``None`` (zero), one list of m entries shared by all agents,
        or one such list per agent. Entries are numbers or expression strings of ``t``
        parsed with :func:`formationkit.references.parse_expression` (never ``eval``).
    beta:
        The high-frequency gain: one ``(m, m)`` matrix for all agents or ``(N, m, m)``;
        default the identity. Checked against Assumption 4.2.1 (i) always, (ii) when
        ``bounds`` is given (:func:`check_assumption_4_2_1`).
    bounds, diag_signs:
        See :func:`check_assumption_4_2_1`.
    alpha_bounds:
        ``(c1, c2)`` of Assumption 4.2.1 (iv): ``||alpha_i(t)|| <= c1`` and
        ``||alpha_i'(t)|| <= c2`` are checked on ``t_grid`` (derivative by ``jax.jacfwd``);
        ``None`` skips the check.
    t_grid:
        Times of the (iv) check (default 2001 points on [0, 200]).

    Notes
    -----
    State dict: ``"position"`` = x_1, ``"velocity"`` = x_2 and, for r >= 3, ``"x3"``, ...,
    ``"xr"``, each ``(N, m)``. ``ClosedLoop.record`` saves the ``x3``... entries as they are.
    """

    name = "brunovsky"
    n_agents: int = eqx.field(static=True)
    dim: int = eqx.field(static=True)
    order: int = eqx.field(static=True)
    beta: jax.Array
    expressions: tuple[Expression, ...]
    alpha_index: tuple[tuple[int, ...], ...] = eqx.field(static=True)

    def __init__(
        self,
        n_agents: int,
        order: int = 2,
        dim: int = 2,
        alpha=None,
        beta=None,
        *,
        bounds: BetaBounds | dict | None = None,
        diag_signs=None,
        alpha_bounds: tuple[float, float] | None = None,
        t_grid=None,
    ):
        check_size(n_agents, dim, (1, 2, 3))
        if not is_int(order) or int(order) < 2:
            raise FormationError(
                f"order: must be an integer >= 2 (relative degree r), got {order!r}"
            )
        self.n_agents, self.dim, self.order = int(n_agents), int(dim), int(order)
        m = self.dim
        beta = np.eye(m) if beta is None else beta
        arr, shared = beta_array(beta, self.n_agents, m)
        check_assumption_4_2_1(arr[0] if shared else arr, bounds, diag_signs)
        self.beta = jnp.asarray(arr)
        table, per_agent = _alpha_table(alpha, self.n_agents, m)
        unique: dict[tuple, Expression] = {}  # one evaluation per distinct expression
        for row in table:
            for e in row:
                unique.setdefault(e.tree, e)
        keys = list(unique)
        self.expressions = tuple(unique.values())
        self.alpha_index = tuple(tuple(keys.index(e.tree) for e in row) for row in table)
        if alpha_bounds is not None:
            self._check_alpha_bounds(alpha_bounds, t_grid, per_agent)

    class Params(BaseModel):
        """The ``[plant]`` table of a Brunovsky chain (4.22): order r, alpha_i(t), beta_i."""

        model_config = ConfigDict(extra="forbid", frozen=True)

        order: int = Field(
            default=2,
            ge=2,
            le=6,
            description="Relative degree r of (4.22), p_i^(r) = alpha_i(t) + beta_i u_i: the "
            "input drives the r-th derivative of the position (2 to 6).",
        )
        alpha: list[str | float] | list[list[str | float]] | None = Field(
            None,
            description="The unknown drift alpha_i(t) (m/s^r) of (4.22): dim numbers or "
            "expressions of t shared by every agent, or one such list per agent. None: zero.",
        )
        beta: list[list[float]] | list[list[list[float]]] | None = Field(
            None,
            description="The unknown input matrix beta_i of (4.22): one dim x dim matrix for "
            "every agent, or one per agent, checked against Assumption 4.2.1 (i). None: the "
            "identity.",
        )

    @classmethod
    def build(cls, params, n_agents, dim):
        return cls(n_agents, order=params.order, dim=dim, alpha=params.alpha, beta=params.beta)

    @property
    def input(self) -> Input:
        return derivative(self.order)

    @property
    def chain_states(self) -> tuple[str, ...]:
        """State entries beyond position and velocity (``x3`` .. ``xr``), each (agent, axis)."""
        return state_names(self.order)[2:]

    def variables(self) -> dict[str, Variable]:
        out = {"velocity": VELOCITY_VARIABLE}
        for k in range(3, self.order + 1):
            out[f"x{k}"] = Variable(
                ("agent", "axis"), f"m/s^{k - 1}", f"chain state x_i{k} = p_i^({k - 1}) of (4.22)"
            )
        return out

    def input_gain(self):
        return self.beta

    def derived(self, ds):
        """``ds`` with ``theta_star`` = [alpha_i(t), beta_i] (4.22) where the law estimates it.

        Also ``parameter_error`` = max over entries of abs(theta_hat - theta_star) per
        agent and time: the quantity Lemma 4.3.1 (iv) sends to zero under persistent
        excitation. The truth comes from the plant, never from the law. A result
        without ``theta_hat`` is returned as it is.
        """
        if "theta_hat" not in ds:
            return ds
        times = ds["time"].values
        alpha = np.asarray(jax.vmap(self.alpha)(jnp.asarray(times)))  # (T, N, m)
        beta = np.broadcast_to(np.asarray(self.beta), (times.size, *np.shape(self.beta)))
        theta_star = np.concatenate([alpha[..., None], beta], axis=-1)
        dims = ds["theta_hat"].dims
        ds = ds.assign(theta_star=(dims, theta_star))
        error = np.abs(ds["theta_hat"].values - theta_star).max(axis=(-2, -1))
        ds = ds.assign(parameter_error=(dims[:2], error))
        from formationkit.variables import annotate

        units = self.input.units
        return annotate(
            ds, {k: v.with_input_units(units) for k, v in TRUTH.items()}, names=list(TRUTH)
        )

    def alpha(self, t):
        """alpha_i(t) for every agent, ``(N, m)``."""
        values = jnp.stack([jnp.asarray(e(t), dtype=jnp.float64) for e in self.expressions])
        return values[jnp.asarray(self.alpha_index, dtype=jnp.int32)]

    def rate(self, t, x, u):
        names = state_names(self.order)
        out = {a: x[b] for a, b in zip(names[:-1], names[1:], strict=True)}  # eq. (4.22), k < r
        out[names[-1]] = self.alpha(t) + jnp.einsum("nij,nj->ni", self.beta, u)  # eq. (4.22)
        return out

    def initial_state(self, position, velocity=None, heading=None, **extra) -> dict:
        """State from ``position``, ``velocity``, ``x3=...``, ..., ``xr=...`` (zeros if absent)."""
        if heading is not None:
            raise FormationError("heading: a Brunovsky chain's state has no heading")
        names = state_names(self.order)
        unknown = sorted(set(extra) - set(names[2:]))
        if unknown:
            raise FormationError(
                f"{unknown[0]}: not a state of a chain of order {self.order} "
                f"(states: {', '.join(names)})"
            )
        zeros = jnp.zeros((self.n_agents, self.dim))
        state = {"position": as_agents(position, self.n_agents, self.dim, "position")}
        state["velocity"] = as_agents(
            zeros if velocity is None else velocity, self.n_agents, self.dim, "velocity"
        )
        for name in names[2:]:
            value = extra.get(name)
            state[name] = as_agents(
                zeros if value is None else value, self.n_agents, self.dim, name
            )
        return state

    def _check_alpha_bounds(self, alpha_bounds, t_grid, per_agent: bool) -> None:
        try:
            c1, c2 = (float(v) for v in alpha_bounds)
        except (TypeError, ValueError):
            raise FormationError(f"alpha_bounds: expected (c1, c2), got {alpha_bounds!r}") from None
        if not (c1 > 0 and c2 > 0):
            raise FormationError(f"alpha_bounds: c1 and c2 must be > 0, got ({c1}, {c2})")
        grid = np.linspace(0.0, 200.0, 2001) if t_grid is None else np.asarray(t_grid, dtype=float)
        if grid.ndim != 1 or grid.size == 0 or not np.all(np.isfinite(grid)):
            raise FormationError("t_grid: expected a non-empty 1-D array of finite times")
        ts = jnp.asarray(grid)
        value = np.asarray(jax.vmap(self.alpha)(ts))  # (T, N, m)
        slope = np.asarray(jax.vmap(jax.jacfwd(self.alpha))(ts))
        for arr, bound, what, c in ((value, c1, "alpha", "c1"), (slope, c2, "alpha'", "c2")):
            norms = np.linalg.norm(arr, axis=-1)  # (T, N)
            norms = np.where(np.isfinite(norms), norms, np.inf)
            if np.any(norms > bound):
                k, a = np.unravel_index(int(np.argmax(norms)), norms.shape)
                name = f"alpha[{a + 1}]" if per_agent else "alpha"
                raise FormationError(
                    f"{name}: ||{what}(t)|| = {_fmt(norms[k, a])} > {c} = {_fmt(bound)} at "
                    f"t = {_fmt(grid[k])} ({ASSUMPTION} (iv))"
                )


TRUTH = {
    "theta_star": Variable(
        ("agent", "axis", "parameter"),
        "{input}, 1",
        "true parameters theta_j* = [alpha_j(t), beta_j^T] of (4.7), (4.22), from the plant",
    ),
    "parameter_error": Variable(
        ("agent",),
        "{input}, 1",
        "max over entries of |theta_hat - theta*| (Lemma 4.3.1 iv): alpha (m/s^r) and beta (1) "
        "entries mixed",
        error=True,
    ),
}
"""What :meth:`Brunovsky.derived` adds to a result of an estimating law."""


__all__ = ["BetaBounds", "Brunovsky", "check_assumption_4_2_1", "state_names"]
