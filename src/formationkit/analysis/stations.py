"""The truth of a station-keeping result: where the stations and targets were, and the errors.

The law never sees the stations; the result does, from the loop's sensor (the
world it ranged to) and the targets it was given, so the thesis's error plots
(Figs 5.5, 5.7, ...) and the checks of Lemma 5.3.1 are computed here, after the
run, from the recorded estimates.
"""

from __future__ import annotations

import numpy as np

from formationkit.variables import Variable, annotate

STATION_TRUTH = {
    "station_position": Variable(
        ("station", "axis"), "m", "true station positions p_i, p_N (from the run, never the law)"
    ),
    "target": Variable(
        ("agent", "axis"), "m", "target point p_A* (5.8), drifting with the stations (Remark 5.1.1)"
    ),
    "generator_error": Variable(
        ("agent",), "m", "generator error ||p_A - p_hat_A|| of (5.33)-(5.34)", error=True
    ),
    "e_error": Variable(
        ("agent", "pair"),
        "m",
        "estimation error ||e_i - e_hat_i|| = ||e_tilde_i|| of (5.29)",
        error=True,
    ),
    "p_N_error": Variable(
        ("agent",), "m", "estimation error ||p_N - p_hat_N|| = ||p_tilde_N|| of (5.30)", error=True
    ),
    "station_error": Variable(
        ("agent", "station"),
        "m",
        "station estimation error ||p_i - p_hat_i|| of (5.14)",
        error=True,
    ),
    "delta": Variable(
        ("agent", "station"),
        "m^2",
        "filter errors delta_i = theta_i^T phi - z_i of (5.27)-(5.28)",
        error=True,
    ),
    "station_angle": Variable(
        ("agent", "station"),
        "rad",
        "angle theta_hi from p_i - p_A to the heading (6.3)-(6.4), (6.17)",
    ),
    "station_range_rate": Variable(
        ("agent", "station"), "m/s", "true range rate d_i' = -v cos(theta_hi) of (6.3)"
    ),
}
"""What :func:`with_station_truth` adds to a result."""


def with_station_truth(ds, loop):
    """``ds`` with the stations' and targets' positions and what only the run knows.

    Adds ``station_position (time, station, axis)`` and ``target (time, agent, axis)``.
    For a law with a localiser (chapter 5), per vehicle over time: ``generator_error``
    ``||p_A - p_hat_A||``, ``e_error (agent, pair)`` ``||e_i - e_hat_i||`` with
    ``e_i = p_i - p_N``, ``p_N_error`` ``||p_N - p_hat_N||``, ``station_error (agent,
    station)`` ``||p_i - p_hat_i||`` and the filter errors ``delta (agent, station)`` of
    (5.27)-(5.28), ``theta_i^T phi - z_i`` with the true ``theta_i`` (``e_i`` and
    ``p_N``, or every ``p_i``), which Lemma 5.3.1 (i) says obey ``delta' = -alpha delta``.
    For a vehicle with a heading (chapter 6): ``station_angle (agent, station)``, the
    angle theta_hi in ``[0, 2 pi)`` from ``p_i - p_A`` to the heading (6.3)-(6.4),
    (6.17), and ``station_range_rate (agent, station)``, the true ``d_i' = -v cos(theta_hi)``.
    """
    import jax
    import jax.numpy as jnp

    t = ds["time"].values
    stations = np.asarray(jax.vmap(loop.sensor.stations.at)(jnp.asarray(t)))  # (T, M, n)
    targets = np.asarray(jax.vmap(loop.reference)(jnp.asarray(t)))  # (T, V, n)
    out = ds.assign(
        station_position=(("time", "station", "axis"), stations),
        target=(("time", "agent", "axis"), targets),
    )
    if "p_hat_A" in ds:  # a chapter-5 law's estimates, to compare with the truth
        out = _localisation_errors(out, loop, stations)
    if "heading" in ds:
        out = _bearings(out, stations)
    out = out.assign_coords(station=np.arange(1, stations.shape[1] + 1))
    if "pair" in out.dims:
        out = out.assign_coords(pair=np.arange(1, stations.shape[1]))
    return annotate(out, STATION_TRUTH, names=[k for k in STATION_TRUTH if k in out])


def _bearings(ds, stations):
    """theta_hi and the true range rates of (6.3), (6.17) of unicycles among ``stations``."""
    from formationkit.control.range_capture import range_coordinates

    pos = ds["position"].values  # (T, V, 2)
    heading = ds["heading"].values  # (T, V)
    _, angle = range_coordinates(pos[:, :, None, :], heading[:, :, None], stations[:, None])
    angle = np.asarray(angle)
    speed = ds["control"].values[..., 0]  # v, the unicycle's first input
    dims = ("time", "agent", "station")
    return ds.assign(
        station_angle=(dims, angle),
        station_range_rate=(dims, -speed[:, :, None] * np.cos(angle)),  # eq. (6.3)
    )


def _localisation_errors(ds, loop, stations):
    """The estimation errors of a chapter-5 localiser (see :func:`with_station_truth`)."""
    pos = ds["position"].values
    p_n = stations[:, -1]
    e_true = stations[:, :-1] - p_n[:, None]  # (T, M-1, n)
    out = ds.assign(
        generator_error=(("time", "agent"), np.linalg.norm(pos - ds["p_hat_A"].values, axis=-1)),
        e_error=(
            ("time", "agent", "pair"),
            np.linalg.norm(ds["e_hat"].values - e_true[:, None], axis=-1),
        ),
        p_N_error=(("time", "agent"), np.linalg.norm(ds["p_hat_N"].values - p_n[:, None], axis=-1)),
        station_error=(
            ("time", "agent", "station"),
            np.linalg.norm(ds["station_estimate"].values - stations[:, None], axis=-1),
        ),
    )
    if loop.law.localiser.parametrisation == "relative":
        rows = np.concatenate([e_true, p_n[:, None]], axis=1)
    else:
        rows = stations
    delta = np.einsum("tmn,tvn->tvm", rows, ds["phi"].values) - ds["model_output"].values
    return out.assign(delta=(("time", "agent", "station"), delta))
