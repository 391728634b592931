"""Every built-in figure stays readable from 1 to 1000 agents, measured on the drawn figure.

Each figure kind of ``formationkit.plotting.FIGURES`` is drawn (Agg) from a synthetic result
shaped like a run's (the variable names and dims of ``sim/trajectory.py``, the laws and the
station truth) at N = 5, 12, 50 and 500, and the rendered figure is measured: every legend
lies inside the figure, covers at most a quarter of its axes and has at most a dozen entries;
past a dozen agents no legend names an agent and a colour scale ("agent" colorbar) or
percentile bands stand in; every subscripted number is braced (``$A_{10}$``) and renders with
its digits subscripted; a 3D result gets 3D axes; drawing warns of nothing (tight_layout).
"""

from __future__ import annotations

import re
import time
import warnings

import matplotlib
import numpy as np
import pytest
import xarray as xr

matplotlib.use("Agg")

from formationkit.plotting import FIGURES, load_pyplot  # noqa: E402
from formationkit.plotting.scale import (  # noqa: E402
    MAX_LABELLED,
    agent_label,
    coincident_groups,
    group_label,
)

SIZES = (5, 12, 50, 500)
LEGEND_AREA_MAX = 0.25
T = 121


def _time() -> np.ndarray:
    return np.linspace(0.0, 6.0, T)


def _decay(rng, t, n, scale=1.0) -> np.ndarray:
    """``(T, n)`` positive decaying curves, distinct per column."""
    rate = rng.uniform(0.3, 2.0, n)
    return scale * rng.uniform(0.2, 1.0, n) * np.exp(-np.outer(t, rate)) + 1e-6


def formation_result(n: int, dim: int = 2, sliding: bool = True, seed: int = 0) -> xr.Dataset:
    """A formation law's result: the loop's, a double integrator's and the adaptive laws'
    variables, on the edges (k, k-1), (k, k-2) (agent k follows k-1 and k-2)."""
    rng = np.random.default_rng(seed)
    t = _time()
    axes = ["x", "y", "z"][:dim]
    base = rng.uniform(0, np.sqrt(n), (n, dim))
    phase = rng.uniform(0, 2 * np.pi, n)
    wave = np.stack(
        [0.1 * t[:, None] + 0.1 * np.sin(2 * t[:, None] + phase), np.cos(t[:, None] + phase)], -1
    )
    if dim == 3:
        wave = np.concatenate([wave, 0.2 * np.sin(0.5 * t[:, None] + phase)[..., None]], -1)
    pos = base[None] + wave  # (T, n, dim)
    vel = np.gradient(pos, t, axis=0)
    edges = [(k, k - 1) for k in range(2, n + 1)] + [(k, k - 2) for k in range(3, n + 1)]
    signs = rng.choice([-1.0, 1.0], len(edges))
    tv = ("time", "agent", "axis")
    data = {
        "position": (tv, pos),
        "velocity": (tv, vel),
        "control": (tv, vel),
        "zeta": (tv, rng.normal(size=(1, n, dim)) * np.exp(-t)[:, None, None]),
        "distance_error": (("time", "edge"), signs * _decay(rng, t, len(edges))),
        "tracking_error": (("time", "tracked_agent"), _decay(rng, t, n)),
        "velocity_error": (("time", "agent"), _decay(rng, t, n) * (np.arange(n) > 0)),
        "prediction_error": (tv, _decay(rng, t, n * dim).reshape(T, n, dim)),
        "parameter_error": (("time", "agent"), _decay(rng, t, n, 0.2)),
        "uses_estimate": (("time", "agent"), np.ones((T, n))),
    }
    if sliding:
        e = _decay(rng, t, n * dim).reshape(T, n, dim) * (np.arange(n) > 0)[None, :, None]
        data["sliding_error"] = (tv, e)
    coords = {
        "time": t,
        "agent": np.arange(1, n + 1),
        "axis": axes,
        "edge": [f"{i}-{j}" for i, j in edges],
        "tracked_agent": np.arange(1, n + 1),
    }
    return xr.Dataset(data, coords=coords, attrs={"scenario_name": f"synthetic-{n}"})


