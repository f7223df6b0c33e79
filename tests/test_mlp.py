"""The float64 MLP kernel (dzarm.controllers.mlp) against torch, and how the controllers use it.

torch's forward pass in float32 and the kernel's in float64 agree to about 1e-6 for PPO, SAC
and TD3 networks of random weights (torch's own modules run in float64: to 1e-12); each row's
action is independent of the batch it is computed in; the compiled kernel calls no libm
function and contains no fused multiply-add.
"""

from __future__ import annotations

import re
import subprocess
import sys
from typing import Any

import gymnasium as gym
import numba
import numpy as np
import pytest
import torch
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy

import dzarm.controllers.mlp as mlp
from dzarm.controllers.mlp import Dense, MlpActor, expm1_nonnegative, tanh
from dzarm.eval.harness import run_batch
from dzarm.train.actor import actor_from_tensors, deterministic_actor, mlp_policy_shapes
from dzarm.train.policy import (
    SHIPPED_ADZI_POLICY,
    SHIPPED_POLICY,
    algorithm_class,
    load_actor,
    load_policy,
    shipped_policy,
)
from dzarm.train.residual import OBS_CLIP, ResidualConfig, ResidualController

TORCH_TOLERANCE = 1e-6
"""|kernel - torch's float32 predict| per unit of the action range (high - low): torch's
float32 rounding, up to 7.3e-7 measured here on random networks."""
FLOAT64_TOLERANCE = 1e-12
"""|kernel - torch's modules run in float64|: the same function, only the order of the sums."""
OBS = spaces.Box(-OBS_CLIP, OBS_CLIP, (14,), dtype=np.float32)
ACTIONS = spaces.Box(
    np.array([-1.0, -2.0], dtype=np.float32), np.array([1.0, 0.5], dtype=np.float32)
)
"""Asymmetric bounds: the clip (PPO) and the unscale (SAC, TD3) both show in the actions."""


def _zero(_: float) -> float:
    return 0.0


def random_policy(algo: str, net_arch: list[int], seed: int, **kwargs: Any) -> Any:
    """An SB3 MlpPolicy of ``algo`` with random weights of order 1 (so every unit is used)."""
    cls = algorithm_class(algo).policy_aliases["MlpPolicy"]
    torch.manual_seed(seed)
    policy = cls(OBS, ACTIONS, _zero, net_arch=net_arch, **kwargs)
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in policy.parameters():
            p.copy_(torch.randn(p.shape, generator=generator) / max(1.0, p.shape[-1] ** 0.5))
    policy.set_training_mode(False)
    return policy


def float64_actions(policy: Any, algo: str, obs: np.ndarray) -> np.ndarray:
    """SB3's deterministic actor of ``policy`` run on its own torch modules in float64."""
    import copy

    net = copy.deepcopy(policy).double()
    x = torch.as_tensor(obs.astype(np.float32).astype(np.float64))
    low, high = ACTIONS.low.astype(np.float64), ACTIONS.high.astype(np.float64)
    with torch.no_grad():
        if algo == "ppo":  # the Gaussian's mean, clipped (BasePolicy.predict)
            mean = net.action_net(net.mlp_extractor.policy_net(x)).numpy()
            return np.clip(mean, low, high)
        if algo == "sac":  # the squashed Gaussian's mode
            squashed = torch.tanh(net.actor.mu(net.actor.latent_pi(x))).numpy()
        else:
            squashed = net.actor.mu(x).numpy()
    return low + 0.5 * (squashed + 1.0) * (high - low)  # BasePolicy.unscale_action


def observations(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-OBS_CLIP, OBS_CLIP, (n, 14))


# --- the activation --------------------------------------------------------------------------


def test_tanh_is_within_four_ulps_of_libm_over_its_range() -> None:
    x = np.concatenate([np.linspace(-25.0, 25.0, 20001), np.geomspace(1e-300, 1.0, 500)])
    x = np.concatenate([x, -x])
    ours = np.array([tanh(v) for v in x])
    ulps = np.abs(ours - np.tanh(x)) / np.spacing(np.abs(np.tanh(x)))
    assert ulps.max() <= 4
    assert tanh(30.0) == 1.0 and tanh(-30.0) == -1.0
    assert tanh(np.inf) == 1.0 and tanh(-np.inf) == -1.0 and np.isnan(tanh(np.nan))
    assert np.signbit(tanh(-0.0)) and tanh(0.0) == 0.0


