"""Ready-made models: the paper's quadrotor and systems from the literature."""

from . import catalog, quadrotor
from .catalog import flexible_joint, pvtol, unicycle

__all__ = ["quadrotor", "catalog", "flexible_joint", "unicycle", "pvtol"]
