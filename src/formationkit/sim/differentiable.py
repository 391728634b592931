"""Differentiable runs: a fixed-step run's records as JAX arrays, for ``jit``, ``vmap``, ``grad``.

:func:`formationkit.sim.simulate` returns a NumPy :class:`~formationkit.sim.Trajectory` and
raises :class:`~formationkit.errors.SimulationError` on a blow-up, so it cannot be traced.
:func:`simulate_records` runs the engine's own nested ``lax.scan`` of Euler or RK4 steps
(:func:`formationkit.sim.scan.scan_fixed`) and returns the records as a dict of JAX
arrays, so a scalar cost of a run, e.g. the time integral of ``||zeta||^2`` of the regulation
law (3.24), can be differentiated with respect to any array leaf of the loop (the gains ``k_i``
of (3.25)), the initial state or the reference.

Reverse mode and memory
-----------------------
Reverse mode keeps the residuals of every step of the forward pass. With
``checkpoint=True`` each record interval (``steps_per_save`` steps and the record at its end)
is wrapped in :func:`jax.checkpoint`: the backward pass keeps only the state and the record at
each record time and recomputes the steps of one interval at a time, so the memory grows with
the number of records, not of steps. The values and gradients are the same either way.
Measured on the built-in ``fig3.6`` (five single integrators, RK4, ``dt = 0.005``,
``save_dt = 0.05``, so 10 steps a record): temporary buffers of the compiled ``jax.grad`` of
the integrated ``||zeta||^2`` with respect to the five gains, from
``jax.jit(...).lower(...).compile().memory_analysis().temp_size_in_bytes`` (CPU, jax 0.10.2):

========  =======  =======  ================  ===============
duration  steps    records  checkpoint=False  checkpoint=True
========  =======  =======  ================  ===============
10 s      2000     201      0.82 MB           0.14 MB
50 s      10000    1001     4.08 MB           0.70 MB
200 s     40000    4001     16.3 MB           2.79 MB
2000 s    400000   40001    163 MB            27.8 MB
========  =======  =======  ================  ===============

About 408 bytes a step against 695 bytes a record: 5.9 times less here. The gain grows with
``steps_per_save``: over 50 s it was 1.7 times at 1 step a record (12.0 MB against 6.96 MB),
5.9 at 10 and 44 at 100 (3.30 MB against 0.074 MB). The peak RSS of the 2000 s gradient rose
by 158 MB without and 26 MB with checkpointing, as the analysis says. The recomputation costs
one more forward pass of each interval; the measured gradient times were within noise of each
other (docs/gradients.md).

Limits
------
A trace cannot raise: a run that blows up writes non-finite values into the records and the
cost, and its gradient is NaN. Check with :func:`is_finite` (traceable) or after the fact, or
run :func:`formationkit.sim.simulate` on the same arguments, which names the time, the
variable and the agent. Only the fixed-step methods are offered; gradients of laws with
``jnp.where`` switches (sgn, saturation, projections in ``reset``) exist almost everywhere,
are those of the branch taken, and ignore the switching instants.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from formationkit.errors import FormationError
from formationkit.sim import scan
from formationkit.sim.solvers import RK4, FixedStep, as_solver
from formationkit.sim.system import ClosedLoop


@eqx.filter_jit
def _scan_records(
    loop, state0, key, t0, dt, n_save: int, steps_per_save: int, solver, checkpoint, draws
):
    """The packed rows ``(n_save + 1, P)`` and layout of the engine's scan (``scan_fixed``)."""
    packed, _, _ = scan.scan_fixed(
        loop, state0, key, t0, dt, n_save, steps_per_save, solver, checkpoint, draws
    )
    return packed


def _concrete(name: str, value) -> float:
    """``value`` as a Python float; FormationError naming ``name`` if traced or not a number."""
    try:
        return float(value)
    except jax.errors.ConcretizationTypeError:
        raise FormationError(
            f"{name}: must be a concrete number (it fixes the number of steps), got a traced value"
        ) from None
    except (TypeError, ValueError):
        raise FormationError(f"must be a number, got {value!r}", field=name) from None