def test_expm1_is_within_four_ulps_of_libm_on_the_range_tanh_uses() -> None:
    y = np.concatenate([np.linspace(0.0, 40.0, 4001)[1:], np.geomspace(1e-300, 1.0, 300)])
    ours = np.array([expm1_nonnegative(v) for v in y])
    assert (np.abs(ours - np.expm1(y)) / np.spacing(np.expm1(y))).max() <= 4


def _compiled_assembly() -> str:
    """The kernel's x86 assembly for this CPU (a fresh compilation: the cache has none)."""
    kernel = numba.njit(cache=False)(mlp.mlp_kernel.py_func)
    actor = deterministic_actor(random_policy("ppo", [8], 0))
    assert actor is not None
    x = np.zeros((1, 14))
    kernel(
        x,
        np.zeros(1, dtype=np.int64),
        actor.weights,
        actor.layout,
        actor.low,
        actor.high,
        actor.unscale,
        np.zeros((1, 2)),
    )
    return str(kernel.inspect_asm(kernel.signatures[0]))


def test_the_compiled_kernel_calls_no_libm_and_fuses_no_multiply_add() -> None:
    """What makes it CPU-independent: IEEE +, -, *, / only, each rounded on its own."""
    asm = _compiled_assembly()
    assert not re.search(r"\bv?f(n?m(add|sub))\d+[sp]d\b", asm), "a fused multiply-add"
    called = set(re.findall(r"movabsq\s+\$([A-Za-z_]\w*), %r\w+\n\s+callq\s+\*%r", asm))
    # the kernel's own helpers are compiled into the same dump, so the checks above cover them
    defined = set(re.findall(r"^(_ZN5dzarm\w+):", asm, re.M))
    allowed = re.compile(r"^(NRT_\w+|Py\w+|numba_\w+)$")
    assert called and all(allowed.match(name) or name in defined for name in called), called


# --- the kernel against torch ----------------------------------------------------------------


@pytest.mark.parametrize(
    ("algo", "net_arch", "kwargs"),
    [
        ("ppo", [64, 64], {}),
        ("ppo", [32], {"activation_fn": torch.nn.ReLU}),
        ("ppo", [], {}),
        ("sac", [64, 64], {}),
        ("sac", [16, 8], {"activation_fn": torch.nn.Tanh}),
        ("td3", [64, 64], {}),
        ("td3", [24], {"activation_fn": torch.nn.Tanh}),
    ],
)
def test_the_kernel_gives_torchs_deterministic_actions(
    algo: str, net_arch: list[int], kwargs: dict[str, Any]
) -> None:
    policy = random_policy(algo, net_arch, seed=len(net_arch) + 7, **kwargs)
    actor = deterministic_actor(policy)
    assert actor is not None
    assert actor.unscale == (algo != "ppo")
    obs = observations(512)
    expected, _ = policy.predict(obs, deterministic=True)
    ours = actor.act(obs)
    span = ACTIONS.high - ACTIONS.low
    np.testing.assert_allclose(ours, expected, rtol=0, atol=TORCH_TOLERANCE * span.min())
    np.testing.assert_allclose(
        ours, float64_actions(policy, algo, obs), rtol=0, atol=FLOAT64_TOLERANCE
    )
    assert (ours >= ACTIONS.low).all() and (ours <= ACTIONS.high).all()
    if algo == "ppo":  # the clip: some actions sit on the bounds, others inside
        on_bound = (ours == ACTIONS.low) | (ours == ACTIONS.high)
        assert on_bound.any() and not on_bound.all()
    # the same through the algorithm object that holds the policy
    extra = {} if algo == "ppo" else {"buffer_size": 10}
    model = algorithm_class(algo)(
        "MlpPolicy", _Env(), policy_kwargs={"net_arch": net_arch, **kwargs}, device="cpu", **extra
    )
    model.policy.load_state_dict(policy.state_dict())
    through_model = deterministic_actor(model)
    assert through_model is not None
    np.testing.assert_array_equal(through_model.act(obs), ours)


