"""Report of a chapter-6 region sweep (examples/sweeps/ch6-region-*.toml): where the law works.

    formationkit sweep examples/sweeps/ch6-region-thesis.toml --out results/ch6-region-thesis
    python examples/ch6_region_report.py results/ch6-region-thesis

Each run of the station-keeping law (6.18)-(6.21) is marked **reached** (e_A <= eps_d by the
end, where the law stops), **escaped** (not reached, and ending farther from p_A* than it
started) or **stalled** (neither). Prints the fractions as Markdown, per heading and in all,
re-runs a sample at dt = 0.001 to check the class does not hang on the sweep's step, and
writes DIR/region.png: one map per initial heading.
"""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

import numpy as np

CLASSES = ("reached", "stalled", "escaped")
SAMPLE = 48


def classify(captured_end, start_error, final_error) -> np.ndarray:
    """0 reached, 1 stalled, 2 escaped, per run."""
    reached = captured_end > 0.5
    escaped = ~reached & (final_error > start_error)
    return np.where(reached, 0, np.where(escaped, 2, 1))


def main(folder: str) -> None:
    from formationkit.plotting.scale import load_pyplot
    from formationkit.scenarios import load_scenario, resolve
    from formationkit.scenarios.build import build
    from formationkit.sim import simulate
    from formationkit.sweep import open_sweep

    ds = open_sweep(folder)
    sets = list(tomllib.loads(ds.attrs["sweep_file"])["set"])

    def setting(key):
        text = next(s for s in sets if s.startswith(key + "="))
        return np.asarray(tomllib.loads("v = " + text.split("=", 1)[1])["v"], dtype=float)

    target, stations = setting("law.target_points"), setting("world.stations")
    starts = np.asarray(ds["initial.positions"].values, dtype=float)[:, 0]
    headings = np.asarray(ds["initial.headings"].values, dtype=float)[:, 0]
    captured = np.asarray(ds["captured"].values).reshape(starts.shape[0], -1)[:, -1]
    final = ds["final_tracking_error"].values
    start_error = np.linalg.norm(starts - target, axis=-1)
    cls = classify(captured, start_error, final)
    name = ds.attrs["sweep_name"]
    print(f"# {name}: {cls.size} runs\n")
    print("| heading [deg] | reached | stalled | escaped |")
    print("|---|---|---|---|")
    unique = np.unique(np.round(headings, 6))
    for h in unique:
        sel = np.isclose(headings, h)
        shares = [np.mean(cls[sel] == k) for k in range(3)]
        print(f"| {np.degrees(h):.0f} | " + " | ".join(f"{s:.3f}" for s in shares) + " |")
    shares = [np.mean(cls == k) for k in range(3)]
    print("| all | " + " | ".join(f"**{s:.3f}**" for s in shares) + " |\n")

    # the class at the sweep's dt = 0.005 against dt = 0.001, on a sample
    rng = np.random.default_rng(0)
    pick = rng.choice(cls.size, size=min(SAMPLE, cls.size), replace=False)
    source, text = resolve("fig6.7")
    agree = 0
    for k in pick:
        overrides = [s for s in sets if not s.startswith("simulation.")]
        overrides += [
            f"initial.positions=[{starts[k].tolist()}]",
            f"initial.headings=[{headings[k]}]",
            "simulation.duration=200",
            "simulation.save_dt=0.5",
        ]
        b = build(load_scenario(text, source, overrides), source)
        run = simulate(b.loop, b.state0, 200.0, 1e-3, save_dt=0.5)
        fine = classify(
            run["captured"][-1:, 0], start_error[k : k + 1], run["tracking_error"][-1:, 0]
        )[0]
        agree += int(fine == cls[k])
    print(f"- class at dt = 0.001 equals the sweep's (dt = 0.005) in {agree} of {pick.size} runs")

    plt = load_pyplot()
    n = unique.size
    cols = 4
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.2 * rows), squeeze=False)
    colours = np.array([[0.17, 0.63, 0.17], [0.95, 0.75, 0.1], [0.84, 0.15, 0.16]])
    xs, ys = np.unique(starts[:, 0]), np.unique(starts[:, 1])
    for ax, h in zip(axes.ravel(), unique, strict=False):
        sel = np.isclose(headings, h)
        grid = np.full((ys.size, xs.size), 1)
        ix = np.searchsorted(xs, starts[sel, 0])
        iy = np.searchsorted(ys, starts[sel, 1])
        grid[iy, ix] = cls[sel]
        ax.imshow(
            colours[grid],
            origin="lower",
            extent=(xs[0] - 0.5, xs[-1] + 0.5, ys[0] - 0.5, ys[-1] + 0.5),
            interpolation="nearest",
        )
        ax.plot(*target, "*", color="black", ms=10)
        ax.plot(*stations.T, "^", color="white", mec="black", ms=7)
        ax.set_title(f"theta_h(0) = {np.degrees(h):.0f} deg", fontsize=9)
        ax.tick_params(labelsize=7)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    fig.suptitle(
        f"{name}: reached (green), stalled (yellow), escaped (red); shares "
        + ", ".join(f"{c} {s:.2f}" for c, s in zip(CLASSES, shares, strict=True))
    )
    fig.tight_layout()
    fig.savefig(Path(folder) / "region.png", dpi=110)
    print(f"- figure: {Path(folder) / 'region.png'}")


if __name__ == "__main__":
    main(sys.argv[1])
