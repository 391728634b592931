"""Sweeps: many runs of one base scenario over varied fields and noise seeds (docs/sweep-format.md).

``formationkit sweep FILE --out DIR`` (or :func:`run_sweep`) expands the sweep
file into runs, groups runs of equal shapes, runs each group in vmapped chunks
(one compile per group), and writes ``DIR/sweep.zarr`` (read it with
:func:`open_sweep`) and ``DIR/summary.csv``. A killed sweep started again with
the same command resumes where it stopped, trusting only the rows whose files are
as recorded when they were written (:mod:`formationkit.sweep.checks`); a sweep too
big for this machine is refused before it is planned (:mod:`formationkit.sweep.sizing`).
"""

from formationkit.sweep.plan import Plan, make_plan
from formationkit.sweep.run import SweepOutcome, run_builtin_sweep, run_sweep, summary_table
from formationkit.sweep.spec import SweepFile, load_sweep, parse_sweep
from formationkit.sweep.store import open_sweep

__all__ = [
    "run_builtin_sweep",
    "Plan",
    "SweepFile",
    "SweepOutcome",
    "load_sweep",
    "make_plan",
    "open_sweep",
    "parse_sweep",
    "run_sweep",
    "summary_table",
]
