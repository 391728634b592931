"""Thesis chapter 3 claims (Theorem 3.5.1, sections 3.3.1-3.3.4, Lemma 3.6.2) checked on results.

The checks of the chapter 3 scenarios read the law's parameters from the scenario
text the result keeps (attributes ``scenario`` and ``overrides``, through
:func:`~formationkit.analysis.claims_base.scenario_of`).
"""

from __future__ import annotations

import re

import numpy as np

from formationkit.analysis.claims_base import Claim, below_from, scenario_of, settle_time
from formationkit.analysis.metrics import after_transient, periodic_mismatch, shape_error


def _fig36(ds, transient: float) -> list[Claim]:
    zeta = ds["zeta"].values
    steady = after_transient(ds, transient)
    zmax = float(np.abs(zeta).max())
    zss = float(np.abs(steady["zeta"].values).max())
    mismatch = periodic_mismatch(ds, "zeta", 2 * np.pi, transient)
    shape = shape_error(ds, transient)
    return [
        Claim(
            scenario="fig3.6",
            where="Thm 3.5.1, Fig. 3.7",
            claim="zeta stays bounded under u = K zeta",
            thesis_value="bounded",
            measured=f"max |zeta| over the run = {zmax:.4f}",
            holds=bool(np.isfinite(zmax) and zmax < 10),
        ),
        Claim(
            scenario="fig3.6",
            where="Sec. 3.5.2, Fig. 3.7",
            claim="after the transient the errors are periodic (period 2 pi of p_1*) and of a few "
            "tenths",
            thesis_value="periodic, period 2 pi; small (a few tenths)",
            measured=f"max |zeta| for t >= {transient:g} s = {zss:.4f}; "
            f"max |zeta(t + 2 pi) - zeta(t)| = {mismatch:.2e}",
            holds=bool(zss < 1.0 and mismatch < 1e-3 * max(zss, 1e-12) + 1e-9),
        ),
        Claim(
            scenario="fig3.6",
            where="Fig. 3.6",
            claim="the followers keep the shape while the leader tracks p_1*",
            thesis_value="constraints of G_c kept while A_1 tracks p_1*",
            measured=f"max |d_ij - d_ij*| for t >= {transient:g} s = {shape['max']:.4f} "
            f"(RMS {shape['rms']:.4f})",
            holds=bool(shape["max"] < 1.0),
        ),
    ]


def _edges(ds) -> list[tuple[int, int]]:
    return [tuple(int(a) for a in str(label).split("-")) for label in ds["edge"].values]


def _norms(text: str) -> str:
    """``||x||`` written ``norm(x)``: the report is a Markdown table."""
    return re.sub(r"\|\|([^|]+)\|\|", r"norm(\1)", text)


def _fmt(values) -> str:
    return "[" + ", ".join(f"{v:.4g}" for v in np.ravel(values)) + "]"


def _virtual_leader(ds, transient: float) -> list[Claim]:
    sc, params = scenario_of(ds)
    t, e = ds["time"].values, ds["tracking_error"].values  # (T, N): every agent is tracked
    agents = [int(a) for a in ds["tracked_agent"].values]
    k = np.broadcast_to(np.asarray(params.gains, dtype=float), (len(agents),))
    closed = e[0] * np.exp(-np.outer(t - t[0], k))  # e_i' = -k_i e_i with the feed-forward
    dev = float(np.abs(e - closed).max())
    tol = 1e-3
    settle = [settle_time(t, e[:, c], tol) for c in range(len(agents))]
    predicted = np.log(np.maximum(e[0], tol) / tol) / k
    late = float(e[t >= t[0] + transient - 1e-12].max())
    col = {a: c for c, a in enumerate(agents)}
    slack, ratio = -np.inf, 0.0
    de = np.abs(ds["distance_error"].values)
    for m, (i, j) in enumerate(_edges(ds)):
        bound = e[:, col[i]] + e[:, col[j]]
        slack = max(slack, float((de[:, m] - bound).max()))
        ratio = max(ratio, float((de[:, m] / np.maximum(bound, 1e-300)).max()))
    name = "ch3-virtual-leader"
    return [
        Claim(
            scenario=name,
            where="Sec. 3.3.1, eq. (3.2)",
            claim="with the feed-forward v_i = p_i*' + k_i (p_i* - p_i) each agent's tracking "
            "error decays as norm(e_i(0)) exp(-k_i t)",
            thesis_value="(beyond the thesis) exact exp(-k_i t) decay",
            measured="max over agents and time of abs(norm(e_i) - norm(e_i(0)) exp(-k_i t)) = "
            f"{dev:.2e} (norm(e_i(0)) = {_fmt(e[0])}, k_i = {_fmt(k)}, feed-forward "
            f"{params.feedforward})",
            holds=bool(params.feedforward and dev <= 1e-6 * max(float(e[0].max()), 1e-12)),
        ),
        Claim(
            scenario=name,
            where="Sec. 3.3.1, eq. (3.2)",
            claim=f"every agent converges to its trajectory p_i*(t): tracking error below {tol:g} "
            "after the transient",
            thesis_value="each A_i tracks its p_i*(t)",
            measured=f"below {tol:g} from t = {_fmt(settle)} s (closed form "
            f"ln(norm(e_i(0))/{tol:g})/k_i = {_fmt(predicted)} s); max for t >= {transient:g} s = "
            f"{late:.2e}; final {float(e[-1].max()):.2e}",
            holds=bool(late < tol),
        ),
        Claim(
            scenario=name,
            where="Sec. 3.3.1",
            claim="no agent reads a neighbour, so the shape is kept only through the tracking: "
            "abs(d_ij - d_ij*) <= norm(e_i) + norm(e_j) at all times",
            thesis_value="(beyond the thesis) bound norm(e_i) + norm(e_j)",
            measured=f"max of abs(d_ij - d_ij*) - (norm(e_i) + norm(e_j)) = {slack:.2e}; largest "
            f"ratio {ratio:.3f}; max abs(d_ij - d_ij*) = {float(de.max()):.3f} at t = 0, "
            f"{float(de[-1].max()):.2e} at the end",
            holds=bool(slack <= 1e-9),
        ),
    ]


