"""``python -m formationkit.cli``: the formationkit command."""

from formationkit.cli import main

main()
