"""Report of the chapter-5 Monte Carlo sweep (examples/sweeps/ch5-monte-carlo.toml).

    formationkit sweep examples/sweeps/ch5-monte-carlo.toml --out results/ch5-monte-carlo
    python examples/ch5_monte_carlo_report.py results/ch5-monte-carlo

Reads the sweep store and prints, as Markdown, the fraction of runs within LEVEL of p_A* at
t = 200 s (Theorem 5.4.1 claims every run converges), for layouts of triangle quality at
least MIN_QUALITY and for the others; the distribution of settling times; the failures by
layout quality, by target inside or outside the stations' triangle, and, for a sample of
them re-run one by one, whether the covariance kept resetting and how far the estimates
were at the end. Writes DIR/settling-vs-quality.png.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

LEVEL = 0.05
MIN_QUALITY = 0.2
RERUN = 12


def inside_triangle(p, tri) -> bool:
    a, b, c = tri
    m = np.column_stack([b - a, c - a])
    u, v = np.linalg.solve(m, p - a)
    return bool(u >= 0 and v >= 0 and u + v <= 1)


def main(folder: str) -> None:
    from formationkit.control.radical_axis import layout_quality
    from formationkit.plotting.scale import load_pyplot
    from formationkit.sweep import open_sweep

    ds = open_sweep(folder)
    stations = np.asarray(ds["world.stations"].values, dtype=float)
    targets = np.asarray(ds["law.target_points"].values, dtype=float)[:, 0]
    starts = np.asarray(ds["initial.positions"].values, dtype=float)[:, 0]
    quality = np.array([layout_quality(s) for s in stations])
    final = ds["final_tracking_error"].values
    settle = ds["tracking_settling_time"].values
    failed = ds["failed"].values.astype(bool)
    inside = np.array([inside_triangle(t, s) for t, s in zip(targets, stations, strict=True)])
    ok = (final < LEVEL) & ~failed
    good = quality >= MIN_QUALITY
    n = final.size

    print(f"# Chapter 5 Monte Carlo: {n} runs of {ds.attrs.get('sweep_name')}\n")
    print(f"- blew up: {int(failed.sum())}")
    for label, mask in ((f"quality >= {MIN_QUALITY}", good), (f"quality < {MIN_QUALITY}", ~good)):
        print(
            f"- {label}: {int(mask.sum())} runs, {ok[mask].mean():.4f} within {LEVEL} m of p_A* "
            f"at t = 200 s"
        )
    for label, mask in (("target inside the triangle", inside), ("target outside", ~inside)):
        sel = mask & good
        print(f"- {label} (quality >= {MIN_QUALITY}): {int(sel.sum())} runs, {ok[sel].mean():.4f}")
    levels = [0.05, 0.1, 0.2, 0.5, 1.0]
    fractions = ", ".join(f"{(final[good] < v).mean():.3f} within {v:g} m" for v in levels)
    print(f"- quality >= {MIN_QUALITY}, at t = 200 s: {fractions}")
    worst = np.argsort(final)[::-1][:5]
    print(
        "- the five largest final errors: "
        + "; ".join(
            f"run {k}: {final[k]:.3g} m (quality {quality[k]:.3f}, target "
            f"{'inside' if inside[k] else 'outside'}, {np.linalg.norm(targets[k]):.1f} m from 0)"
            for k in worst
        )
    )
    finite = np.isfinite(settle) & good
    q = np.percentile(settle[finite], [10, 50, 90, 99]) if finite.any() else [np.nan] * 4
    print(
        f"- settling time (below {LEVEL} m for good), quality >= {MIN_QUALITY}: "
        f"{finite.sum()} runs settle; 10/50/90/99 % quantiles {q[0]:.1f} / {q[1]:.1f} / "
        f"{q[2]:.1f} / {q[3]:.1f} s"
    )
    print("\n| layout quality | runs | within 0.05 m at 200 s | median final error |")
    print("|---|---|---|---|")
    edges = [0.0, 0.05, 0.1, 0.2, 0.4, 0.6, 0.8, 1.0]
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = (quality >= lo) & (quality < hi)
        if sel.any():
            cells = [f"[{lo}, {hi})", int(sel.sum()), f"{ok[sel].mean():.3f}"]
            cells.append(f"{np.median(final[sel]):.3g}")
            print("| " + " | ".join(map(str, cells)) + " |")

    plt = load_pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    shown = np.where(np.isfinite(settle), settle, 210.0)
    for mask, colour, label in (
        (inside, "tab:blue", "target inside"),
        (~inside, "tab:orange", "outside"),
    ):
        ax.scatter(quality[mask], shown[mask], s=3, alpha=0.5, color=colour, label=label)
    ax.axhline(200, color="gray", lw=0.8, ls=":")
    ax.text(0.0, 203, "never settled (drawn at 210 s)", fontsize=7, color="gray")
    ax.axvline(MIN_QUALITY, color="black", lw=0.8, ls="--")
    ax.set_xlabel("layout quality (smallest / largest singular value of the centred stations)")
    ax.set_ylabel(f"settling time below {LEVEL} m [s]")
    ax.legend(loc="lower right", markerscale=4)
    ax.set_title("Theorem 5.4.1 on random layouts: settling time against layout quality")
    fig.tight_layout()
    out = Path(folder) / "settling-vs-quality.png"
    fig.savefig(out, dpi=120)
    print(f"\nfigure: {out}")

    bad = np.flatnonzero(~ok & good)
    if bad.size:
        print(
            f"\n## {RERUN // 2} of the {bad.size} failures of quality >= {MIN_QUALITY} and the "
            f"{RERUN - RERUN // 2} worst runs, re-run\n"
        )
        print("| run | quality | target inside | final error | resets | last reset [s] | e error |")
        print("|---|---|---|---|---|---|---|")
        from formationkit.runner import run_scenario

        base = ["simulation.dt=0.002", "simulation.save_dt=0.5"]
        for k in np.concatenate([bad[: RERUN // 2], worst[: RERUN - RERUN // 2]]):
            sets = base + [
                f"world.stations={stations[k].tolist()}",
                f"law.target_points={[targets[k].tolist()]}",
                f"initial.positions={[starts[k].tolist()]}",
            ]
            res = run_scenario("fig5.4", overrides=sets).dataset
            resets = res["resets"].values[:, 0]
            t = res["time"].values
            last = t[np.argmax(resets == resets[-1])] if resets[-1] > 0 else 0.0
            e_err = res["e_error"].values[-1].max()
            print(
                f"| {k} | {quality[k]:.3f} | {inside[k]} | {final[k]:.3g} | {int(resets[-1])} | "
                f"{last:.1f} | {e_err:.3g} |"
            )


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "results/ch5-monte-carlo")
