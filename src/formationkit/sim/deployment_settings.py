"""What a real network and a real vehicle add to a run: the scenario's ``[deployment]`` table.

Every value's constraint lives here (the one place it is checked); what depends on the run
(a period that is a whole number of steps, a failure time inside the run, an agent that
exists) is checked by :meth:`DeploymentSettings.check_against`, naming the field. With no
``[deployment]`` table a run is bit-identical to one without the option.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from formationkit.errors import FormationError

Probability = Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]
Seconds = Annotated[float, Field(ge=0, allow_inf_nan=False)]
PositiveNumber = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class _Table(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Burst(_Table):
    """Bursty loss: a Gilbert-Elliott chain per message stream (one per row of a kind)."""

    enter: Probability = Field(description="probability a good stream turns bad at a message")
    leave: Probability = Field(description="probability a bad stream turns good at a message")
    loss_good: Probability = Field(0.0, description="probability a message is lost while good")
    loss_bad: Probability = Field(1.0, description="probability a message is lost while bad")


class Outliers(_Table):
    """Gross errors: a fraction of the messages carry an error of a fixed size."""

    fraction: Probability = Field(description="probability a message is an outlier")
    size: PositiveNumber = Field(
        description="size of the error (the kind's units): a random direction for vectors, "
        "a random sign for numbers"
    )


class Saturation(_Table):
    """Actuator limits on the vehicle's input: its norm, or each component."""

    norm: PositiveNumber | None = Field(None, description="largest norm of an agent's input")
    axis: PositiveNumber | None = Field(None, description="largest abs value of each component")

    @model_validator(mode="after")
    def _one_limit(self):
        if (self.norm is None) == (self.axis is None):
            raise ValueError("give exactly one of norm and axis")
        return self


class Failure(_Table):
    """An agent that fails at a time."""

    agent: Annotated[int, Field(ge=1)] = Field(description="the agent, 1-based")
    time: Seconds = Field(description="when it fails (s); from the first sample at or after it")
    mode: Literal["stop", "freeze", "vanish"] = Field(
        "stop",
        description="stop: it halts where it is; freeze: it keeps its last command; vanish: "
        "it halts and its neighbours no longer measure it (their rows of it are lost)",
    )


class DeploymentSettings(_Table):
    """Sampling, delay, loss, outliers, saturation and failures, as the engine runs them.

    The law runs every ``period`` (default: every step ``dt``) on the measurement messages
    that have arrived, and its command is held in between (zero-order hold). A message is
    made of each row the law reads at each sample; it arrives ``delay`` later (plus a
    random ``delay_jitter``), or is lost (``loss``, ``burst``); the law uses the newest
    message of each row that has arrived, and holds the last one otherwise.
    """

    period: PositiveNumber | None = Field(
        None, description="sampling period of the law (s), a whole number of steps dt"
    )
    delay: Seconds = Field(0.0, description="constant measurement delay (s), whole periods")
    delay_jitter: Seconds = Field(
        0.0,
        description="largest random extra delay of a message (s), whole periods; each "
        "message's is uniform on the whole periods 0..delay_jitter",
    )
    loss: Probability = Field(0.0, description="probability a message is lost (independent)")
    burst: Burst | None = Field(None, description="bursty loss (Gilbert-Elliott)")
    outliers: Outliers | None = Field(None, description="gross errors on a fraction of messages")
    saturation: Saturation | None = Field(None, description="actuator limits")
    failures: list[Failure] = Field([], description="agents that fail during the run")
    kinds: list[Annotated[str, Field(min_length=1)]] | None = Field(
        None,
        description="measurement kinds that delay, loss and outliers apply to (default: every "
        "kind the law reads)",
    )

    def check_against(self, *, dt: float, duration: float, n_agents: int, kinds) -> None:
        """FormationError naming the field for values that do not fit the run."""
        period = dt if self.period is None else self.period
        self._whole("period", period, dt, "the step dt")
        for name in ("delay", "delay_jitter"):
            self._whole(name, getattr(self, name), period, "the period")
        for k, failure in enumerate(self.failures):
            if failure.agent > n_agents:
                raise FormationError(
                    f"must be one of 1..{n_agents}, got {failure.agent}",
                    field=f"deployment.failures[{k}].agent",
                )
            if failure.time > duration:
                raise FormationError(
                    f"must be inside the run (<= {duration:g} s), got {failure.time:g}",
                    field=f"deployment.failures[{k}].time",
                )
        agents = [f.agent for f in self.failures]
        if len(set(agents)) != len(agents):
            raise FormationError("an agent fails at most once", field="deployment.failures")
        for k, kind in enumerate(self.kinds or []):
            if kind not in kinds:
                raise FormationError(
                    f"the law reads {sorted(kinds)}, not {kind!r}", field=f"deployment.kinds[{k}]"
                )

    @staticmethod
    def _whole(name: str, value: float, unit: float, what: str) -> None:
        count = round(value / unit)
        if abs(count * unit - value) > 1e-9 * max(unit, value) or (name == "period" and count < 1):
            raise FormationError(
                f"must be a whole multiple of {what} = {unit:g} s, got {value:g}",
                field=f"deployment.{name}",
            )
