"""Saved residual policies: the shipped one (package data) and loading any as a controller."""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from importlib import resources
from pathlib import Path
from typing import Any

from dzarm.envs.params import DEFAULT_CONTROL_PERIOD
from dzarm.train.residual import ResidualConfig, ResidualController

SHIPPED_POLICY = "residual.zip"
"""The pretrained residual policy in :mod:`dzarm.train.policies`; its recipe is beside it."""


@contextmanager
def shipped_policy() -> Iterator[Path]:
    """The path of the shipped policy, wherever the package is installed (a real file)."""
    with resources.as_file(resources.files("dzarm.train.policies") / SHIPPED_POLICY) as path:
        yield path


def algorithm_class(name: str) -> Any:
    """The Stable-Baselines3 class of algorithm ``name`` (ppo, sac or td3)."""
    import stable_baselines3 as sb3

    return {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3}[name]


def recipe_path(model_path: str | Path) -> Path:
    """The JSON recipe stored next to a policy: ``<name>.json`` beside ``<name>.zip``."""
    return Path(model_path).with_suffix(".json")


def load_residual_controller(
    model_path: str | Path, dt: float = DEFAULT_CONTROL_PERIOD, name: str = "residual"
) -> ResidualController:
    """Load an SB3 residual policy and the residual settings it was trained with.

    Args:
        model_path: The policy ``.zip``; its recipe ``.json`` (with ``config``) must be beside it.
        dt: Control period [s].
        name: The controller's display name.
    """
    path = Path(model_path)
    if not path.is_file():
        raise ValueError(f"no residual policy at {path}; train one with `dzarm train`")
    recipe = recipe_path(path)
    if not recipe.is_file():
        raise ValueError(f"no recipe {recipe.name} beside {path}; it is written with the model")
    config = json.loads(recipe.read_text())["config"]
    model = algorithm_class(config["algo"]).load(path, device="cpu")
    residual = ResidualConfig(
        base=config["base"], hold=config["hold"], alpha=tuple(config["alpha"])
    )
    return ResidualController(model, residual, dt=dt, name=name)
