"""Assumption 4.2.1 on a Brunovsky chain's high-frequency gain beta (4.22), checked.

(i) the diagonal of beta is nonzero with known signs and every row strictly diagonally
dominant; (ii) a priori bounds on its entries (:class:`BetaBounds`). The chain itself is
:class:`formationkit.dynamics.brunovsky.Brunovsky`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from formationkit.errors import FormationError

ASSUMPTION = "Assumption 4.2.1"
"""How messages cite the assumption."""


class BetaBounds(NamedTuple):
    """A priori bounds of Assumption 4.2.1 (ii) on the entries of beta.

    ``|beta_jj| >= m1[j]`` and ``|beta_jk| <= m2[j]`` (k != j). ``m1`` is a number or one
    value per row; ``m2`` defaults to ``m1 / (m - 1) - eps_m`` as in the thesis (``inf``
    when m = 1), which makes every matrix inside the bounds strictly diagonally dominant.
    """

    m1: float | Sequence[float]
    m2: float | Sequence[float] | None = None
    eps_m: float = 1e-6


def _fmt(x: float) -> str:
    return f"{float(x):.6g}"


def beta_array(beta, n_agents: int | None, m: int | None, field: str = "beta"):
    """beta as float ``(N, m, m)`` and whether one shared matrix was given; FormationError
    naming ``field`` for a shape that is not square matrices of ``m`` (one per agent)."""
    try:
        arr = np.asarray(beta, dtype=float)
    except (TypeError, ValueError):
        raise FormationError(
            f"{field}: expected an (m, m) matrix of numbers, got {beta!r}"
        ) from None
    shared = arr.ndim == 2
    if shared:
        arr = arr[None] if n_agents is None else np.broadcast_to(arr, (n_agents, *arr.shape))
    want = "(m, m)" if m is None else f"({m}, {m})"
    want_n = f"({'N' if n_agents is None else n_agents}, {'m' if m is None else m}, ...)"
    if arr.ndim != 3 or arr.shape[1] != arr.shape[2] or arr.shape[1] < 1:
        raise FormationError(
            f"{field}: expected shape {want} or {want_n} square, got {np.shape(beta)}"
        )
    if m is not None and arr.shape[1] != m:
        raise FormationError(
            f"{field}: expected {want} matrices for dim = {m}, got {np.shape(beta)}"
        )
    if n_agents is not None and arr.shape[0] != n_agents:
        raise FormationError(
            f"{field}: expected one matrix per agent ({n_agents}), got {arr.shape[0]}"
        )
    return arr, shared


def _row_bounds(value, m: int, name: str) -> np.ndarray:
    arr = np.broadcast_to(np.asarray(value, dtype=float), (m,)) if np.ndim(value) <= 1 else None
    if arr is None or arr.shape != (m,):
        raise FormationError(f"bounds.{name}: expected a number or {m} values, got {value!r}")
    if not np.all(arr > 0) or np.any(np.isnan(arr)):
        raise FormationError(f"bounds.{name}: must be > 0, got {arr.tolist()}")
    return arr


def check_assumption_4_2_1(beta, bounds: BetaBounds | dict | None = None, diag_signs=None) -> None:
    """Check beta against Assumption 4.2.1 (i)-(ii); raise one-line FormationError.

    Parameters
    ----------
    beta:
        One ``(m, m)`` matrix (named ``beta`` in messages) or ``(N, m, m)``, one per agent
        (named ``beta[i]``, agents 1-based). Rows and entries are 1-based as in the thesis.
    bounds:
        :class:`BetaBounds` (or a dict of its fields) for part (ii); ``None`` skips (ii).
    diag_signs:
        The known signs of the diagonal (part (i)): ``m`` values of +1/-1; ``None`` only
        requires a nonzero diagonal.

    Raises
    ------
    FormationError
        Non-finite entries, wrong shape, zero diagonal, wrong diagonal sign, a row that
        is not strictly diagonally dominant (|beta_jj| > sum_{k != j} |beta_jk|), or an
        entry outside the bounds.
    """
    arr, shared = beta_array(beta, None, None)
    n, m = arr.shape[0], arr.shape[1]
    if bounds is not None and not isinstance(bounds, BetaBounds):
        bounds = BetaBounds(**bounds) if isinstance(bounds, dict) else BetaBounds(*bounds)
    signs = None
    if diag_signs is not None:
        signs = np.asarray(diag_signs, dtype=float)
        if signs.shape != (m,) or not np.all(np.isin(signs, (-1.0, 1.0))):
            raise FormationError(f"diag_signs: expected {m} values of +1 or -1, got {diag_signs!r}")
    m1 = m2 = None
    if bounds is not None:
        m1 = _row_bounds(bounds.m1, m, "m1")
        if not (isinstance(bounds.eps_m, (int, float)) and bounds.eps_m > 0):
            raise FormationError(f"must be > 0, got {bounds.eps_m!r}", field="bounds.eps_m")
        if bounds.m2 is None:
            m2 = np.full(m, np.inf) if m == 1 else m1 / (m - 1) - bounds.eps_m
        else:
            m2 = _row_bounds(bounds.m2, m, "m2")
    for a in range(n):
        name = "beta" if shared else f"beta[{a + 1}]"
        b = arr[a]
        bad = np.argwhere(~np.isfinite(b))
        if bad.size:
            j, k = bad[0]
            raise FormationError(f"entry ({j + 1}, {k + 1}) is not finite ({b[j, k]})", field=name)
        for j in range(m):
            d = abs(b[j, j])
            off = [abs(b[j, k]) for k in range(m) if k != j]
            tag = f"beta_{j + 1}{j + 1}"
            if d == 0.0:
                raise FormationError(
                    f"{name}: {tag} = 0, the diagonal must be nonzero ({ASSUMPTION} (i))"
                )
            if signs is not None and np.sign(b[j, j]) != signs[j]:
                raise FormationError(
                    f"{name}: {tag} = {_fmt(b[j, j])} has not the known sign {int(signs[j]):+d} "
                    f"({ASSUMPTION} (i))"
                )
            if m > 1 and not d > sum(off):
                terms = " + ".join(_fmt(v) for v in off)
                raise FormationError(
                    f"{name}: row {j + 1} is not diagonally dominant: |{tag}| = {_fmt(d)} <= "
                    f"{terms} ({ASSUMPTION} (i))"
                )
            if m1 is None:
                continue
            if d < m1[j]:
                raise FormationError(
                    f"{name}: |{tag}| = {_fmt(d)} < M_{j + 1},1 = {_fmt(m1[j])} ({ASSUMPTION} (ii))"
                )
            for k in range(m):
                if k != j and abs(b[j, k]) > m2[j]:
                    raise FormationError(
                        f"{name}: |beta_{j + 1}{k + 1}| = {_fmt(abs(b[j, k]))} > M_{j + 1},2 = "
                        f"{_fmt(m2[j])} ({ASSUMPTION} (ii))"
                    )
