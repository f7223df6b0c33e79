"""Residual RL on top of an analytic controller (docs/model.md §5): the composition.

The torque is ``tau = clip(tau_base + alpha * a, -tau_max, tau_max)`` with ``a`` in [-1, 1]^2:
the base controller runs at every control step, the agent's residual ``a`` is held for
``hold`` control steps (10 ms by default). A zero residual is exactly the base controller.

:class:`ResidualComposer` is that composition, batched over arms, and owns the hold: it counts
the control steps since each arm's last action and says when a new one is due. Its two users:

- :class:`dzarm.train.residual_env.ResidualBatch`, the agent's side (the single and the vector
  residual env are its N = 1 and N cases);
- :class:`ResidualController`, a trained policy plus its base as a
  :class:`dzarm.controllers.Controller`, for the evaluation harness.

Agent observation (14, float64, clipped to [-10, 10]): ``e / s``, ``de / 10 s`` with the error
scale s = ``ResidualConfig.error_scale`` (1 mrad by default),
``theta_d / |A|``, ``dtheta_d / (|A| w)``, ``ddtheta_d / (|A| w^2)`` with the amplitude A and
frequency w of the episode's own reference (eq. 49), the nominal feed-forward torque
``M0 ddtheta_d + C0 dtheta_d`` divided by (5, 1) N m (its sign says which side of the
dead-zone the arm needs), and the base controller's ``beta_a`` (zeros if it has none).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dzarm.controllers import (
    BETA0,
    CONTROLLERS,
    DEFAULT_BOUNDS,
    Controller,
    make_controller,
    parse_spec,
)
from dzarm.controllers.base import control_period_argument
from dzarm.controllers.mlp import MlpActor
from dzarm.envs import Reference, validation
from dzarm.envs.arrays import FloatArray
from dzarm.envs.dynamics import regressor
from dzarm.envs.episode_batch import DEFAULT_HOLD
from dzarm.envs.observation import split
from dzarm.envs.params import DEFAULT_CONTROL_PERIOD, DEFAULT_TORQUE_LIMIT
from dzarm.train.actor import deterministic_actor, policy_actions

AGENT_OBS_DIM = 14
OBS_CLIP = 10.0
ERROR_SCALE = 1e-3  # rad
RATE_ERROR_SCALE = 1e-2  # rad/s
RATE_PER_ERROR = RATE_ERROR_SCALE / ERROR_SCALE
"""The rate-error feature's scale per unit of the error's [1/s]: 10."""
FEEDFORWARD_SCALE = (5.0, 1.0)  # N m
MAX_ALPHA = 2000.0  # N m
"""Largest residual scale: twice the largest torque limit of any scenario (1000 N m), the
widest swing the saturation lets through."""


def reference_rows(reference: Reference, num_arms: int = 1) -> FloatArray:
    """A reference as the per-arm rows ``[A1, A2, w]`` the features scale by, (num_arms, 3)."""
    return np.tile([*reference.amplitude, reference.frequency], (num_arms, 1)).astype(np.float64)


DEFAULT_REFERENCE_ROW = reference_rows(Reference())[0]
"""Eq. 49's ``[0.9, -1.8, 4.0]``: the scales used until a reference is set."""


@dataclass(frozen=True)
class ResidualConfig:
    """How the residual is composed with the base controller.

    Attributes:
        base: Registered name of the base controller; not a privileged one (``oracle``).
        hold: Control steps the agent's action is held (20 = 10 ms at 0.5 ms), an integer
            >= 1 (floats and bools are refused, as for seeds); the envs also require at most
            one episode's control steps.
        alpha: Residual scale per joint [N m], two numbers in (0, :data:`MAX_ALPHA`]; default
            the A4 upper break points (4, 1).
        error_scale: The joint error that reads 1 in the agent's observation [rad] (the rate
            error's is 10x it, per second); errors beyond 10x it saturate. 1 mrad suits a
            base that tracks to a fraction of a milliradian; a finer base needs a finer scale.
    """

    base: str = "hinf-proj"
    hold: int = DEFAULT_HOLD
    alpha: tuple[float, float] = field(default=DEFAULT_BOUNDS.b_r_max)
    error_scale: float = ERROR_SCALE

    def __post_init__(self) -> None:
        object.__setattr__(self, "base", residual_base(self.base))
        object.__setattr__(self, "hold", validation.integer("ResidualConfig.hold", self.hold))
        alpha = validation.real_tuple(
            "ResidualConfig.alpha", self.alpha, 2, positive=True, high=MAX_ALPHA, unit="N m"
        )
        object.__setattr__(self, "alpha", alpha)
        scale = validation.real_number(
            "ResidualConfig.error_scale", self.error_scale, positive=True, unit="rad"
        )
        object.__setattr__(self, "error_scale", scale)