def speed_profile_result(n: int) -> xr.Dataset:
    """A speed-profile law's result (s_1, s_2, f_12): its speeds figure does not grow with N."""
    ds = formation_result(n, sliding=False)
    t = ds["time"].values
    extra = {"s_1": 1 - np.exp(-t), "s_2": 1 + 0.1 * np.exp(-t), "f_12": 1 - np.exp(-t)}
    return ds.assign({k: ("time", v) for k, v in extra.items()})


def station_result(n: int, dim: int = 2, stations: int = 4, pairs: int = 3) -> xr.Dataset:
    """A station-keeping result with the stations' truth (``analysis/stations.py``)."""
    rng = np.random.default_rng(1)
    t = _time()
    target = rng.uniform(-5, 5, (n, dim))
    start = rng.uniform(-20, 20, (n, dim))
    w = np.exp(-t)[:, None, None]
    pos = target[None] + (start - target)[None] * w
    st = np.broadcast_to(rng.uniform(-10, 10, (stations, dim)), (T, stations, dim))
    data = {
        "position": (("time", "agent", "axis"), pos),
        "station_position": (("time", "station", "axis"), st),
        "target": (("time", "agent", "axis"), np.broadcast_to(target, (T, n, dim))),
        "tracking_error": (("time", "tracked_agent"), _decay(rng, t, n, 10)),
        "generator_error": (("time", "agent"), _decay(rng, t, n)),
        "e_error": (("time", "agent", "pair"), _decay(rng, t, n * pairs).reshape(T, n, pairs)),
        "p_N_error": (("time", "agent"), _decay(rng, t, n)),
    }
    coords = {
        "time": t,
        "agent": np.arange(1, n + 1),
        "axis": ["x", "y", "z"][:dim],
        "tracked_agent": np.arange(1, n + 1),
    }
    return xr.Dataset(data, coords=coords)


def capture_result(n: int) -> xr.Dataset:
    """A range-only target capture result (unicycles; ``input`` = v, omega)."""
    rng = np.random.default_rng(2)
    t = _time()
    ds = station_result(n, 2, stations=1)
    rng_t = 30 * _decay(rng, t, n)
    rate = np.gradient(rng_t, t, axis=0)
    data = {
        "range": (("time", "agent"), rng_t),
        "station_range_rate": (("time", "agent", "station"), rate[:, :, None]),
        "filtered_range_rate": (("time", "agent"), rate * (1 - np.exp(-5 * t))[:, None]),
        "heading": (("time", "agent"), np.cos(t)[:, None] + rng.normal(size=n)),
        "control": (("time", "agent", "input"), np.stack([1 + 0 * rate, np.sin(rate)], -1)),
        "range_error": (("time", "agent"), rng_t - 1),
        "range_error_rate": (("time", "agent"), rate),
    }
    return ds.assign(data).assign_coords(input=["v", "omega"])


BUILDERS = {
    "station_path": station_result,
    "station_errors": station_result,
    "capture_signals": capture_result,
    "heading_inputs": capture_result,
    "range_error": capture_result,
}
"""Figure kind -> builder of a result it draws (default :func:`formation_result`)."""
FIXED = {"formation_totals"}  # a figure with no per-agent curve: nothing to scale


def result_for(name: str, n: int, dim: int = 2) -> xr.Dataset:
    builder = BUILDERS.get(name)
    if builder is station_result:
        return station_result(n, dim)
    if builder is not None:
        return builder(n)
    return formation_result(n, dim)


