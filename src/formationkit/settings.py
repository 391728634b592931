"""Settings given in Python, checked by their pydantic model: a bad one is a FormationError.

For the parts that take loose values from Python (an estimator's settings, the gains of an
analysis function): the model holds the constraints, with the types a law's ``Params`` use,
and the message has the scenario format's wording (``must be > 0, got 0``).
"""

from __future__ import annotations

from pydantic import BaseModel, ValidationError

from formationkit.errors import FormationError


def checked(model: type[BaseModel], values: dict, prefix: str) -> BaseModel:
    """``model`` of ``values``, or a FormationError on ``prefix.<field>`` naming the value."""
    from formationkit.scenarios.validation import error_message  # the format's wording

    try:
        return model.model_validate(values)
    except ValidationError as exc:
        err = exc.errors()[0]
        name, *rest = err["loc"] or ("",)
        index = "".join(f"[{k}]" for k in rest if isinstance(k, int))  # not a union's tag
        field = f"{prefix}.{name}{index}" if name else prefix
        raise FormationError(error_message(err), field=field) from None