def residual_base(spec: Any) -> str:
    """``spec`` if it names a controller a residual can be trained and run on.

    A privileged controller (``oracle``) is refused: it needs each episode's true plant, which
    only the evaluation harness hands out, so it could not run inside the residual env.

    Raises:
        ValueError: For a non-string, an unknown or a privileged controller (one line).
    """
    validation.text("ResidualConfig.base", spec)
    try:
        name, _ = parse_spec(spec)
    except ValueError as exc:
        raise ValueError(f"ResidualConfig.base: {exc}") from None
    if CONTROLLERS[name].privileged:
        usable = [n for n, entry in CONTROLLERS.items() if not entry.privileged]
        raise ValueError(
            f"ResidualConfig.base {spec!r} is PRIVILEGED (it reads the true plant, which only "
            f"the evaluation harness provides); use one of {', '.join(usable)}"
        )
    return spec


def agent_observation(
    obs: FloatArray,
    beta_a: FloatArray,
    reference: FloatArray | None = None,
    error_scale: float = ERROR_SCALE,
) -> FloatArray:
    """The agent's normalised observation (N, 14) from env observations (N, 10).

    Args:
        obs: Env observations, (N, 10).
        beta_a: The base controller's input-gain estimates, (N, 2).
        reference: Per-arm ``[A1, A2, w]`` of the tracked reference, (N, 3); eq. 49's if None.
        error_scale: The error that reads 1 [rad] (``ResidualConfig.error_scale``).
    """
    o = split(obs)
    rows = np.broadcast_to(
        DEFAULT_REFERENCE_ROW if reference is None else reference, (obs.shape[0], 3)
    )
    amp = np.abs(rows[:, :2])
    amp = np.where(amp > 0.0, amp, 1.0)  # a joint that holds still: no scaling
    w = rows[:, 2:3]
    feedforward = regressor(o.theta_d, o.dtheta_d, o.dtheta_d, o.ddtheta_d) @ BETA0  # M0, C0
    out = np.concatenate(
        [
            o.error / error_scale,
            o.rate_error / (RATE_PER_ERROR * error_scale),
            o.theta_d / amp,
            o.dtheta_d / (amp * w),
            o.ddtheta_d / (amp * w * w),
            feedforward / np.asarray(FEEDFORWARD_SCALE),
            beta_a,
        ],
        axis=1,
    )
    return np.clip(out, -OBS_CLIP, OBS_CLIP)


class ResidualComposer:
    """Base controller plus a held residual for N arms: the one implementation of docs/model.md §5.

    Args:
        config: Residual settings.
        num_arms: Batch size.
        dt: Control period [s].
        torque_limit: Saturation per joint [N m].
    """

    def __init__(
        self, config: ResidualConfig, num_arms: int, dt: float, torque_limit: tuple[float, float]
    ) -> None:
        self.config = config
        self.base: Controller = make_controller(config.base, dt)
        self.base.reset(num_arms)
        self.alpha = np.asarray(config.alpha)
        self.limit = np.asarray(torque_limit)
        self.residual = np.zeros((num_arms, 2))
        self.reference = reference_rows(Reference(), num_arms)
        self._since_action = np.zeros(num_arms, dtype=np.int64)

    @property
    def num_arms(self) -> int:
        """Batch size."""
        return len(self.residual)

    def reset(self, mask: NDArray[np.bool_] | None = None) -> None:
        """Reset the base controller (all arms, or those in ``mask``), their residual and hold."""
        if mask is None:
            self.base.reset(self.num_arms)
            mask = np.ones(self.num_arms, dtype=bool)
        else:
            self.base.reset_arms(mask)
        self.residual[mask] = 0.0
        self._since_action[mask] = 0

    def set_reference(self, rows: FloatArray, mask: NDArray[np.bool_] | None = None) -> None:
        """Scale the features by the references ``rows`` ``[A1, A2, w]`` (N, 3), or ``mask``'s."""
        rows = np.asarray(rows, dtype=np.float64).reshape(self.reference.shape)
        if mask is None:
            self.reference[:] = rows
        else:
            self.reference[mask] = rows[mask]

    @property
    def due(self) -> NDArray[np.bool_]:
        """Arms whose held action has run its ``hold`` steps (or never started): they need one."""
        return np.asarray(self._since_action % self.config.hold == 0)

    def set_action(self, action: Any, mask: NDArray[np.bool_] | None = None) -> None:
        """Hold the agent's action ``a`` (N, 2), clipped to [-1, 1], for all arms or ``mask``'s."""
        a = np.asarray(action, dtype=np.float64).reshape(self.residual.shape)
        if not np.isfinite(a).all():
            raise ValueError("residual action must be finite")
        a = np.clip(a, -1.0, 1.0)
        if mask is None:
            self.residual[:] = a
        else:
            self.residual[mask] = a[mask]

    def torque(self, obs: FloatArray) -> FloatArray:
        """One control step: base torque plus the held residual, saturated (N, 2) [N m]."""
        base = self.base.act(obs)
        self._since_action += 1
        return np.clip(base + self.alpha * self.residual, -self.limit, self.limit)

    def observe(self, obs: FloatArray) -> FloatArray:
        """The agent's observation (N, 14) of env observations (N, 10)."""
        beta_a = self.base.estimates().get("beta_a", np.zeros((obs.shape[0], 2)))
        return agent_observation(obs, beta_a, self.reference, self.config.error_scale)


