"""Write the pre-redesign record of every built-in scenario (tests/test_builtin_results.py).

Run once, at the commit named in ``tests/data/builtin_results/SOURCE``, before the law,
plant and sensor contract changed:

    python tests/data/make_builtin_results.py

For each built-in scenario it runs the scenario as ``formationkit run`` does and keeps,
for every recorded variable, its dims, shape, 12 records evenly spread over the run
(first and last included) and the sum of abs over all records, in
``tests/data/builtin_results/NAME.npz``. The test reruns the scenario with the current
code and compares to 1e-12.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent / "builtin_results"
RECORDS = 12


def digest(ds) -> dict[str, np.ndarray]:
    """Arrays kept of a result dataset: sampled records and abs-sums of every variable."""
    out = {}
    n_time = ds.sizes["time"]
    picks = np.unique(np.linspace(0, n_time - 1, RECORDS).round().astype(int))
    out["time"] = ds["time"].values[picks]
    dims = {}
    for name in sorted(ds.data_vars):
        values = np.asarray(ds[name].values, dtype=float)
        dims[name] = list(ds[name].dims)
        if "time" in ds[name].dims and ds[name].dims[0] == "time":
            out[f"{name}.records"] = values[picks]
        else:
            out[f"{name}.records"] = values
        out[f"{name}.abs_sum"] = np.array(np.nansum(np.abs(values)))
        out[f"{name}.shape"] = np.array(values.shape)
    out["dims"] = np.array(json.dumps(dims))
    return out


def main(names: list[str]) -> None:
    from formationkit.runner import run_scenario
    from formationkit.scenarios import builtin_names

    HERE.mkdir(parents=True, exist_ok=True)
    commit = subprocess.run(
        ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True
    ).stdout.strip()
    (HERE / "SOURCE").write_text(commit + "\n")
    for name in names or builtin_names():
        ds = run_scenario(name).dataset
        np.savez_compressed(HERE / f"{name}.npz", **digest(ds))
        print(name, ds.sizes["time"], "records", len(ds.data_vars), "variables", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