def _cfsfc(ds, transient: float) -> list[Claim]:
    sc, params = scenario_of(ds)
    t = ds["time"].values
    leader = params.leader
    followers = [k for k, a in enumerate(ds["agent"].values) if int(a) != leader]
    ve = ds["velocity_error"].values[:, followers].max(axis=1)
    p = ds["position"].values[-1]
    shape = np.asarray(sc.formation.shape, dtype=float)
    pairs = _edges(ds)
    d_final = np.array([np.linalg.norm(p[i - 1] - p[j - 1]) for i, j in pairs])
    d_star = np.array([np.linalg.norm(shape[i - 1] - shape[j - 1]) for i, j in pairs])
    de = np.abs(ds["distance_error"].values).max(axis=1)
    steady = t >= t[0] + transient - 1e-12
    level = 1e-3
    name, where = "ch3-cfsfc", "Sec. 3.3.2, eq. (3.5), result of [3]"
    return [
        Claim(
            scenario=name,
            where=where,
            claim="the followers' velocities converge to the leader's v_1",
            thesis_value="v_i -> v_1 (proven in [3])",
            measured=f"max norm(v_i - v_1): {ve[0]:.3g} at t = 0, {ve[-1]:.2e} at the end; "
            f"{below_from(t, ve, level)}",
            holds=bool(ve[steady].max() < level and ve[-1] < ve[steady][0]),
        ),
        Claim(
            scenario=name,
            where=where,
            claim="every distance of the shape graph converges to d_ij*",
            thesis_value="d_ij -> d_ij* (proven in [3])",
            measured=f"max abs(d_ij - d_ij*): {de[0]:.3g} at t = 0, {de[-1]:.2e} at the end; "
            f"{below_from(t, de, level)}; final d_ij = "
            f"{_fmt(d_final)} against d_ij* = {_fmt(d_star)} from the shape",
            holds=bool(de[steady].max() < level and de[-1] < de[steady][0]),
        ),
    ]


