"""The deterministic actor of an SB3 ``MlpPolicy`` as a :class:`~dzarm.controllers.mlp.MlpActor`.

The learned controllers evaluate a policy with :func:`deterministic_actor`'s copy of its
weights, through the float64 kernel of :mod:`dzarm.controllers.mlp`, so that their actions
are the same bits on every CPU; training keeps torch. It reads what SB3's
``predict(obs, deterministic=True)`` computes (stable-baselines3 2.x,
``common/policies.py``, ``sac/policies.py``, ``td3/policies.py``):

- **PPO** (``ActorCriticPolicy``): ``action_net(mlp_extractor.policy_net(obs))``, the mean of
  its diagonal Gaussian, clipped to the action space;
- **SAC** (``SACPolicy``): ``tanh(actor.mu(actor.latent_pi(obs)))``, the mode of its squashed
  Gaussian, unscaled to the action space (``unscale_action``);
- **TD3** (``TD3Policy``): ``actor.mu(obs)``, whose last module is a tanh, unscaled likewise.

Anything else (another class, a subclass, gSDE, another features extractor or activation, a
``predict`` of its own) gives None, and the controller calls its ``predict``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from dzarm.controllers.base import FloatArray
from dzarm.controllers.mlp import Dense, MlpActor

_ACTIVATION_NAMES = {"Tanh": "tanh", "ReLU": "relu"}
"""The torch activation modules the kernel evaluates, by class name (torch.nn)."""


def deterministic_actor(policy: Any) -> MlpActor | None:
    """``policy``'s deterministic actor as an :class:`MlpActor`, or None if it is not one.

    Args:
        policy: An SB3 PPO, SAC or TD3 model or its ``policy`` (``MlpPolicy``), or anything
            else with ``predict`` (None).

    Returns:
        A copy of the weights as they are now: build it again after they change.
    """
    if not type(policy).__module__.startswith("stable_baselines3."):
        return None  # not SB3's: neither torch nor SB3 is imported for it
    import torch
    from gymnasium import spaces
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.distributions import (
        DiagGaussianDistribution,
        SquashedDiagGaussianDistribution,
    )
    from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
    from stable_baselines3.common.torch_layers import FlattenExtractor, MlpExtractor
    from stable_baselines3.sac.policies import Actor as SacActor
    from stable_baselines3.sac.policies import SACPolicy
    from stable_baselines3.td3.policies import Actor as Td3Actor
    from stable_baselines3.td3.policies import TD3Policy

    if isinstance(policy, BaseAlgorithm):
        if type(policy).predict is not BaseAlgorithm.predict:
            return None
        policy = policy.policy
    if type(policy) not in (ActorCriticPolicy, SACPolicy, TD3Policy):
        return None
    if type(policy).predict is not BasePolicy.predict or not _plain_spaces(policy, spaces):
        return None
    layers: list[Dense] | None
    if type(policy) is ActorCriticPolicy:
        if (type(policy.pi_features_extractor) is not FlattenExtractor
                or type(policy.mlp_extractor) is not MlpExtractor
                or type(policy.action_dist) is not DiagGaussianDistribution
                or policy.squash_output):  # fmt: skip
            return None
        layers = _sequential(policy.mlp_extractor.policy_net, torch)
        last = _dense(policy.action_net, "identity", torch)
        if layers is None or last is None:
            return None
        return _actor([*layers, last], policy, unscale=False)
    actor = policy.actor
    if type(policy) is SACPolicy:
        if (type(actor) is not SacActor or actor.use_sde
                or type(actor.features_extractor) is not FlattenExtractor
                or type(actor.action_dist) is not SquashedDiagGaussianDistribution):  # fmt: skip
            return None
        layers = _sequential(actor.latent_pi, torch)
        last = _dense(actor.mu, "tanh", torch)  # the squashed Gaussian's mode: tanh(mu)
        if layers is None or last is None:
            return None
        return _actor([*layers, last], policy, unscale=True)
    if type(actor) is not Td3Actor or type(actor.features_extractor) is not FlattenExtractor:
        return None
    layers = _sequential(actor.mu, torch)  # its last module is create_mlp's tanh
    if not layers or layers[-1].activation != "tanh":
        return None
    return _actor(layers, policy, unscale=True)


def _plain_spaces(policy: Any, spaces: Any) -> bool:
    """Flat Box observations (no image scaling) and a flat, bounded Box of actions."""
    obs, act = policy.observation_space, policy.action_space
    return (type(obs) is spaces.Box and len(obs.shape) == 1 and type(act) is spaces.Box
            and len(act.shape) == 1 and bool(np.isfinite(act.low).all())
            and bool(np.isfinite(act.high).all()))  # fmt: skip


def _dense(module: Any, activation: str, torch: Any) -> Dense | None:
    """A ``torch.nn.Linear`` as a :class:`Dense` with ``activation`` (None if it is not one)."""
    if type(module) is not torch.nn.Linear:
        return None
    weight = module.weight.detach().cpu().to(torch.float64).numpy().copy()
    bias = (np.zeros(weight.shape[0]) if module.bias is None
            else module.bias.detach().cpu().to(torch.float64).numpy().copy())  # fmt: skip
    return Dense(weight, bias, activation)


def _sequential(net: Any, torch: Any) -> list[Dense] | None:
    """The layers of a ``Sequential`` of ``Linear`` modules, each followed by one activation.

    An empty ``Sequential`` (no hidden layers) has none. None for any other module.
    """
    if type(net) is not torch.nn.Sequential:
        return None
    modules = list(net)
    if len(modules) % 2:
        return None
    layers = []
    for linear, activation in zip(modules[::2], modules[1::2], strict=True):
        name = _ACTIVATION_NAMES.get(type(activation).__name__)
        if name is None or type(activation) is not getattr(torch.nn, type(activation).__name__):
            return None
        layer = _dense(linear, name, torch)
        if layer is None:
            return None
        layers.append(layer)
    return layers


def _actor(layers: list[Dense], policy: Any, unscale: bool) -> MlpActor:
    space = policy.action_space
    return MlpActor(layers, space.low, space.high, unscale=unscale)


def policy_actions(
    policy: Any, actor: MlpActor | None, features: NDArray[np.floating], rows: NDArray[np.int64]
) -> FloatArray:
    """Deterministic actions (N, 2) for rows ``rows`` of ``features`` (N, d); zeros elsewhere.

    With ``actor`` (:func:`deterministic_actor` of ``policy``), one kernel call for all the
    rows. Otherwise one ``policy.predict`` call per row: a float32 network's batched matmul
    rounds differently at other batch sizes, and a row's action must not depend on which rows
    share its call.
    """
    if actor is not None:
        return actor.act(features, rows)
    action = np.zeros((len(features), 2))
    for i in rows:
        out, _ = policy.predict(features[i : i + 1], deterministic=True)
        action[i] = np.asarray(out, dtype=np.float64).reshape(2)
    return action
