"""The ``[plant]`` table of ``model = "crazyflie"`` (:mod:`formationkit.dynamics.crazyflie`)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class CrazyflieParams(BaseModel):
    """``[plant]`` of ``model = "crazyflie"``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    drone: str = Field(
        "cf21B_500",
        min_length=1,
        description="crazyflow's drone whose identified parameters and controller gains fly: "
        "cf21B_500 (Crazyflie 2.1 Brushless), cf2x_L250, cf2x_P250, cf2x_T350",
    )
    physics_rate: int = Field(500, ge=1, description="Hz of the physics' Euler step")
    state_rate: int = Field(100, ge=1, description="Hz of the onboard position (state) loop")
    attitude_rate: int = Field(500, ge=1, description="Hz of the onboard attitude loop")
    altitude: float = Field(
        1.0,
        gt=0,
        allow_inf_nan=False,
        description="m: the height a planar (dim = 2) formation flies at, held by the setpoint",
    )
    mass: float | None = Field(
        None,
        gt=0,
        allow_inf_nan=False,
        description="kg: the vehicle's true mass (default crazyflow's identified one); the "
        "onboard controller keeps the mass it was tuned for",
    )
    thrust_scale: float = Field(
        1.0,
        gt=0,
        allow_inf_nan=False,
        description="true thrust over the identified thrust curve's (a worn propeller or a "
        "sagging battery: < 1); the onboard mixer keeps the identified curve",
    )