def simulate_records(
    loop: ClosedLoop,
    state0,
    t1: float,
    dt: float,
    *,
    solver: FixedStep = RK4(),
    save_dt: float | None = None,
    key=None,
    seed: int = 0,
    t0: float = 0.0,
    checkpoint: bool = True,
) -> dict[str, jax.Array]:
    """The records of a fixed-step run of ``loop`` as JAX arrays, traceable by jit, vmap and grad.

    The same run as :func:`formationkit.sim.simulate` with ``solver=RK4()`` or
    ``Euler()``: steps of ``dt`` with the measurement noise drawn once per step from
    ``key`` (step k's sample depends on the key and k alone) and held through the
    stages, the law's ``reset`` after each step, a record every ``save_dt``. For
    the regulation law the records hold ``zeta`` of (3.12)-(3.17) whose closed
    loop is zeta' = BK zeta (3.27), and
    ``control`` is u = K zeta (3.24)-(3.25), so a cost such as the trapezoidal
    integral of ``||zeta||^2`` is a smooth function of the gains ``k_i``.

    Parameters
    ----------
    loop:
        The closed loop; its array leaves (e.g. ``loop.law.gains``) may be traced.
    state0:
        Initial state ``(x0, z0)``, e.g. :meth:`ClosedLoop.initial_state`; may be traced.
    t1, dt:
        End time and step, concrete numbers (they fix the number of steps).
    solver:
        A fixed-step solver, ``RK4()`` (default) or ``Euler()``.
    save_dt:
        Recording interval, a whole multiple of ``dt`` (default ``dt``).
    key, seed:
        Noise key (default ``PRNGKey(seed)``) of a noisy loop; the noise is a fixed
        sample of the key, independent of the loop's parameters, so a cost stays
        smooth in them. Unused by a noise-free loop.
    t0:
        Start time.
    checkpoint:
        Wrap each record interval in :func:`jax.checkpoint`: reverse-mode memory
        grows with the number of records instead of steps (see the module's table),
        for about one more forward pass. The values are the same either way.

    Returns
    -------
    dict
        Record name -> array ``(n_save + 1, ...)`` (``position``, ``control``,
        ``zeta``, ``distance_error``, ``tracking_error``, ... as the loop records them),
        plus ``"time"``, ``(n_save + 1,)``.

    Raises
    ------
    FormationError
        Eagerly, naming the field: a ``solver`` that is not a fixed-step solver, a time
        grid that is not whole (:func:`formationkit.sim.scan.time_grid`), a traced ``t1`` or ``dt``.

    Notes
    -----
    Nothing is raised on a blow-up inside a trace: non-finite states propagate into
    the records, the cost and its gradient. Test the records with :func:`is_finite`.
    """
    solver = as_solver(solver, batches=True)
    if not isinstance(checkpoint, bool):
        raise FormationError(f"checkpoint: must be True or False, got {checkpoint!r}")
    t0, t1, dt = _concrete("t0", t0), _concrete("t1", t1), _concrete("dt", dt)
    if save_dt is not None:
        save_dt = _concrete("save_dt", save_dt)
    n_save, steps_per_save = scan.time_grid(t0, t1, dt, save_dt)
    if key is None and loop.noisy:  # a noise-free run needs no key
        key = jax.random.PRNGKey(int(seed))
    draws = scan.noise_draws(loop, n_save, steps_per_save, whole_run=True)
    rows, layout = _scan_records(
        loop, state0, key, t0, dt, n_save, steps_per_save, solver, checkpoint, draws
    )
    records = scan.unpack_rows(rows, layout)
    records["time"] = jnp.asarray(t0 + dt * steps_per_save * np.arange(n_save + 1))
    return records


def is_finite(records: dict) -> jax.Array:
    """True (a traceable boolean scalar) if every entry of every record is finite.

    A run under :func:`simulate_records` cannot raise on a blow-up; use this to
    mask or reject a cost, e.g. ``jnp.where(is_finite(rec), cost, jnp.inf)``.
    """
    leaves = [jnp.all(jnp.isfinite(v)) for v in jax.tree_util.tree_leaves(records)]
    return jnp.all(jnp.stack(leaves))