class _Env(gym.Env[np.ndarray, np.ndarray]):
    """The least an SB3 algorithm needs to be built (it is never stepped)."""

    observation_space, action_space = OBS, ACTIONS


@pytest.mark.parametrize("name", [SHIPPED_POLICY, SHIPPED_ADZI_POLICY])
def test_the_kernel_gives_the_shipped_policies_torch_actions(name: str) -> None:
    with shipped_policy(name) as path:
        policy, _ = load_policy(path)
    actor = deterministic_actor(policy)
    assert actor is not None
    obs = observations(2000, seed=1)
    expected, _ = policy.predict(obs, deterministic=True)
    np.testing.assert_allclose(actor.act(obs), expected, rtol=0, atol=TORCH_TOLERANCE)


def test_a_rows_action_does_not_depend_on_its_batch() -> None:
    actor = deterministic_actor(random_policy("sac", [64, 64], seed=3))
    assert actor is not None
    obs = observations(64, seed=2)
    alone = np.concatenate([actor.act(obs[i : i + 1]) for i in range(len(obs))])
    np.testing.assert_array_equal(actor.act(obs), alone)
    rows = np.array([5, 17, 18, 63], dtype=np.int64)
    some = actor.act(obs, rows)
    np.testing.assert_array_equal(some[rows], alone[rows])
    assert not np.delete(some, rows, axis=0).any()  # rows not asked for stay zero
    np.testing.assert_array_equal(actor.act(obs[::-1])[::-1], alone)  # another order


def test_the_input_is_rounded_to_float32_as_sb3s_predict_does() -> None:
    actor = deterministic_actor(random_policy("ppo", [16], seed=4))
    assert actor is not None
    obs = observations(32, seed=5)
    np.testing.assert_array_equal(actor.act(obs), actor.act(obs.astype(np.float32)))


def test_non_finite_weights_give_non_finite_actions_as_in_torch() -> None:
    actor = MlpActor(
        [Dense(np.array([[np.nan, 0.0]]), np.zeros(1), "tanh")], [-1.0], [1.0], unscale=True
    )
    assert np.isnan(actor.act([[1.0, 2.0]])).all()
    clipped = MlpActor([Dense(np.array([[np.inf, 0.0]]), np.zeros(1))], [-1.0], [1.0], False)
    np.testing.assert_array_equal(clipped.act([[1.0, 2.0], [-1.0, 0.0]]), [[1.0], [-1.0]])


@pytest.mark.parametrize(
    ("layers", "low", "high", "match"),
    [
        ([], [0.0], [1.0], "at least one layer"),
        ([Dense(np.zeros((2, 3)), np.zeros(2)), Dense(np.zeros((1, 3)), np.zeros(1))],
         [0.0], [1.0], "layer 1: weight"),
        ([Dense(np.zeros((1, 3)), np.zeros(1), "gelu")], [0.0], [1.0], "unknown activation"),
        ([Dense(np.zeros((2, 3)), np.zeros(2))], [0.0], [1.0], "must have 2 entries"),
        ([Dense(np.zeros((1, 3)), np.zeros(1))], [1.0], [0.0], "low <= high"),
        ([Dense(np.zeros((1, 3)), np.zeros(1))], [-np.inf], [0.0], "finite"),
    ],
)  # fmt: skip
def test_an_mlp_actor_refuses_layers_and_bounds_that_do_not_fit(
    layers: list[Dense], low: list[float], high: list[float], match: str
) -> None:
    with pytest.raises(ValueError, match=match):
        MlpActor(layers, low, high, unscale=False)


def test_an_mlp_actor_refuses_observations_and_rows_that_do_not_fit() -> None:
    actor = MlpActor([Dense(np.zeros((1, 3)), np.zeros(1))], [0.0], [1.0], unscale=False)
    with pytest.raises(ValueError, match=r"takes \(N, 3\) observations"):
        actor.act(np.zeros((2, 4)))
    with pytest.raises(ValueError, match="rows must index the 2 observations"):
        actor.act(np.zeros((2, 3)), np.array([2]))


# --- what is not an SB3 MlpPolicy keeps its predict ------------------------------------------


