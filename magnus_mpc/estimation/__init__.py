"""State and wind estimation."""

from magnus_mpc.estimation.base import Estimate

__all__ = ["Estimate"]