def _hierarchical(ds, transient: float) -> list[Claim]:
    _, params = scenario_of(ds)
    eps = float(params.eps_f)
    t, r = ds["time"].values, ds["tracking_error"].values[:, 0]  # norm(p_1 - p_1f)
    band = r <= 2 * eps * (1 + 1e-9)
    entry = int(np.argmax(band)) if band.any() else None
    stays = entry is not None and bool(band[entry:].all())
    de = np.abs(ds["distance_error"].values)
    n = ds.sizes["agent"]
    vbar = np.broadcast_to(np.asarray(params.speeds, dtype=float), (n,))
    speed = np.linalg.norm(ds["control"].values, axis=-1).max(axis=0)
    name = "ch3-hierarchical"
    entered = f"t = {t[entry]:.4g} s" if entry is not None else "never"
    return [
        Claim(
            scenario=name,
            where="Sec. 3.3.3, result of [44]",
            claim="the leader enters a small neighbourhood of its final point p_1f and stays there",
            thesis_value="a small neighbourhood of p_1f, stays there",
            measured=f"norm(p_1 - p_1f) <= 2 eps_f from {entered}, stays: {stays}; final "
            f"{r[-1]:.6g} (eps_f = {eps:g}: gamma (3.7) stops it at the edge of its dead zone)",
            holds=bool(stays and r[-1] <= eps * (1 + 1e-6)),
        ),
        Claim(
            scenario=name,
            where="Sec. 3.3.3, (3.6)-(3.7)",
            claim="at rest the shape is kept within the threshold: every abs(d_ij - d_ij*) <= "
            "eps_f",
            thesis_value="small acceptable errors (dead zone eps_f of (3.7))",
            measured=f"final max abs(d_ij - d_ij*) = {float(de[-1].max()):.4g} (eps_f = {eps:g})",
            holds=bool(de[-1].max() <= eps * (1 + 1e-6)),
        ),
        Claim(
            scenario=name,
            where="Sec. 3.3.3, (3.6)-(3.7) (bound derived here; [44], [45] give none)",
            claim="followers faster than the leader keep the shape during the motion: cruise lag "
            "eps_f (1 + vbar_1/vbar_i) < 2 eps_f, so abs(d_ij - d_ij*) < 2 eps_f",
            thesis_value="no bound in [44], [45]; 2 eps_f is beyond the thesis",
            measured=f"max abs(d_ij - d_ij*) over the run = {float(de.max()):.4g} (2 eps_f = "
            f"{2 * eps:g})",
            holds=bool(de.max() < 2 * eps),
        ),
        Claim(
            scenario=name,
            where="(3.1), (3.6)",
            claim="every agent's speed stays within its bound of the speed profile: norm(v_i) <= "
            "vbar_i",
            thesis_value="norm(v_i) <= vbar_i",
            measured=f"max norm(v_i) = {_fmt(speed)} against vbar_i = {_fmt(vbar)}",
            holds=bool(np.all(speed <= vbar * (1 + 1e-9))),
        ),
    ]


def chattering_bands(edges, v_leader, alpha: float, beta: float, dt: float):
    """Per-component bands of the Euler-stepped pure-sgn law (3.8)-(3.11) on an acyclic MPF.

    ``e_i(k+1) = e_i(k) - dt (m_i (alpha e_i + beta sgn e_i) + sum_j v_j)`` for
    the m_i leaders j of follower i: once e_i has crossed 0 a step moves it by at
    most ``B_i = dt (m_i beta + sum_j Vbar_j)`` per component, and
    ``norm(v_i)_inf <= Vbar_i = beta + alpha B_i``. Rigorous when
    ``m_i beta > sum_j Vbar_j`` (the first follower: ``B_2 = dt (beta + sup
    abs(v_1))``); a heuristic deeper in the chain. Position errors relative to the
    leader, ``q_i = (e_i + sum_j q_j) / m_i``, give ``Q_i = (B_i + sum_j Q_j) /
    m_i`` and ``abs(d_ij - d_ij*) <= norm(Q_i + Q_j)``.

    Returns
    -------
    (band, distance):
        ``{agent: (dim,) band}`` and one distance bound per edge of ``edges``.
    """
    from formationkit.graphs import mpf_roles

    roles = mpf_roles(edges)
    v_leader = np.asarray(v_leader, dtype=float)
    band, q, vbar = {}, {roles.leader: 0.0 * v_leader}, {roles.leader: v_leader}
    for agent in roles.order[1:]:
        leaders = roles.followers[agent]
        m = len(leaders)
        band[agent] = dt * (m * beta + sum(vbar[j] for j in leaders))
        vbar[agent] = beta + alpha * band[agent]
        q[agent] = (band[agent] + sum(q[j] for j in leaders)) / m
    return band, np.array([np.linalg.norm(q[i] + q[j]) for i, j in edges])


