"""Settings given in Python, checked by their pydantic model: a bad one is a FormationError.

For the parts that take loose values from Python (an estimator's settings, the gains of an
analysis function): the model holds the constraints, with the types a law's ``Params`` use,
and the message has the scenario format's wording (``must be > 0, got 0``).
"""

from __future__ import annotations

from pydantic import BaseModel, ValidationError


def checked(model: type[BaseModel], values: dict, prefix: str) -> BaseModel:
    """``model`` of ``values``, or a FormationError on ``prefix.<field>`` naming the value
    (the scenario format's wording, :func:`formationkit.scenarios.validation.validation_error`)."""
    from formationkit.scenarios.validation import validation_error

    try:
        return model.model_validate(values)
    except ValidationError as exc:
        raise validation_error(exc, model, tuple(prefix.split("."))) from None