class ResidualController(Controller):
    """A trained residual policy and its base controller, as one batched controller.

    When the composer says an arm's action is due (every ``hold`` control steps), it asks the
    policy for a new residual from the agent observation; in between the composer holds it.
    This is the composition the agent was trained on, so the harness evaluates the policy as
    it was trained. An SB3 ``MlpPolicy`` (PPO, SAC, TD3) is evaluated by the float64 kernel of
    :mod:`dzarm.controllers.mlp`, all due arms in one call, from a copy of its weights taken
    at ``reset`` (:func:`dzarm.train.actor.deterministic_actor`): the same bits on every CPU.
    Anything else with SB3's ``predict`` is asked through it.

    Args:
        policy: An SB3 model (or any object with ``predict``) trained on the residual env.
        config: The residual settings it was trained with.
        control_period: Control period [s] (``dt``: its deprecated name).
        torque_limit: Saturation per joint [N m].
        name: Registry name.
    """

    def __init__(
        self,
        policy: Any,
        config: ResidualConfig | None = None,
        control_period: float = DEFAULT_CONTROL_PERIOD,
        torque_limit: tuple[float, float] = DEFAULT_TORQUE_LIMIT,
        name: str = "residual",
        *,
        dt: float | None = None,
    ) -> None:
        super().__init__(control_period_argument(control_period, dt, "ResidualController"))
        self.policy = policy
        self.config = config or ResidualConfig()
        self.torque_limit = torque_limit
        self.name = name
        self.composer: ResidualComposer | None = None
        self._reference: FloatArray | None = None
        self._active = np.ones(0, dtype=bool)
        self._actor: MlpActor | None = None

    @property
    def beta0(self) -> FloatArray:
        """The nominal model of the base controller."""
        return np.asarray(getattr(make_controller(self.config.base, self.control_period), "beta0"))  # noqa: B009

    def reset(self, num_arms: int = 1) -> None:
        """Reset the base controller and the holds of ``num_arms`` arms; copy the weights."""
        self.num_arms = num_arms
        self._actor = deterministic_actor(self.policy)
        self._active = np.ones(num_arms, dtype=bool)
        self.composer = ResidualComposer(
            self.config, num_arms, self.control_period, self.torque_limit
        )
        if self._reference is not None:
            self.composer.set_reference(self._reference)

    def set_references(self, rows: FloatArray) -> None:
        """Scale the agent's features by each arm's reference ``[A1, A2, w]``, (N, 3)."""
        self._reference = np.array(rows, dtype=np.float64)
        if self.composer is not None:
            self.composer.set_reference(self._reference)

    def set_active(self, active: Any) -> None:
        """Ask the policy only for the arms in ``active``, (N,) bool (the others finished)."""
        self._active = np.array(active, dtype=bool).reshape(self.num_arms)

    def reset_arms(self, mask: Any) -> None:
        """Reset the arms in ``mask`` (they are active again)."""
        assert self.composer is not None
        mask = np.asarray(mask, dtype=bool)
        self.composer.reset(mask)
        self._active[mask] = True

    def compute_torque(self, obs: FloatArray) -> FloatArray:
        """The base controller's torque plus the held residual (asks the policy when due)."""
        composer = self.composer
        assert composer is not None
        due = composer.due
        if due.any():
            features = composer.observe(obs)
            ask = np.flatnonzero(due & self._active)
            composer.set_action(policy_actions(self.policy, self._actor, features, ask), due)
        return composer.torque(obs)

    def estimates(self) -> dict[str, FloatArray]:
        """The base controller's estimates.

        The held residual is not among them: it changes inside ``act``, so it is not what
        computed this step's torque when the harness reads it.
        """
        if self.composer is None:
            return {}
        return self.composer.base.estimates()

    def describe(self) -> dict[str, Any]:
        """Base controller, hold and alpha."""
        return {**super().describe(), "residual": asdict(self.config)}
