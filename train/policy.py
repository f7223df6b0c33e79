"""Loading a saved residual policy as a controller (the ``residual`` of the registry)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from train.residual import ResidualConfig, ResidualController


def algorithm_class(name: str) -> Any:
    """The Stable-Baselines3 class of algorithm ``name`` (ppo, sac or td3)."""
    import stable_baselines3 as sb3

    return {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3}[name]


def recipe_path(model_path: str | Path) -> Path:
    """The JSON recipe stored next to a policy: ``<name>.json`` beside ``<name>.zip``."""
    return Path(model_path).with_suffix(".json")


def load_residual_controller(model_path: str | Path, dt: float = 5e-4) -> ResidualController:
    """Load an SB3 residual policy and the residual settings it was trained with.

    Args:
        model_path: The policy ``.zip``; its recipe ``.json`` (with ``config``) must be beside it.
        dt: Control period [s].
    """
    path = Path(model_path)
    if not path.is_file():
        raise ValueError(
            f"no residual policy at {path}; train one with `dzarm train` (see train/policies/)"
        )
    recipe = json.loads(recipe_path(path).read_text())
    config = recipe["config"]
    model = algorithm_class(config["algo"]).load(path, device="cpu")
    residual = ResidualConfig(
        base=config["base"], hold=config["hold"], alpha=tuple(config["alpha"])
    )
    return ResidualController(model, residual, dt=dt, name="residual")