class _Subclass(ActorCriticPolicy):
    """A subclass may change the forward pass: it is asked through ``predict``."""


def test_only_plain_sb3_mlp_policies_become_kernel_actors() -> None:
    assert deterministic_actor(object()) is None
    assert deterministic_actor(ResidualController(object())) is None
    assert deterministic_actor(random_policy("ppo", [8], 0, use_sde=True)) is None
    assert deterministic_actor(random_policy("sac", [8], 0, use_sde=True)) is None
    assert deterministic_actor(random_policy("ppo", [8], 0, activation_fn=torch.nn.GELU)) is None
    subclass = _Subclass(OBS, ACTIONS, _zero, net_arch=[8])
    assert deterministic_actor(subclass) is None


class _Counting:
    """Wraps an SB3 policy; counts its ``predict`` calls."""

    def __init__(self, policy: Any) -> None:
        self.policy, self.calls = policy, 0

    def predict(self, obs: Any, deterministic: bool = True) -> tuple[Any, None]:
        self.calls += 1
        return self.policy.predict(obs, deterministic=deterministic)


def test_the_residual_controller_uses_the_kernel_and_predict_only_for_other_policies() -> None:
    """Same episode through the kernel and through predict: close, and the kernel is used."""
    with shipped_policy() as path:
        policy, _ = load_policy(path)
    config = ResidualConfig(base="hinf-proj", hold=20, alpha=(4.0, 1.0))
    counting = _Counting(policy)
    kernel, asked = run_batch(
        [
            ResidualController(policy, config, name="kernel"),
            ResidualController(counting, config, name="predict"),
        ],
        "paper",
        [0],
        seconds=0.2,
    )
    assert counting.calls == 400 // 20  # one call per hold: the wrapper is not SB3's
    np.testing.assert_allclose(kernel.torque, asked.torque, rtol=0, atol=1e-5)
    assert not np.array_equal(kernel.torque, asked.torque)  # float64 vs float32


def test_the_controller_copies_the_weights_at_reset() -> None:
    policy = random_policy("ppo", [8], 0)
    controller = ResidualController(policy)
    controller.reset(1)
    before = controller.act(np.zeros(10))
    with torch.no_grad():
        policy.action_net.bias.add_(0.5)
    controller.reset(1)
    assert not np.array_equal(controller.act(np.zeros(10)), before)


@pytest.mark.parametrize("algo", ["ppo", "sac", "td3"])
@pytest.mark.parametrize("net_arch", [[64, 64], [7], []])
def test_the_tensor_table_is_the_network_sb3_builds(algo: str, net_arch: list[int]) -> None:
    """What a policy file must hold, known without torch: the names and shapes SB3 makes."""
    policy = random_policy(algo, net_arch, seed=1)
    built = {k: tuple(v.shape) for k, v in policy.state_dict().items()}
    assert mlp_policy_shapes(algo, net_arch, 14, 2) == built
    tensors = {k: v.numpy() for k, v in policy.state_dict().items()}
    from_file = actor_from_tensors(algo, tensors, ACTIONS.low, ACTIONS.high)
    from_torch = deterministic_actor(policy)
    assert from_torch is not None
    obs = observations(16)
    np.testing.assert_array_equal(from_file.act(obs), from_torch.act(obs))


@pytest.mark.parametrize("name", [SHIPPED_POLICY, SHIPPED_ADZI_POLICY])
def test_a_policy_file_loads_as_the_kernel_actor_without_torch(name: str) -> None:
    """``dzarm eval`` imports neither torch nor SB3 for the shipped policies (a subprocess)."""
    code = (
        "import sys\n"
        "from dzarm.controllers import make_controller\n"
        f"controller = make_controller({name.removesuffix('.safetensors')!r})\n"
        "controller.reset(2)\n"
        "controller.act([[0.1] * 10, [0.0] * 10])\n"
        "assert type(controller.policy).__name__ == 'MlpActor'\n"
        "print(sorted(m for m in ('torch', 'stable_baselines3') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    with shipped_policy(name) as path:
        actor, recipe = load_actor(path)
        policy, same = load_policy(path)
    assert recipe == same
    obs = observations(64)
    np.testing.assert_array_equal(actor.act(obs), deterministic_actor(policy).act(obs))
