"""The episode batch: N episodes held, observed, rewarded, ended and restarted, each concern once.

One agent step of an :class:`EpisodeBatch` holds an actor's torque for ``hold`` control steps
through :func:`dzarm.envs.loop.closed_loop`. Around it, each concern is written here once:

- **hold**: ``hold`` control steps per agent step (1 for the plain arm env); an arm that ends
  within the hold is frozen for the rest of it;
- **observation**: :meth:`EpisodeBatch.features` of the arms' observations (the front end's
  features); an arm that ended keeps the features of the step it ended on;
- **reward**: the mean over the hold of the env's per-control-step reward (docs/model.md §7),
  the hold's missing steps counting 0, so a short last hold earns less;
- **termination**: divergence, or lost tracking (a true joint error above ``lost_tracking``
  [rad]; 0: never); **truncation** at ``max_episode_steps`` agent steps, by the
  :class:`dzarm.envs.episodes.EpisodeBook`'s rule;
- **info**: the entries of :data:`INFO` by name, each front end listing its own;
- **autoreset** (SAME_STEP) and the Gymnasium adapters: :class:`BatchVectorEnv` and
  :class:`BatchEnv`, which the vector and single envs of every task derive from.

``torque_rms`` means one thing everywhere: per joint, the RMS over the hold's control steps of
the commanded torque (after saturation), (N, 2) [N m]; zeros after a reset.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import EnvSpec
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from dzarm.envs import validation
from dzarm.envs.arrays import FloatArray
from dzarm.envs.batch import LOST_TRACKING, MAX_ARMS, ArmBatch, RewardParams, expand_seeds
from dzarm.envs.episodes import (
    EpisodeBook,
    check_hold,
    initial_state_option,
    record_final,
    reset_mask,
    spec_with_length,
)
from dzarm.envs.loop import NO_LOST_TRACKING, NO_SUMS, Actor, closed_loop
from dzarm.envs.params import Truth
from dzarm.envs.rendering import render_first_arm
from dzarm.envs.scenarios import Scenario

DEFAULT_HOLD = 20
"""Control steps an agent's action is held: 10 ms at the default 0.5 ms control period."""
HoldResult = tuple[FloatArray, NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]
"""``(reward, terminated, truncated, info)`` of one agent step, arrays over arms."""
InitialState = tuple[float, float, float, float]


def _output(name: str) -> Callable[[EpisodeBatch, bool], Any]:
    """The getter of the batch's step output ``name``.

    A copy, or the array itself when the batch hands out its own outputs
    (:attr:`EpisodeBatch.shares_outputs`).
    """

    def get(b: EpisodeBatch, start: bool) -> Any:
        value = getattr(b.sim, name)
        return value if b.shares_outputs else value.copy()

    return get


def _torque_rms(b: EpisodeBatch, start: bool) -> FloatArray:
    if start or b.sums is None:
        return np.zeros((b.num_arms, 2))
    _, squares, count = b.sums
    return np.sqrt(squares / np.maximum(count, 1.0)[:, None])


INFO: dict[str, Callable[[EpisodeBatch, bool], Any]] = {
    "time": lambda b, start: b.sim.t.copy(),
    "tracking_error": lambda b, start: b.sim.tracking_error(),
    "commanded_torque": _output("commanded"),
    "applied_torque": _output("applied"),
    "tip": _output("tip"),
    "reference_tip": _output("ref_tip"),
    "diverged": _output("diverged"),
    "torque_rms": _torque_rms,
    "lost_tracking": lambda b, start: np.zeros(b.num_arms, bool) if start else b.lost.copy(),
}
"""Every per-arm info entry by name, arrays over arms: the last control step's values;
``torque_rms`` (module docstring) and ``lost_tracking`` (the episode ended on it) of the last
hold, zeros and False after a reset (``start``)."""


class HeldTorque:
    """The actor of a fixed torque (N, 2) [N m], held over the agent step."""

    def __init__(self, torque: FloatArray) -> None:
        self.torque = torque

    def act(self, obs: FloatArray) -> FloatArray:
        """The held torque, whatever the observation."""
        return self.torque


