"""A formationkit plugin package: the distance-gradient law, found through its entry point."""

from formationkit_gradient.law import DistanceGradientLaw, GradientParams

__all__ = ["DistanceGradientLaw", "GradientParams"]
