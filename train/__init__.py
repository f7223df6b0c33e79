"""Residual reinforcement learning on top of the analytic controllers (the top layer).

Importing this package registers what it adds to the layers below: the controllers
``residual`` (``residual`` is the shipped policy, ``residual:PATH.safetensors`` any saved one,
its recipe ``PATH.json`` beside it), ``residual-adzi`` (the shipped residual on ``hinf+adzi``)
and ``track`` (``track:PATH.safetensors``, a policy of the Track task,
:class:`dzarm.train.track.TrackController`), and the env id ``dzarm/ResidualDeadZoneArm-v1`` (with a
``vector_entry_point``: :class:`dzarm.train.residual_env.ResidualVectorEnv`). The
``dzarm.controllers`` entry points of this project name this package and its ``track`` module,
so ``make_controller("residual")`` imports it when needed. The loaders are imported on first
use (:mod:`dzarm.train.policy`), so registering needs neither torch nor SB3.
"""

from __future__ import annotations

from pathlib import Path

from dzarm.controllers import CONTROLLERS, Controller, ControllerEntry, register_controller
from dzarm.envs.registration import NAMESPACE, VERSION, register_once, register_removed

RESIDUAL_ENV_ID = f"{NAMESPACE}/ResidualDeadZoneArm-v{VERSION}"
"""Residual RL on top of a controller; episodes last at most the scenario's length. v1: the
reward is the mean over the hold of the per-step reward, in [0, 1], and an episode ends on
lost tracking; no v0 id is registered, so ``gym.make("dzarm/ResidualDeadZoneArm-v0")``
raises Gymnasium's ``DeprecatedEnv`` naming v1."""


def _check_saved(name: str, command: str, path: str) -> None:
    """Refuse ``NAME:PATH`` before loading: the recipe named instead, no file, no recipe."""
    from dzarm.train.policy import recipe_path

    if Path(path).suffix == ".json":
        weights = Path(path).with_suffix(".safetensors")
        raise ValueError(f"{name}:PATH names the weights, not the recipe: try {str(weights)!r}")
    if not Path(path).is_file():
        raise ValueError(f"no {name} policy at {path!r}; train one with `{command}`")
    if not recipe_path(path).is_file():
        raise ValueError(f"no recipe {recipe_path(path).name!r} beside {path!r}")


def _check_policy(path: str) -> None:
    _check_saved("residual", "dzarm train", path)


def _check_track(path: str) -> None:
    _check_saved("track", "dzarm train --task track", path)


def _residual(dt: float, path: str | None) -> Controller:
    from dzarm.train.policy import load_residual_controller, shipped_policy

    if path is not None:
        return load_residual_controller(path, control_period=dt, name=f"residual:{path}")
    with shipped_policy() as shipped:
        return load_residual_controller(shipped, control_period=dt)


def _residual_adzi(dt: float, _: str | None) -> Controller:
    from dzarm.train.policy import SHIPPED_ADZI_POLICY, load_residual_controller, shipped_policy

    with shipped_policy(SHIPPED_ADZI_POLICY) as shipped:
        return load_residual_controller(shipped, control_period=dt, name="residual-adzi")


def _track(dt: float, path: str | None) -> Controller:
    from dzarm.train.policy import load_track_controller

    if path is None:
        raise ValueError(
            "track needs a saved policy: track:PATH.safetensors (from `dzarm train --task track`)"
        )
    return load_track_controller(path, control_period=dt, name=f"track:{path}")


if "residual" not in CONTROLLERS:
    register_controller(
        "residual",
        ControllerEntry(
            _residual,
            "A residual PPO policy on top of hinf-proj: the shipped one, or "
            "residual:PATH.safetensors (a saved policy, its recipe PATH.json beside it)",
            learned=True,
            argument="PATH.safetensors",
            check=_check_policy,
        ),
    )
if "residual-adzi" not in CONTROLLERS:
    register_controller(
        "residual-adzi",
        ControllerEntry(
            _residual_adzi,
            "The shipped residual PPO policy on top of hinf+adzi (2.5 ms hold, alpha (1, 0.25) "
            "N m; train/policies/residual-adzi.json)",
            learned=True,
        ),
    )
if "track" not in CONTROLLERS:
    register_controller(
        "track",
        ControllerEntry(
            _track,
            "A pure-RL policy of the Track task (dzarm/DeadZoneArmTrack-v0): "
            "track:PATH.safetensors, from `dzarm train --task track` (recipe PATH.json "
            "beside it)",
            learned=True,
            argument="PATH.safetensors",
            check=_check_track,
        ),
    )
register_once(
    RESIDUAL_ENV_ID,
    entry_point="dzarm.train.residual_env:make_residual_env",
    vector_entry_point="dzarm.train.residual_env:make_residual_vector_env",
)
register_removed("ResidualDeadZoneArm-v0", RESIDUAL_ENV_ID)
