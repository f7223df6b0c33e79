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
``predict`` of its own) gives None, and the controller calls its ``predict``. The same layers
come from a policy file without torch (:func:`actor_from_tensors`, what ``dzarm eval`` loads).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dzarm.controllers.mlp import Dense, MlpActor
from dzarm.envs.arrays import FloatArray

_ACTIVATION_NAMES = {"Tanh": "tanh", "ReLU": "relu"}
"""The torch activation modules the kernel evaluates, by class name (torch.nn)."""
HIDDEN_ACTIVATION = {"ppo": "tanh", "sac": "relu", "td3": "relu"}
"""The hidden layers' activation of each algorithm's ``MlpPolicy`` (SB3's ``activation_fn``
defaults; a recipe cannot change it)."""
ALGOS = tuple(HIDDEN_ACTIVATION)


def _linear_shapes(prefix: str, dims: list[int]) -> dict[str, tuple[int, ...]]:
    """The tensors of ``create_mlp``'s Sequential ``prefix`` through sizes ``dims``."""
    shapes: dict[str, tuple[int, ...]] = {}
    for k in range(len(dims) - 1):
        shapes[f"{prefix}.{2 * k}.weight"] = (dims[k + 1], dims[k])
        shapes[f"{prefix}.{2 * k}.bias"] = (dims[k + 1],)
    return shapes


def mlp_policy_shapes(
    algo: str, net_arch: list[int], obs_dim: int, act_dim: int
) -> dict[str, tuple[int, ...]]:
    """Every tensor of SB3's ``MlpPolicy`` ``state_dict`` for ``algo``, by name, with its shape.

    What a policy file of the recipe must hold (``tests/test_mlp.py`` checks it against the
    networks SB3 builds), known without torch.
    """
    last = net_arch[-1] if net_arch else obs_dim
    if algo == "ppo":
        return {
            "log_std": (act_dim,),
            **_linear_shapes("mlp_extractor.policy_net", [obs_dim, *net_arch]),
            **_linear_shapes("mlp_extractor.value_net", [obs_dim, *net_arch]),
            "action_net.weight": (act_dim, last),
            "action_net.bias": (act_dim,),
            "value_net.weight": (1, last),
            "value_net.bias": (1,),
        }
    critics = {
        name: shape
        for critic in ("critic", "critic_target")
        for q in ("qf0", "qf1")
        for name, shape in _linear_shapes(
            f"{critic}.{q}", [obs_dim + act_dim, *net_arch, 1]
        ).items()
    }
    if algo == "sac":
        return {
            **_linear_shapes("actor.latent_pi", [obs_dim, *net_arch]),
            "actor.mu.weight": (act_dim, last),
            "actor.mu.bias": (act_dim,),
            "actor.log_std.weight": (act_dim, last),
            "actor.log_std.bias": (act_dim,),
            **critics,
        }
    if algo == "td3":
        mu = [obs_dim, *net_arch, act_dim]
        return {
            **_linear_shapes("actor.mu", mu),
            **_linear_shapes("actor_target.mu", mu),
            **critics,
        }
    raise ValueError(f"unknown algo {algo!r}; valid: {', '.join(ALGOS)}")


def actor_from_tensors(
    algo: str,
    tensors: Mapping[str, NDArray[np.floating]],
    low: ArrayLike,
    high: ArrayLike,
    hidden: str | None = None,
) -> MlpActor:
    """The deterministic actor of an SB3 ``MlpPolicy`` from its ``state_dict`` (numpy arrays).

    Args:
        algo: ppo, sac or td3 (module docstring).
        tensors: The policy's tensors by name (:func:`mlp_policy_shapes`'s names).
        low: The action space's lower bounds.
        high: Its upper bounds.
        hidden: The hidden layers' activation (default :data:`HIDDEN_ACTIVATION`'s).
    """
    hidden = hidden or HIDDEN_ACTIVATION[algo]

    def dense(prefix: str, activation: str) -> Dense:
        weight, bias = tensors[f"{prefix}.weight"], tensors[f"{prefix}.bias"]
        return Dense(np.asarray(weight, np.float64), np.asarray(bias, np.float64), activation)

    def chain(prefix: str) -> list[Dense]:
        count = sum(
            1 for name in tensors if re.fullmatch(rf"{re.escape(prefix)}\.\d+\.weight", name)
        )
        return [dense(f"{prefix}.{2 * k}", hidden) for k in range(count)]

    if algo == "ppo":  # the Gaussian's mean, clipped to the action space
        return MlpActor(
            [*chain("mlp_extractor.policy_net"), dense("action_net", "identity")],
            low,
            high,
            unscale=False,
        )
    if algo == "sac":  # the squashed Gaussian's mode tanh(mu), unscaled
        return MlpActor(
            [*chain("actor.latent_pi"), dense("actor.mu", "tanh")], low, high, unscale=True
        )
    layers = chain("actor.mu")  # TD3: create_mlp's Sequential ends in a tanh
    if not layers:
        raise ValueError("a TD3 actor needs its actor.mu layers")
    layers[-1] = Dense(layers[-1].weight, layers[-1].bias, "tanh")
    return MlpActor(layers, low, high, unscale=True)


