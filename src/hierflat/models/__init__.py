"""Ready-made models: the paper's quadrotor and systems from the literature, and the model registry."""

from . import catalog, quadrotor
from .catalog import (
    SHIPPED_MODELS,
    bicycle,
    car_trailer,
    car_trailers,
    flexible_joint,
    get_model,
    hovercraft,
    maglev,
    planar_arm,
    pvtol,
    register_model,
    registered_models,
    unicycle,
)

__all__ = [
    "quadrotor",
    "catalog",
    "flexible_joint",
    "unicycle",
    "pvtol",
    "car_trailer",
    "car_trailers",
    "bicycle",
    "maglev",
    "planar_arm",
    "hovercraft",
    "SHIPPED_MODELS",
    "register_model",
    "registered_models",
    "get_model",
]