def draw(plot, ds):
    """The figure drawn (Agg), failing on any warning while it is made and drawn."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        fig = plot(ds)
        fig.canvas.draw()
    return fig


def _area(bbox) -> float:
    return max(bbox.width, 0.0) * max(bbox.height, 0.0)


def legends(fig) -> list:
    """``(legend, axes or None)`` of every legend of ``fig``."""
    out = [(ax.get_legend(), ax) for ax in fig.axes if ax.get_legend() is not None]
    return out + [(legend, None) for legend in fig.legends]


def _within(box, frame, tol: float = 1.0) -> bool:
    return (
        box.x0 >= frame.x0 - tol
        and box.x1 <= frame.x1 + tol
        and box.y0 >= frame.y0 - tol
        and box.y1 <= frame.y1 + tol
    )


def _axes_labels(fig) -> list:
    """Titles, axis labels (colorbars' too) and legend texts of every axes of ``fig``."""
    out = []
    for ax in fig.axes:
        out += [ax.title, ax.xaxis.label, ax.yaxis.label]
        if ax.name == "3d":
            out.append(ax.zaxis.label)
    for legend, _ in legends(fig):
        out += list(legend.get_texts())
    return out


def measure(fig) -> dict:
    """What the tests check, read from the drawn figure."""
    from matplotlib.text import Text

    renderer = fig.canvas.get_renderer()
    rows = []
    for legend, ax in legends(fig):
        box = legend.get_window_extent(renderer)
        parent = (ax or fig).get_window_extent(renderer) if ax else fig.bbox
        rows.append(
            {
                "entries": len(legend.get_texts()),
                "inside": _within(box, fig.bbox),
                "fraction": _area(box) / _area(parent),
                "texts": [t.get_text() for t in legend.get_texts()],
            }
        )
    texts = [t for t in fig.findobj(Text) if t.get_text()]
    labels = [t for t in (*fig.texts, *_axes_labels(fig)) if t.get_text() and t.get_visible()]
    outside = [t.get_text() for t in labels if not _within(t.get_window_extent(renderer), fig.bbox)]
    return {
        "labels_outside": outside,
        "legends": rows,
        "texts": texts,
        "strings": [t.get_text() for t in texts],
        "colorbar_agent": any(ax.get_ylabel() == "agent" for ax in fig.axes),
        "bands": any("median of" in s for row in rows for s in row["texts"]),
        "three_d": any(ax.name == "3d" for ax in fig.axes),
        "titles": [ax.get_title() for ax in fig.axes],
    }


@pytest.fixture(scope="module")
def plt():
    return load_pyplot()


def test_every_figure_kind_has_a_synthetic_result():
    for name in FIGURES:
        ds = result_for(name, 5)
        assert isinstance(ds, xr.Dataset), name


CASES = [(name, n) for name in sorted(FIGURES) for n in SIZES]


@pytest.mark.parametrize(("name", "n"), CASES, ids=[f"{a}-N{n}" for a, n in CASES])
def test_a_figure_is_readable_at_any_size(name, n, plt):
    fig = draw(FIGURES[name], result_for(name, n))
    try:
        m = measure(fig)
        for row in m["legends"]:
            assert row["entries"] <= MAX_LABELLED, (name, n, row["entries"])
            assert row["inside"], f"{name} N={n}: a legend runs off the figure"
            assert row["fraction"] <= LEGEND_AREA_MAX, (name, n, round(row["fraction"], 3))
        assert not m["labels_outside"], f"{name} N={n}: off the figure: {m['labels_outside']}"
        for s in m["strings"]:
            assert not re.search(r"_(?!\{)\d\d", s), f"{name} N={n}: unbraced subscript {s!r}"
        if n > MAX_LABELLED:
            named = [s for row in m["legends"] for s in row["texts"] if "$A_{" in s]
            assert not named, f"{name} N={n}: the legend names agents {named[:3]}"
            if name not in FIXED:
                assert m["colorbar_agent"] or m["bands"], f"{name} N={n}: neither scale nor bands"
    finally:
        plt.close(fig)


def test_the_speed_profile_speeds_do_not_grow_with_n(plt):
    fig = draw(FIGURES["speeds"], speed_profile_result(50))
    try:
        m = measure(fig)
        assert [row["entries"] for row in m["legends"]] == [2, 1]
        assert all(row["inside"] and row["fraction"] <= LEGEND_AREA_MAX for row in m["legends"])
    finally:
        plt.close(fig)


@pytest.mark.parametrize("name", ["paths", "tracking_error", "parameter_error", "speeds"])
def test_agent_labels_past_nine_are_braced_and_render_subscripted(name, plt):
    fig = draw(FIGURES[name], formation_result(12))
    try:
        m = measure(fig)
        legend_texts = {s for row in m["legends"] for s in row["texts"]}
        assert {agent_label(k) for k in range(1, 13)} <= legend_texts
        by_text = {t.get_text(): t for t in m["texts"]}
        renderer = fig.canvas.get_renderer()
        one, ten = by_text["$A_{1}$"], by_text["$A_{10}$"]
        w1 = one.get_window_extent(renderer).width
        w10 = ten.get_window_extent(renderer).width
        broken = fig.text(0, 0, "$A_{1}0$", fontproperties=ten.get_fontproperties())
        w_broken = broken.get_window_extent(renderer).width
        broken.remove()
        assert w1 < w10 < w_broken, (w1, w10, w_broken)  # the 0 is subscripted too
    finally:
        plt.close(fig)


@pytest.mark.parametrize("name", ["paths", "station_path"])
@pytest.mark.parametrize("n", [5, 50, 500])
def test_a_3d_result_is_drawn_on_3d_axes(name, n, plt):
    fig = draw(FIGURES[name], result_for(name, n, dim=3))
    try:
        m = measure(fig)
        assert m["three_d"] or any("projection" in t for t in m["titles"])
        assert m["three_d"]
        assert not m["labels_outside"], m["labels_outside"]
        for row in m["legends"]:
            assert row["inside"] and row["fraction"] <= LEGEND_AREA_MAX
    finally:
        plt.close(fig)


def test_coinciding_curves_are_one_legend_entry(plt):
    ds = formation_result(5)
    err = ds["parameter_error"].values.copy()
    err[:, 1] = err[:, 0] * (1 + 1e-9)  # A1-A3 as fig4.2: equal to rounding
    err[:, 2] = err[:, 0]
    ds["parameter_error"] = (("time", "agent"), err)
    fig = draw(FIGURES["parameter_error"], ds)
    try:
        texts = measure(fig)["legends"][0]["texts"]
        assert texts == ["$A_{1}$-$A_{3}$ (equal)", "$A_{4}$", "$A_{5}$"]
        drawn = [line for line in fig.axes[0].get_lines() if line.get_label()[0] != "_"]
        assert len(drawn) == 3
    finally:
        plt.close(fig)


def test_coincident_groups_read_the_plotted_span():
    t = np.linspace(0, 1, 51)
    a = np.exp(-t)
    values = np.stack([a, a + 1e-5, a + 0.1, np.full_like(a, np.nan), a], axis=1)
    assert coincident_groups(values) == [[0, 1, 4], [2], [3]]
    small = 10.0 ** (-10 * t)  # 1 .. 1e-10: one decade apart on the tail only
    tail = np.where(t > 0.5, 10 * small, small)
    log = np.stack([small, small * 1.0001, tail], axis=1)
    assert coincident_groups(log) == [[0, 1, 2]]  # linear axis: all within 1e-4 of 1
    assert coincident_groups(log, log=True) == [[0, 1], [2]]  # a decade apart on a log axis


def test_an_equal_group_is_named_as_a_range_or_a_list():
    labels = [agent_label(k) for k in range(1, 6)]
    assert group_label(labels, [0, 1, 2]) == "$A_{1}$-$A_{3}$ (equal)"
    assert group_label(labels, [0, 2]) == "$A_{1}$, $A_{3}$ (equal)"
    assert group_label(labels, [3]) == "$A_{4}$"
    assert group_label(["(2-1)", "(3-1)", "(3-2)"], [0, 1, 2], ranges=False).endswith(
        "(3-2) (equal)"
    )


def test_figure_captions_have_no_markup():
    from formationkit.report.html import _figure_caption

    for name in FIGURES:
        caption = _figure_caption(name)
        assert "`" not in caption and ":func:" not in caption, (name, caption)
        assert caption and not caption.endswith((",", " the", " with")), (name, caption)


def test_paths_of_a_thousand_agents_draw_in_seconds(plt):
    ds = formation_result(1000)
    start = time.perf_counter()
    fig = draw(FIGURES["paths"], ds)
    seconds = time.perf_counter() - start
    try:
        assert measure(fig)["colorbar_agent"]
        assert seconds < 10, seconds  # about 1 s
    finally:
        plt.close(fig)