class EpisodeBatch:
    """N episodes of one scenario over one :class:`ArmBatch` (module docstring).

    Args:
        num_arms: Batch size, in [1, MAX_ARMS].
        scenario: Scenario (timing overrides applied).
        hold: Control steps per agent step, in [1, the episode's control steps].
        reward: Per-control-step reward parameters.
        max_episode_steps: Agent steps per episode; by default the scenario's length in
            control steps over the hold, rounded up.
        lost_tracking: The true joint error that ends an episode [rad]; 0: none.
        tips: Compute the tips on every step (the info's ``tip`` entries need them).
    """

    info_keys: tuple[str, ...] = ("time", "commanded_torque", "applied_torque", "diverged")
    """The front end's info entries (keys of :data:`INFO`), in order."""
    shares_outputs = False
    sim: ArmBatch
    lost: NDArray[np.bool_]
    """Hand out the batch's own output arrays (observations, info) instead of copies: before
    each step and reset the batch moves to new memory (:meth:`ArmBatch.detach_outputs`), so
    what a caller holds is never rewritten. Saves a copy of every output on every step."""

    def __init__(
        self,
        num_arms: int,
        scenario: Scenario,
        hold: int = DEFAULT_HOLD,
        reward: RewardParams | None = None,
        max_episode_steps: int | None = None,
        lost_tracking: float = LOST_TRACKING,
        tips: bool = True,
    ) -> None:
        self.hold = check_hold(validation.integer("hold", hold), scenario)
        if lost_tracking:
            lost_tracking = validation.real_number("lost_tracking", lost_tracking, positive=True)
        self.lost_tracking = lost_tracking
        self.scenario = scenario
        self.sim = ArmBatch(validation.integer("num_envs", num_arms, 1, MAX_ARMS), scenario, reward)
        self.sim.tips = tips
        control_steps = scenario.max_episode_steps
        if max_episode_steps is not None:
            control_steps = validation.integer("max_episode_steps", max_episode_steps) * self.hold
        self.book = EpisodeBook(self.num_arms, control_steps)
        self.lost = np.zeros(self.num_arms, dtype=bool)
        """Arms whose episode ended on lost tracking (until they restart)."""
        self.sums: tuple[FloatArray, FloatArray, FloatArray] | None = None
        """The last hold's sums (:func:`dzarm.envs.loop.settle`): reward, squared torques, steps."""
        self._final: FloatArray | None = None
        self._ended = np.zeros(self.num_arms, dtype=bool)
        self._any_ended = False
        self._rows = np.arange(self.num_arms, dtype=np.int64)
        self._rms = "torque_rms" in self.info_keys  # the squared torques are summed only then

    @property
    def num_arms(self) -> int:
        """Batch size."""
        return self.sim.num_arms

    @property
    def max_episode_steps(self) -> int:
        """Agent steps per episode (the last hold may be short)."""
        return -(-int(self.book.limit[0]) // self.hold)

    def features(self, obs: FloatArray) -> Any:
        """The agent's observation of every arm from the arms' observations (N, 10)."""
        return obs

    def on_restart(self, arms: int | NDArray[np.int64]) -> None:
        """Reset the front end's own state of ``arms`` (new episodes; indices, or one)."""

    def restart(
        self,
        arms: NDArray[np.int64],
        seeds: Sequence[int | None],
        initial_state: InitialState | None = None,
    ) -> None:
        """Start new episodes for ``arms`` (int64 indices; seeding as :meth:`ArmBatch.restart`)."""
        self.sim.restart(arms, seeds, initial_state)
        self._begun(arms)

    def restart_first(
        self, rng: np.random.Generator, initial_state: InitialState | None = None
    ) -> None:
        """Start arm 0's new episode, drawn from ``rng`` (a single env's generator)."""
        self.sim.reset_arm(0, rng, initial_state)
        self._begun(0)

    def _begun(self, arms: int | NDArray[np.int64]) -> None:
        """The episodes of ``arms`` (indices, or one) have started: count them afresh."""
        self.book.start(arms)
        self.lost[arms] = False
        if self._any_ended:
            self._ended[arms] = False
            self._any_ended = bool(self._ended.any())
        self.on_restart(arms)

    def detach(self) -> None:
        """Before a reset: new memory for the outputs, if the batch hands out its own."""
        if self.shares_outputs:
            self.sim.detach_outputs(every_row=False)

    def observe(self) -> Any:
        """The agent observation of every arm now; an ended arm's is its last step's."""
        now = self.features(self.sim.obs)
        if not self._any_ended:
            return now
        return np.where(self._ended[:, None], self._final, now)

    def info(self, start: bool = False) -> dict[str, Any]:
        """The front end's :data:`INFO` entries of every arm now (``start``: after a reset)."""
        return {key: INFO[key](self, start) for key in self.info_keys}

    def hold_step(self, actor: Actor) -> HoldResult:
        """Hold ``actor`` over one agent step of the active arms (module docstring).

        Returns ``(reward, terminated, truncated, info)``, ``info`` :meth:`info`.
        """
        n, book = self.num_arms, self.book
        everyone = bool(book.active.all())
        if self.shares_outputs:
            self.sim.detach_outputs(every_row=everyone)
        if self._rms:
            self.sums = sums = (np.zeros(n), np.zeros((n, 2)), np.zeros(n))
        else:
            self.sums = sums = (np.zeros(n), NO_SUMS[1], NO_SUMS[2])
        self._terminated, self._truncated = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        if self._any_ended:
            self._ended[:] = False
            self._any_ended = False
        closed_loop(
            self.sim,
            book,
            actor,
            self.hold,
            lost_tracking=self.lost_tracking,
            lost=self.lost,
            sums=sums,
            on_end=self._on_end,
            arms=self._rows if everyone else None,
        )
        total = sums[0]
        reward = total if self.hold == 1 else total / self.hold  # x / 1 is x
        return reward, self._terminated, self._truncated, self.info()

    def _on_end(self, k: int, gone: NDArray[np.int64]) -> None:
        """Arms ``gone`` ended: their flags, and the features of the step they ended on."""
        book = self.book
        self._terminated[gone] = book.terminated[gone]
        self._truncated[gone] = book.truncated[gone]
        self._ended[gone] = True
        self._any_ended = True
        features = np.asarray(self.features(self.sim.obs))
        if self._final is None:
            self._final = features.copy()
        else:
            self._final[gone] = features[gone]

    def truths(self) -> NDArray[np.object_]:
        """The true plant of every arm's episode, an object array (N,) (diagnostic only)."""
        out = np.empty(self.num_arms, dtype=object)
        out[:] = [self.truth(i) for i in range(self.num_arms)]
        return out

    def truth(self, i: int) -> Truth:
        """The true plant of arm ``i``'s episode (diagnostic only)."""
        episode = self.sim.episode(i)
        if episode is None:
            raise RuntimeError("call reset() first")
        return episode.truth


SHARE_OUTPUTS_FROM = 1024
"""Batches of the plain arm of at least this many arms hand out their own outputs
(:attr:`EpisodeBatch.shares_outputs`); smaller ones copy them. Moving to new memory costs a
fixed 6.5 us per step, copying grows with the arms: at 16 arms copies are the cheaper, at
4096 the move (closed-loop vector env, 2-vCPU host)."""


class ArmEpisodes(EpisodeBatch):
    """The plain arm's episodes (``dzarm/DeadZoneArm-v1``): one control step per env step.

    The commanded torques are the actions, the arm's observations are the features, and an
    episode ends on divergence or at its length (no lost tracking).
    """

    info_keys = ("time", "commanded_torque", "applied_torque", "tip", "reference_tip", "diverged")

    def __init__(
        self,
        num_arms: int,
        scenario: Scenario,
        reward: RewardParams | None = None,
        max_episode_steps: int | None = None,
    ) -> None:
        super().__init__(num_arms, scenario, 1, reward, max_episode_steps, NO_LOST_TRACKING)
        self.shares_outputs = self.num_arms >= SHARE_OUTPUTS_FROM

    def features(self, obs: FloatArray) -> FloatArray:
        """The arm's observations (its own array where :attr:`shares_outputs`, else a copy)."""
        return obs if self.shares_outputs else obs.copy()


def _masked(values: dict[str, Any], everyone: NDArray[np.bool_]) -> dict[str, Any]:
    """``values``, each entry with its all-True ``_<key>`` mask (Gymnasium's convention)."""
    info: dict[str, Any] = {}
    for key, value in values.items():
        info[key], info[f"_{key}"] = value, everyone.copy()
    return info


class _Adapter:
    """What the single and the vector adapters share: the spec and the episode's length."""

    vector: ClassVar[bool]
    batch: EpisodeBatch
    _spec: EnvSpec | None

    @property
    def spec(self) -> EnvSpec | None:
        """The ``EnvSpec`` set by ``gym.make`` or ``gym.make_vec``, with the episode's length.

        The ids register no step count (each env ends its episodes itself), so the length in
        agent steps is filled in here; a single env made with ``gym.make(...,
        max_episode_steps=N)`` keeps its N.
        """
        return spec_with_length(self._spec, self.max_episode_steps, vector=self.vector)

    @spec.setter
    def spec(self, value: EnvSpec | None) -> None:
        self._spec = value

    @property
    def max_episode_steps(self) -> int:
        """Agent steps per episode (the last hold may be short)."""
        return self.batch.max_episode_steps

    @property
    def _sim(self) -> ArmBatch:
        """The batch's arms."""
        return self.batch.sim

    @property
    def _book(self) -> EpisodeBook:
        """The batch's episode book."""
        return self.batch.book


class BatchVectorEnv(_Adapter, VectorEnv):
    """The N-arm Gymnasium ``VectorEnv`` over an :class:`EpisodeBatch`, SAME_STEP autoreset.

    ``reset(seed=s)`` seeds sub-env i with s + i (a list: one seed each) and restarts every
    sub-env or those of ``options["reset_mask"]``; both are checked before any arm restarts.
    A sub-env that ends restarts within the same step: its last observation and info are in
    ``info["final_obs"]`` and ``info["final_info"]`` (masks ``_final_obs``, ``_final_info``),
    and ``info`` holds its new episode's start. ``info`` holds the batch's entries and
    ``truth`` (an object array, after a reset; after a step too with :attr:`truth_in_step`),
    each with its ``_<key>`` mask. A subclass sets :attr:`batch` and calls :meth:`_adopt`, and
    turns actions into an actor (:meth:`actor`).
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}  # noqa: RUF012
    per_env_attributes = ("truths",)
    """Attributes with one entry per sub-env (for ``SB3VecEnv.get_attr``)."""
    truth_in_step: ClassVar[bool] = False
    vector = True

    def _adopt(
        self,
        batch: EpisodeBatch,
        observation: gym.Space[Any],
        action: gym.Space[Any],
        render_mode: str | None,
    ) -> None:
        if render_mode is not None:
            raise ValueError(
                f"the vector env does not render; got render_mode={validation.brief(render_mode)}"
            )
        self.batch = batch
        self.scenario = batch.scenario
        self.num_envs = batch.num_arms
        self.single_observation_space, self.single_action_space = observation, action
        self.observation_space = batch_space(observation, self.num_envs)
        self.action_space = batch_space(action, self.num_envs)
        self.render_mode = None
        self._started = False
        self._spec: EnvSpec | None = None
        self._everyone = np.ones(self.num_envs, dtype=bool)

    @property
    def truths(self) -> list[Truth]:
        """The true plant of each sub-env's current episode (diagnostic only)."""
        return list(self.batch.truths())

    def actor(self, actions: Any) -> Actor:
        """The actor of one agent step for ``actions`` (num_envs, 2), checked."""
        raise NotImplementedError

    def _info(self, start: bool, truth: bool) -> dict[str, Any]:
        values = self.batch.info(start)
        if truth:
            values["truth"] = self.batch.truths()
        return _masked(values, self._everyone)

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset every sub-env (or those of ``options["reset_mask"]``; class docstring).

        Raises:
            ValueError: For a bad seed or option, before any sub-env restarts.
        """
        mask = reset_mask(options, self.num_envs, self._started)
        seeds = expand_seeds(seed, self.num_envs)  # both checked before any arm restarts
        self.batch.detach()
        self.batch.restart(np.flatnonzero(mask), seeds)
        self._started = True
        return self.batch.observe(), self._info(True, True)

    def step(self, actions: Any) -> tuple[Any, FloatArray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Hold ``actions`` (num_envs, 2) for one agent step; ended sub-envs restart."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        reward, terminated, truncated, values = self.batch.hold_step(self.actor(actions))
        if self.truth_in_step:
            values["truth"] = self.batch.truths()
        info = _masked(values, self._everyone)
        obs = self.batch.observe()
        done = terminated | truncated
        if done.any():
            record_final(info, done, obs)
            self.batch.restart(np.flatnonzero(done), [None] * self.num_envs)
            obs[done] = self.batch.observe()[done]
            fresh = self._info(True, self.truth_in_step)
            for key, value in fresh.items():
                if not key.startswith("_"):
                    info[key][done] = value[done]
        return obs, reward, terminated, truncated, info


class BatchEnv(_Adapter, gym.Env):
    """The one-arm Gymnasium ``Env`` over an :class:`EpisodeBatch` of one arm.

    ``reset(seed=s, options={"initial_state": x0})`` draws the episode seeded s on the
    scenario (``ArmBatch.seeded_rng``), from ``x0`` if given; ``step`` after the episode ended
    raises. Info: the batch's entries of the arm (Python scalars where scalar) and ``truth``.
    A subclass sets :attr:`batch` through :meth:`_adopt` and turns an action into an actor
    (:meth:`actor`).
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 100}  # noqa: RUF012
    vector = False
    reset_options: ClassVar[tuple[str, ...]] = ("initial_state",)
    """The keys ``reset(options=...)`` accepts."""
    trail_length: ClassVar[int] = 200
    """Tip positions kept for the rendered trail."""

    def _adopt(
        self,
        batch: EpisodeBatch,
        observation: gym.Space[Any],
        action: gym.Space[Any],
        render_mode: str | None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or 'rgb_array', got {validation.brief(render_mode)}"
            )
        self.batch = batch
        batch.sim.tips = batch.sim.tips or render_mode is not None
        self.scenario = batch.scenario
        self.observation_space, self.action_space = observation, action
        self.render_mode = render_mode
        self._trail: deque[tuple[float, float]] = deque(maxlen=self.trail_length)
        self._started = False
        self._spec: EnvSpec | None = None

    @property
    def truth(self) -> Truth:
        """The current episode's true plant (diagnostic only)."""
        return self.batch.truth(0)

    @property
    def state(self) -> FloatArray:
        """The true (noise-free) state (diagnostic only)."""
        return self.batch.sim.state[0].copy()

    def actor(self, action: Any) -> Actor:
        """The actor of one agent step for ``action`` (2,), checked."""
        raise NotImplementedError

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Draw a new episode (``options``: :attr:`reset_options`).

        Raises:
            ValueError: For a bad seed or option, before anything changes.
        """
        seed = validation.seed("reset(seed=...)", seed)
        chosen = validation.options(options, self.reset_options)
        switch = self._switch(chosen)
        x0 = chosen.get("initial_state")
        initial = None if x0 is None else initial_state_option(x0)
        if switch is not None:
            self._use(switch)
        if seed is not None:
            # What gym.Env.reset(seed=) does, with this env's salted generator (without
            # building Gymnasium's unsalted one first, which would be thrown away).
            self._np_random = ArmBatch.seeded_rng(self.scenario, seed)
            self._np_random_seed = seed
        batch = self.batch
        batch.restart_first(self.np_random, initial)
        self._started = True
        self._restarted()
        if self.render_mode is not None:  # the tip trail is drawn only when rendering
            self._trail.clear()
            self._trail.append((float(batch.sim.tip[0, 0]), float(batch.sim.tip[0, 1])))
        return self._observation(), self._reset_info()

    def _switch(self, chosen: dict[str, Any]) -> Scenario | None:
        """The scenario the reset options switch to (None: keep this one), checked."""
        return None

    def _use(self, scenario: Scenario) -> None:
        """Simulate ``scenario`` from now on (an env whose options can switch it)."""
        raise NotImplementedError

    def _restarted(self) -> None:
        """After the batch restarted the episode."""

    def _observation(self) -> Any:
        """Arm 0's observation now."""
        return self.batch.observe()[0]

    def _reset_info(self) -> dict[str, Any]:
        """Arm 0's info after a reset."""
        return self._one(self.batch.info(start=True))

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Hold ``action`` for one agent step."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        batch = self.batch
        if not batch.book.active[0]:
            raise RuntimeError("the episode has ended; call reset()")
        reward, terminated, truncated, values = batch.hold_step(self.actor(action))
        if self.render_mode is not None:
            self._trail.append((float(batch.sim.tip[0, 0]), float(batch.sim.tip[0, 1])))
        info = self._one(values)
        return batch.observe()[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), info

    def _one(self, values: dict[str, Any]) -> dict[str, Any]:
        """Arm 0's entries of a batch info, Python scalars where scalar, and ``truth``."""
        info = {key: value[0] for key, value in values.items()}
        for key in ("diverged", "lost_tracking"):
            if key in info:
                info[key] = bool(info[key])
        info["time"] = float(info["time"])
        info["truth"] = self.truth
        return info

    def render(self) -> np.ndarray | None:
        """The arm, its recent tip positions and the reference tip (RGB image)."""
        return render_first_arm(self.render_mode, self._started, self.batch.sim, list(self._trail))
