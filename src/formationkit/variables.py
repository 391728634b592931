"""What a recorded variable is: its dimensions, units and one-line description.

Nothing here is keyed by a law's or a plant's name. Each part declares the variables
it records as :class:`Variable` data: a law in its ``variables`` class variable, a plant
in :meth:`~formationkit.dynamics.Plant.variables`, the closed loop its own
(:data:`LOOP_VARIABLES`), and each post-run derivation beside the function that
derives it. :func:`annotate` writes them onto a dataset as the attributes ``units``,
``long_name`` and, for error-like variables, ``kind = "error"`` (which ``formationkit
show`` lists with their final values).

Units are SI, written ``m``, ``m/s``, ``m/s^2``, ``rad``, ``rad/s``, ``s``, ``m^2``,
``1`` for a dimensionless number (a flag, a count, an index, a ratio). A variable whose
last axis mixes units lists them in the order of that axis, separated by commas. Units
that depend on the plant's input are written with the placeholder ``{input}``, filled
with the units of the plant's input (:attr:`formationkit.dynamics.Input.units`): a law's
``control`` is ``{input}``, chapter 4's estimates ``theta_hat`` are ``"{input}, 1"``.
"""

from __future__ import annotations

from dataclasses import dataclass

from formationkit.errors import FormationError


@dataclass(frozen=True)
class Variable:
    """A recorded variable: dims after ``time``, units, a one-line description.

    Parameters
    ----------
    dims:
        Dimension names after ``time``, e.g. ``("agent", "axis")``.
    units:
        SI units (``{input}`` stands for the units of the plant's input).
    long_name:
        What it is, citing the thesis's equation.
    error:
        True for error-like variables (``formationkit show`` lists their final values).
    """

    dims: tuple[str, ...]
    units: str
    long_name: str
    error: bool = False

    def __post_init__(self):
        object.__setattr__(self, "dims", tuple(self.dims))
        if not all(isinstance(d, str) and d for d in self.dims):
            raise FormationError(f"dims: must be non-empty names, got {self.dims!r}")
        if not isinstance(self.units, str) or not isinstance(self.long_name, str):
            raise FormationError(f"units, long_name: must be strings, got {self.units!r}")

    def with_input_units(self, input_units: str) -> Variable:
        """This variable with ``{input}`` in its units replaced by ``input_units``."""
        if "{input}" not in self.units:
            return self
        units = self.units.replace("{input}", input_units)
        return Variable(self.dims, units, self.long_name, self.error)


LOOP_VARIABLES: dict[str, Variable] = {
    "position": Variable(
        ("agent", "axis"), "m", "agent positions p_i, (2.1)-(2.5); p_A of ch. 5-6"
    ),
    "control": Variable(
        ("agent", "axis"),
        "{input}",
        "input u_i: velocity for (2.1), acceleration for (2.2), u_i of (4.22), [v, omega] of the "
        "unicycle (2.3)-(2.5), (6.1)",
    ),
    "distance_error": Variable(
        ("edge",), "m", "distance error d_ij - d_ij* on each constraint edge (i, j) of G_c", True
    ),
    "tracking_error": Variable(
        ("tracked_agent",),
        "m",
        "tracking error ||p_i - p_i*(t)||; eps_A = ||p_A - p_A*|| of (5.40) in chapters 5-6",
        True,
    ),
}
"""What every closed loop records besides its plant's states and its law's variables."""

TIME = ("s", "time t")
"""Units and description of the ``time`` coordinate."""


def annotate(ds, variables: dict[str, Variable], names=None):
    """``ds`` with ``units``, ``long_name`` (and ``kind``) on each declared variable (in place).

    ``variables`` maps names to :class:`Variable` with their units final (no
    ``{input}``); ``names`` restricts the variables annotated (default: every data
    variable). The ``time`` coordinate gets ``units = "s"``. Undeclared variables are
    left as they are.
    """
    for name in ds.data_vars if names is None else names:
        if name not in ds.data_vars or str(name) not in variables:
            continue
        entry = variables[str(name)]
        ds[name].attrs["units"] = entry.units
        ds[name].attrs["long_name"] = entry.long_name
        if entry.error:
            ds[name].attrs["kind"] = "error"
    if "time" in ds.coords and names is None:
        ds["time"].attrs.setdefault("units", TIME[0])
        ds["time"].attrs.setdefault("long_name", TIME[1])
    return ds
