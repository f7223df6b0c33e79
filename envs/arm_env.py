"""``DeadZoneArmEnv``: the two-link arm with unknown actuator dead-zones as a Gymnasium env."""

from __future__ import annotations

from dataclasses import replace
from typing import Any, ClassVar

import numpy as np

from dzarm.envs import validation
from dzarm.envs.arrays import FloatArray
from dzarm.envs.batch import RewardParams
from dzarm.envs.episode_batch import ArmEpisodes, BatchEnv
from dzarm.envs.episodes import initial_state_option
from dzarm.envs.loop import NO_LOST_TRACKING, NO_SUMS, LoopArrays
from dzarm.envs.observation import action_space, observation_space
from dzarm.envs.params import TimeParams, TrackedReference
from dzarm.envs.scenarios import Scenario, get_scenario

__all__ = ["DeadZoneArmEnv", "initial_state_option", "resolve_scenario", "reward_option"]

TRAIL_LENGTH = 400
"""Tip positions kept for the rendered trail (the last 0.2 s at 0.5 ms)."""


class DeadZoneArmEnv(BatchEnv):
    """Joint-space tracking with a planar two-link arm whose actuators have dead-zones.

    ## Description

    The arm of Shen-Tamura-style adaptive H-infinity control papers: two revolute links moving
    in the horizontal plane (no gravity), driven through per-joint dead-zones (eq. 10) with
    unknown break points and slopes, optional external torque disturbances and sensor noise.
    The task is to track the reference theta_d(t) = (0.9 sin 4t, -1.8 sin 4t) rad (eq. 49),
    along which the tip moves on the line y = 0, or the reference the scenario draws for each
    episode (sums of sinusoids, point-to-point minimum-jerk moves with rests: ``test-reference``,
    ``test-point-to-point``, ``test-slow``, ``randomized-references``). Plant and references:
    docs/model.md §1-2.

    ## Action Space

    ``Box(-tau_max, tau_max, (2,), float64)``: the commanded joint torques.

    | Num | Action                     | Min      | Max     | Unit |
    |-----|----------------------------|----------|---------|------|
    | 0   | commanded torque, joint 1  | -tau_max | tau_max | N m  |
    | 1   | commanded torque, joint 2  | -tau_max | tau_max | N m  |

    An out-of-range action saturates at +-tau_max, as a real amplifier would; the dead-zone
    then acts on the saturated torque. A NaN or infinite action, or one of the wrong shape,
    raises ``ValueError``. tau_max is the scenario's ``torque_limit`` (1000 N m by default:
    it only bounds the space; the paper's controllers command about 5 N m on ``paper``).

    ## Observation Space

    ``Box(-inf, inf, (10,), float64)``: what a tracking controller needs, no true parameter.

    | Num | Observation                       | Typical range     | Unit    |
    |-----|-----------------------------------|-------------------|---------|
    | 0   | theta1, measured                  | [-2pi, 2pi]       | rad     |
    | 1   | theta2, measured (rel. to link 1) | [-2pi, 2pi]       | rad     |
    | 2   | dtheta1, measured                 | [-50, 50]         | rad/s   |
    | 3   | dtheta2, measured                 | [-50, 50]         | rad/s   |
    | 4   | theta_d1                          | [-0.9, 0.9]       | rad     |
    | 5   | theta_d2                          | [-1.8, 1.8]       | rad     |
    | 6   | dtheta_d1                         | [-3.6, 3.6]       | rad/s   |
    | 7   | dtheta_d2                         | [-7.2, 7.2]       | rad/s   |
    | 8   | ddtheta_d1                        | [-14.4, 14.4]     | rad/s^2 |
    | 9   | ddtheta_d2                        | [-28.8, 28.8]     | rad/s^2 |

    The reference ranges are eq. 49's; the other references stay within 1.8 rad, and within
    eq. 49's rates and accelerations per joint (docs/model.md §2). Sensor noise, when the
    scenario has it, is added to entries 0-3 only.

    ## Rewards

    Per control step, in [0, 1], with the default :class:`dzarm.envs.batch.RewardParams`
    (docs/model.md §7):

    ``r = mean_k 1 / (1 + e^2 / s_k^2) * (1 - 0.1 min(1, u^2))``

    with ``e^2 = (e1^2 + e2^2) / 2`` the mean squared error of the true joint angles
    (e = theta - theta_d, no sensor noise), the tolerances s_k = 0.1, 1, 10, 100 mrad (one per
    decade of error) and ``u^2 = (tau1^2 + tau2^2) / (2 (20 N m)^2)`` of the commanded torque.
    A step on the reference with no torque earns 1; an RMS error of 1 mrad earns 0.625,
    10 mrad 0.375, 0.3 rad 0.025; a NaN state earns 0. The reward is never negative, so no
    episode scores more by ending early: a crash forfeits up to 1 per step it skips. Compare
    controllers with the harness metrics (``eval``), not with the reward.

    ## Starting State

    Set by the scenario's :class:`dzarm.envs.scenarios.InitialState`: on the reference by default
    (theta = theta_d(0), dtheta = dtheta_d(0), of the episode's own reference when the
    scenario draws one); ``paper-rest`` starts with dtheta = 0.

    ## Episode End

    - Termination: the true state diverges, i.e. is non-finite or has |theta_i| > 2 pi rad or
      |dtheta_i| > 50 rad/s; ``info["diverged"]`` is then True.
    - Truncation: by the env itself, at the scenario's length in seconds whatever the control
      period: ``truncated`` is True from step ``round(episode_seconds / control_period)``
      (:attr:`max_episode_steps`) on, even if the arm also diverged on that step (the rule of
      Gymnasium's ``TimeLimit``). ``reset(options={"scenario": ...})`` switches to that
      scenario's length. The ids are registered without a step count, so ``gym.make`` adds no
      ``TimeLimit`` of its own; ``env.spec.max_episode_steps`` reports this length, and
      ``gym.make(..., max_episode_steps=N)`` adds Gymnasium's ``TimeLimit`` at N steps, which
      can shorten an episode (N above the scenario's length is cut at that length; use a
      ``Scenario`` with a longer ``episode_seconds`` instead).

    ## Info

    ``time`` [s], ``commanded_torque`` (after saturation) and ``applied_torque`` (after the
    dead-zone) [N m], ``tip`` and ``reference_tip`` [m], ``diverged`` (bool) and ``truth``:
    the episode's true plant (:class:`dzarm.envs.params.Truth`), a diagnostic for analysis that a
    controller must not read.

    ## Arguments

    - ``scenario``: a name from :data:`dzarm.envs.scenarios.SCENARIOS` or a ``Scenario``
      (default ``"paper"``).
    - ``control_period``: overrides the scenario's control period [s], a finite number > 0
      (``int``, ``float`` or numpy; a string such as ``"0.001"`` is refused). Default 0.5 ms;
      docs/model.md §4: the paper's controllers diverge at 1 ms under zero-order hold.
    - ``substeps``: RK4 steps per control period, an integer in [1, 10000] (default 1).
    - ``reward``: a :class:`dzarm.envs.batch.RewardParams` or None.
    - ``render_mode``: ``None`` or ``"rgb_array"``.

    Every invalid argument raises a one-line ``ValueError`` naming it and what it accepts.

    ``reset(seed=, options=)``: ``seed`` is None or an integer >= 0 (numpy integers too;
    floats and bools are refused); ``options={"scenario": name, "initial_state": x0}``, where
    a replacement scenario must keep the torque limit, and keeps the env's control period.
    All of it is checked before anything changes. Seed s on scenario X draws from
    ``SeedSequence(s, spawn_key=(crc32(X),))``, so the same integer seed gives independent
    episodes on different scenarios (and the held-out set never repeats training).

    ## Version History

    - v1: the reward above, in [0, 1] per step. The v0 reward,
      ``-dt (|e|^2 / (1 mrad)^2 + 0.01 |tau / 10 N m|^2)``, was negative: a 2-step crash
      out-scored 10 s of tracking, and RL agents learned to crash. Dynamics, observation,
      action, info and episode end are unchanged; ``dzarm/DeadZoneArm-v0`` is no longer
      registered (``gym.make`` raises Gymnasium's ``DeprecatedEnv`` naming v1). Later v1
      scenarios draw their reference per episode (:attr:`reference`); every scenario
      that existed before runs bit for bit as it did.
    - v0: initial release.

    ## References

    "An adaptive H-infinity control for robotic manipulator with compensation of input torque
    uncertainty" (the paper this project reproduces); its model in this repository's
    ``docs/model.md``.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 50}  # noqa: RUF012
    reset_options = ("scenario", "initial_state")
    trail_length = TRAIL_LENGTH
    batch: ArmEpisodes
    _loop: LoopArrays

    def __init__(
        self,
        scenario: str | Scenario = "paper",
        control_period: float | None = None,
        substeps: int | None = None,
        reward: RewardParams | None = None,
        render_mode: str | None = None,
    ) -> None:
        base = resolve_scenario(scenario, control_period, substeps)
        if render_mode is not None and (
            not isinstance(render_mode, str) or render_mode not in self.metadata["render_modes"]
        ):
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, "
                f"got {validation.brief(render_mode)}"
            )
        self.reward_params = reward_option(reward)
        self.control_period = base.time.control_period
        """The control period [s]; ``dt`` is its Gymnasium name."""
        self.dt = self.control_period
        self._adopt(
            ArmEpisodes(1, base, self.reward_params),
            observation_space(),
            action_space(base.torque_limit),
            render_mode,
        )
        self._bind()

    def step(self, action: Any) -> tuple[FloatArray, float, bool, bool, dict[str, Any]]:
        """Apply one commanded torque for one control period (see the class docstring)."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        tau = validation.float_array("action", action, (2,), "N m").reshape(1, 2)
        sim, book = self._sim, self._book
        if book.active[0]:  # one step of the closed loop's body: TimeLimit's rule in seconds
            self._loop.step(self._arm, tau)
            terminated, truncated = bool(book.terminated[0]), bool(book.truncated[0])
        else:  # an ended episode stepped on reports what stands, counting no more steps
            sim.step(tau)
            terminated, truncated = book.advance_one(0, bool(sim.diverged[0]))
        if self.render_mode is not None:
            self._trail.append((float(sim.tip[0, 0]), float(sim.tip[0, 1])))
        return self._obs.copy(), sim.reward.item(0), terminated, truncated, self._info()

    # --- helpers ---------------------------------------------------------------------------

    @property
    def reference(self) -> TrackedReference:
        """The current episode's reference (eq. 49 unless the scenario draws one)."""
        episode = self._sim.episode(0)
        if episode is None:
            raise RuntimeError("call reset() first")
        return episode.reference

    @property
    def time(self) -> float:
        """Simulated time since reset [s]."""
        return float(self._sim.t[0])

    def _switch(self, chosen: dict[str, Any]) -> Scenario | None:
        """The scenario ``options["scenario"]`` switches to (None: keep this one), checked."""
        if "scenario" not in chosen:
            return None
        new = get_scenario(chosen["scenario"])
        if new.name == self.scenario.name and isinstance(chosen["scenario"], str):
            return None
        new = replace(new, time=self.scenario.time)
        if new.torque_limit != self.scenario.torque_limit:
            raise ValueError(
                f"options['scenario']={new.name!r} has torque limit {new.torque_limit}, but this "
                f"env's action space uses {self.scenario.torque_limit}; make a new env instead"
            )
        return new

    def _use(self, scenario: Scenario) -> None:
        """Simulate ``scenario`` from now on: a one-arm batch of its episodes."""
        self.scenario = scenario
        self.batch = ArmEpisodes(1, scenario, self.reward_params)
        self._bind()

    def _restarted(self) -> None:
        if self._loop.blocks is not self._sim._blocks:  # the reset allocated the noise blocks
            self._loop = self._loop_arrays()

    def _observation(self) -> FloatArray:
        return self._obs.copy()

    def _reset_info(self) -> dict[str, Any]:
        return self._info()

    _ROWS: ClassVar[tuple[str, ...]] = (
        "_obs",
        "_commanded",
        "_applied",
        "_tip",
        "_ref_tip",
        "_loop",
    )

    def _bind(self) -> None:
        """Views of the arm's rows (the batch writes its arrays in place): no indexing per step."""
        sim = self._sim
        self._obs, self._commanded, self._applied = sim.obs[0], sim.commanded[0], sim.applied[0]
        self._tip, self._ref_tip = sim.tip[0], sim.ref_tip[0]
        self._loop = self._loop_arrays()
        self._arm = np.zeros(1, dtype=np.int64)

    def _loop_arrays(self) -> LoopArrays:
        """The closed loop's arrays of this arm (its episode's: renewed at each reset)."""
        return LoopArrays(
            self._sim, self._book, NO_LOST_TRACKING, self._sim.diverged.copy(), NO_SUMS
        )

    # A copy (copy.deepcopy, pickle) would copy the views on their own: rebind them instead.
    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k not in self._ROWS}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._bind()

    def _info(self) -> dict[str, Any]:
        sim = self._sim
        return {
            "time": sim.t.item(0),
            "commanded_torque": self._commanded.copy(),
            "applied_torque": self._applied.copy(),
            "tip": self._tip.copy(),
            "reference_tip": self._ref_tip.copy(),
            "diverged": sim.diverged.item(0),
            "truth": self.truth,
        }


def resolve_scenario(
    scenario: str | Scenario, control_period: float | None = None, substeps: int | None = None
) -> Scenario:
    """The scenario by name or object, with the env's timing overrides applied.

    Raises:
        ValueError: For an unknown scenario, a ``control_period`` that is not a finite number
            > 0 (strings are refused), ``substeps`` not an integer in [1, 10000], or timing
            that leaves the episode without a control step.
    """
    base = get_scenario(scenario)
    if control_period is None and substeps is None:
        return base
    time = base.time
    return replace(
        base,
        time=TimeParams(
            control_period=time.control_period if control_period is None else control_period,
            substeps=time.substeps if substeps is None else substeps,
        ),
    )


def reward_option(reward: Any) -> RewardParams:
    """Validate the ``reward`` argument: a :class:`RewardParams` or None (the defaults)."""
    if reward is None:
        return RewardParams()
    if not isinstance(reward, RewardParams):
        raise ValueError(
            f"reward must be a dzarm.envs.RewardParams or None, got {validation.brief(reward)}"
        )
    return reward
