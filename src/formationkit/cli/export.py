"""``formationkit export``: a saved result as a log that robotics tools open (docs/mcap.md).

:func:`export_result` writes ``RESULT.nc`` as an MCAP file of ROS 2 messages through
:class:`formationkit.deploy.mcap_log.McapLog`: every record's agent poses (with the heading
where the result has one), the constraint edges, the stations and the targets, and where
foxglove-sdk is importable the same scene as Foxglove entities.
"""

from __future__ import annotations

import os
from pathlib import Path

import typer

from formationkit.cli.app import PLUGIN_HELP, app, load_plugins
from formationkit.errors import FormationError, ScenarioError

__all__ = ["export", "export_result"]

_VARIABLE = {  # McapLog's argument -> the result's variable it came from (for messages)
    "positions": "position",
    "headings": "heading",
    "t": "time",
    "stations": "station_position",
    "targets": "target",
    "edges": "edge",
    "agents": "agent",
    "dim": "axis",
}


@app.command()
def export(
    result: Path = typer.Argument(..., help="A result file (result.nc), or its folder."),
    mcap: str = typer.Option(..., "--mcap", help="The log to write: FILE.mcap (ROS 2 profile)."),
    force: bool = typer.Option(False, "--force", help="Replace FILE.mcap if it exists."),
    scene: bool | None = typer.Option(
        None,
        "--scene/--no-scene",
        help="Add the Foxglove /scene topic (default: when foxglove-sdk is installed); "
        "--no-scene writes ROS 2 (CDR) topics only, as `ros2 bag play` of Humble or Jazzy needs.",
    ),
    ros_distro: str = typer.Option(
        "jazzy", "--ros-distro", help="Marker layout: humble, or iron/jazzy/kilted/rolling."
    ),
    plugin: list[Path] = typer.Option([], "--plugin", help=PLUGIN_HELP),
) -> None:
    """Export a result as an MCAP log (ROS 2): agent poses, edges, stations, targets."""
    load_plugins(plugin)
    typer.echo(str(export_result(result, mcap, force, scene=scene, ros_distro=ros_distro)))


def export_result(
    result_nc: str | os.PathLike,
    mcap_path: str | os.PathLike,
    force: bool = False,
    *,
    scene: bool | None = None,
    ros_distro: str = "jazzy",
) -> Path:
    """Write the result ``result_nc`` as the MCAP file ``mcap_path``; returns its path.

    Every record becomes one message per topic, stamped with the record's time
    (docs/mcap.md lists the topics). ``scene`` and ``ros_distro`` are
    :class:`~formationkit.deploy.mcap_log.McapLog`'s. The file appears whole or not at all.

    Raises
    ------
    FormationError
        One line naming the place or the option: no such result, not a result, an
        ``--mcap`` that does not end in ``.mcap``, is a folder, is under a file, is in a
        folder that cannot be written, exists (without ``force``) or is the result itself,
        ``--scene`` without foxglove-sdk, an unknown ``--ros-distro``.
    """
    from formationkit.deploy.mcap_log import ROS_DISTROS, McapLog, foxglove_available
    from formationkit.outputs import check_output_file
    from formationkit.show import load_result

    source = str(result_nc)
    ds = load_result(result_nc)
    if ros_distro not in ROS_DISTROS:
        choices = ", ".join(ROS_DISTROS)
        raise FormationError(f"must be one of {choices}, got {ros_distro!r}", field="--ros-distro")
    if scene and not foxglove_available():
        raise FormationError(
            "needs foxglove-sdk: pip install 'formationkit[foxglove]'", field="--scene"
        )
    path = check_output_file(mcap_path, "--mcap")
    if path.suffix.lower() != ".mcap":
        raise FormationError(f"must end in .mcap, got {str(path)!r}", field="--mcap")
    if path.exists():
        nc = Path(result_nc) / "result.nc" if Path(result_nc).is_dir() else Path(result_nc)
        if path.resolve() == nc.resolve():
            raise FormationError(f"{path} is the result being exported", field="--mcap")
        if not force:
            raise FormationError(f"{path} exists; add --force to replace it", field="--mcap")
    run = _run(ds, source)
    try:
        with McapLog(
            path, run["agents"], run["dim"], run["edges"], scene=scene, ros_distro=ros_distro,
            metadata=run["metadata"],
        ) as log:  # fmt: skip
            for k, t in enumerate(run["time"]):
                log.write(
                    t, run["position"][k],
                    None if run["heading"] is None else run["heading"][k],
                    stations=None if run["stations"] is None else run["stations"][k],
                    targets=None if run["targets"] is None else run["targets"][k],
                )  # fmt: skip
    except FormationError as err:
        if err.field in _VARIABLE:  # the result's data is at fault: name the file and variable
            raise ScenarioError(err.detail, source=source, field=_VARIABLE[err.field]) from None
        raise
    return path


def _run(ds, source: str) -> dict:
    """What the log needs of a result: times, agents, positions, headings, edges, points."""
    import numpy as np

    from formationkit.show import scenario_of

    def refuse(message: str, field: str):
        return ScenarioError(f"not a formationkit result: {message}", source=source, field=field)

    dim = int(ds.sizes["axis"])
    if dim not in (2, 3):
        raise refuse(f"its axis has {dim} labels, not 2 or 3", "axis")
    try:
        agents = [int(a) for a in np.asarray(ds["agent"].values)]
    except (TypeError, ValueError):
        raise refuse("its agent labels are not numbers", "agent") from None

    def records(name: str, *dims: str):
        if name not in ds or set(ds[name].dims) != {"time", *dims}:
            return None
        return np.asarray(ds[name].transpose("time", *dims).values, dtype=float)

    sc, _ = scenario_of(ds)
    stations = records("station_position", "station", "axis")
    if stations is None and sc is not None and sc.world is not None:
        stations = np.broadcast_to(
            sc.world.stations, (ds.sizes["time"], *np.shape(sc.world.stations))
        )
    if sc is not None and sc.formation is not None:
        edges = [tuple(edge) for edge in sc.formation.edges]
    else:
        labels = np.asarray(ds["edge"].values) if "edge" in ds.coords else []
        try:
            edges = [tuple(int(a) for a in str(label).split("-")) for label in labels]
        except ValueError:
            raise refuse(f"its edges are not labelled 'i-j': {list(labels)[:3]}", "edge") from None
    attrs = {k: ds.attrs.get(k, "") for k in ("scenario_name", "formationkit_version", "scenario",
                                              "overrides")}  # fmt: skip
    return {
        "time": np.asarray(ds["time"].values, dtype=float),
        "agents": agents,
        "dim": dim,
        "position": records("position", "agent", "axis"),
        "heading": records("heading", "agent"),
        "edges": edges,
        "stations": stations,
        "targets": records("target", "agent", "axis"),
        "metadata": {**attrs, "result": source, "frame": "world", "time": "run time, s"},
    }