def deterministic_actor(policy: Any) -> MlpActor | None:
    """``policy``'s deterministic actor as an :class:`MlpActor`, or None if it is not one.

    Args:
        policy: An :class:`MlpActor` (itself); an SB3 PPO, SAC or TD3 model or its ``policy``
            (``MlpPolicy``); or anything else with ``predict`` (None).

    Returns:
        A copy of the weights as they are now: build it again after they change.
    """
    if isinstance(policy, MlpActor):
        return policy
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
    algos: dict[Any, str] = {ActorCriticPolicy: "ppo", SACPolicy: "sac", TD3Policy: "td3"}
    algo = algos.get(type(policy))
    if algo is None or type(policy).predict is not BasePolicy.predict:
        return None
    if not _plain_spaces(policy, spaces):
        return None
    if algo == "ppo":
        plain = (
            type(policy.pi_features_extractor) is FlattenExtractor
            and type(policy.mlp_extractor) is MlpExtractor
            and type(policy.action_dist) is DiagGaussianDistribution
            and type(policy.action_net) is torch.nn.Linear
            and not policy.squash_output
        )
        hidden = _hidden_activation(policy.mlp_extractor.policy_net, torch) if plain else None
    elif algo == "sac":
        actor = policy.actor
        plain = (
            type(actor) is SacActor
            and not actor.use_sde
            and type(actor.features_extractor) is FlattenExtractor
            and type(actor.action_dist) is SquashedDiagGaussianDistribution
            and type(actor.mu) is torch.nn.Linear
        )
        hidden = _hidden_activation(actor.latent_pi, torch) if plain else None
    else:
        actor = policy.actor
        plain = type(actor) is Td3Actor and type(actor.features_extractor) is FlattenExtractor
        modules = list(actor.mu) if plain and type(actor.mu) is torch.nn.Sequential else []
        plain = (
            len(modules) >= 2
            and type(modules[-2]) is torch.nn.Linear
            and type(modules[-1]) is torch.nn.Tanh
        )
        hidden = _hidden_activation(torch.nn.Sequential(*modules[:-2]), torch) if plain else None
    if not plain or hidden is None:
        return None
    tensors = {k: v.detach().cpu().numpy() for k, v in policy.state_dict().items()}
    space = policy.action_space
    return actor_from_tensors(algo, tensors, space.low, space.high, hidden or None)


def _plain_spaces(policy: Any, spaces: Any) -> bool:
    """Flat Box observations (no image scaling) and a flat, bounded Box of actions."""
    obs, act = policy.observation_space, policy.action_space
    return (
        type(obs) is spaces.Box
        and len(obs.shape) == 1
        and type(act) is spaces.Box
        and len(act.shape) == 1
        and bool(np.isfinite(act.low).all())
        and bool(np.isfinite(act.high).all())
    )


def _hidden_activation(net: Any, torch: Any) -> str | None:
    """The one activation of a ``Sequential`` of (``Linear``, activation) pairs.

    ``""`` for an empty one (no hidden layer); None for any other module.
    """
    if type(net) is not torch.nn.Sequential or len(net) % 2:
        return None
    names = set()
    for linear, activation in zip(list(net)[::2], list(net)[1::2], strict=True):
        name = _ACTIVATION_NAMES.get(type(activation).__name__)
        if type(linear) is not torch.nn.Linear or name is None:
            return None
        if type(activation) is not getattr(torch.nn, type(activation).__name__):
            return None
        names.add(name)
    return names.pop() if len(names) == 1 else ("" if not names else None)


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