def _sliding_mode(ds, transient: float) -> list[Claim]:
    from formationkit.graphs import mpf_roles

    _, params = scenario_of(ds)
    alpha, beta, dt = float(params.alpha), float(params.beta), float(ds.attrs["dt"])
    method = str(ds.attrs.get("integrator", ""))
    t = ds["time"].values
    edges = _edges(ds)
    roles = mpf_roles(edges)
    v1 = np.abs(ds["control"].values[:, roles.leader - 1]).max(axis=0)  # sup abs(p_1') per axis
    band, distance = chattering_bands(edges, v1, alpha, beta, dt)
    e = np.abs(ds["sliding_error"].values)  # (T, N, dim)
    ff = roles.first_follower
    reach = float(e[0, ff - 1].max() / (beta - v1.max())) if beta > v1.max() else float("inf")
    inside = np.all(e[:, ff - 1] <= band[ff] * (1 + 1e-9), axis=1)
    entry = int(np.argmax(inside)) if inside.any() else None
    held = entry is not None and bool(inside[entry:].all())
    after = e[entry:, ff - 1].max(axis=0) if entry is not None else np.full(e.shape[2], np.inf)
    late = t >= t[0] + transient - 1e-12
    deeper = [a for a in roles.order[1:] if a != ff]
    e_late = {a: e[late, a - 1].max(axis=0) for a in deeper}
    de = np.abs(ds["distance_error"].values)
    de_late = de[late].max(axis=0)
    rigorous = "rigorous for Euler" if method == "euler" else f"heuristic for {method}"
    name = "ch3-sliding-mode"
    entered = f"{t[entry]:.4g} s" if entry is not None else "never"
    return [
        Claim(
            scenario=name,
            where="Sec. 3.3.4, (3.8)-(3.9), law of [31]",
            claim="with beta > sup abs(p_1') the first follower reaches its sliding surface "
            "e_2 = 0 within max abs(e_2(0)) / (beta - sup abs(p_1')) and stays in the "
            "chattering band dt (beta + sup abs(p_1')) per component",
            thesis_value="law of [31] only; reach time, band beyond the thesis",
            measured=f"beta = {beta:g}, sup abs(p_1') = {_fmt(v1)}; band entered at {entered} "
            f"(bound {reach:.4g} s), held: {held}; max abs(e_2) after = {_fmt(after)} "
            f"against the band {_fmt(band[ff])} ({rigorous}, dt = {dt:g})",
            holds=bool(held and t[entry] <= reach + dt),
        ),
        Claim(
            scenario=name,
            where="Sec. 3.3.4, (3.10)-(3.11), law of [31] (stabilising sign)",
            claim="the ordinary followers slide too: after the transient abs(e_i) stays within "
            "dt (m_i beta + sum_j sup abs(v_j)) per component",
            thesis_value="law of [31] only; bands beyond the thesis",
            measured="; ".join(f"A_{a}: {_fmt(e_late[a])} vs {_fmt(band[a])}" for a in deeper)
            + f" (t >= {transient:g} s, heuristic bands)",
            holds=bool(all(np.all(e_late[a] <= band[a] * (1 + 1e-9)) for a in deeper)),
        ),
        Claim(
            scenario=name,
            where="Sec. 3.3.4",
            claim="the shape error is brought within the chattering band",
            thesis_value="shape kept by [31]; band beyond the thesis",
            measured=f"max abs(d_ij - d_ij*): {float(de[0].max()):.3g} at t = 0, per edge for "
            f"t >= {transient:g} s {_fmt(de_late)} against the band bounds {_fmt(distance)}",
            holds=bool(np.all(de_late <= distance)),
        ),
    ]


_LEMMA_3_6_2_VALUES = {
    "(i)": "-> 0, globally asymptotically stable",
    "(i) band": "(beyond the thesis) a weaker reading: within 2 eps_f",
    "(ii)": "-> 0, globally asymptotically stable",
    "(ii) band": "(beyond the thesis) a weaker reading: within 2 eps_f",
    "(iii)": "-> vbar_1",
    "(iii) cruise": "(beyond the thesis) about vbar_1 while cruising",
}
"""The thesis's value of each claim of :func:`~formationkit.analysis.speed.check_lemma_3_6_2`."""


def _speed_profile(ds, transient: float) -> list[Claim]:
    from formationkit.analysis.speed import check_lemma_3_6_2

    _, params = scenario_of(ds)
    notes = {
        "(i)": "; gamma (3.7) stops the leader at eps_f from p_1f, not at 0",
        "(ii)": "; gamma stops the follower at eps_f from its desired point, not at 0",
        "(iii)": "; the leader stops at p_1f (claim (i)), so both speeds go to 0, not vbar_1",
    }
    return [
        Claim(
            scenario="ch3-speed-profile",
            where=f"Lemma 3.6.2 {c.claim}, Sec. 3.6.2, (3.37)-(3.40)",
            claim=_norms(c.statement),
            thesis_value=_LEMMA_3_6_2_VALUES[c.claim],
            measured=_norms(c.measured) + ("" if c.holds else notes.get(c.claim, "")),
            holds=c.holds,
        )
        for c in check_lemma_3_6_2(ds, float(params.vbar_1), float(params.eps_f))
    ]


CLAIMS_CH3 = {
    "fig3.6": _fig36,
    "ch3-virtual-leader": _virtual_leader,
    "ch3-cfsfc": _cfsfc,
    "ch3-hierarchical": _hierarchical,
    "ch3-sliding-mode": _sliding_mode,
    "ch3-speed-profile": _speed_profile,
}
