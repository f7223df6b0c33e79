"""The episode book: how N batched episodes count their steps and how each one ends.

One implementation serves the vector env, the residual envs and the evaluation harness:

- ``terminated`` when the arm diverged on this step (a real end);
- ``truncated`` when its step count reaches its limit on this step, even if it also diverged
  on that step: the rule of Gymnasium's ``TimeLimit`` (``elapsed >= max_episode_steps``), so
  the vector envs agree with ``SyncVectorEnv`` over ``gym.make`` (both flags on a divergence
  at the last step);
- an episode that ended is no longer ``active`` until it is started again.

:func:`record_final` writes Gymnasium's same-step autoreset convention (``final_obs``,
``final_info`` and their masks) for the episodes that just ended.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np
from gymnasium.envs.registration import EnvSpec
from numpy.typing import NDArray

from dzarm.envs import validation
from dzarm.envs.arrays import BoolArray
from dzarm.envs.compiled import kernel
from dzarm.envs.scenarios import Scenario


class EpisodeBook:
    """Step counts, limits and the active mask of N episodes.

    Args:
        num_episodes: Batch size N, >= 1.
        limit: Steps after which an episode is truncated, one for all or one per episode, >= 1.
    """

    def __init__(self, num_episodes: int, limit: int | Sequence[int] | NDArray[np.int64]):
        if num_episodes < 1:
            raise ValueError(f"num_episodes must be >= 1, got {num_episodes}")
        limits = np.broadcast_to(np.asarray(limit, dtype=np.int64), (num_episodes,)).copy()
        if (limits < 1).any():
            raise ValueError(f"episode limits must be >= 1, got {np.asarray(limit).tolist()}")
        self.limit = limits
        self.steps = np.zeros(num_episodes, dtype=np.int64)
        self.active = np.zeros(num_episodes, dtype=np.bool_)
        self.terminated = np.zeros(num_episodes, dtype=np.bool_)
        """Episodes that ended on the last :meth:`advance_arms` by diverging."""
        self.truncated = np.zeros(num_episodes, dtype=np.bool_)
        """Episodes that ended on the last :meth:`advance_arms` at their limit."""

    def start(self, episodes: int | Sequence[int] | NDArray[np.int64] | BoolArray) -> None:
        """Start (or restart) ``episodes``: zero their step counts and mark them active.

        ``episodes`` is one index, a list or array of indices, or a boolean mask.
        """
        self.steps[episodes] = 0
        self.active[episodes] = True

    def advance(self, diverged: BoolArray) -> tuple[BoolArray, BoolArray]:
        """Count one step of every active episode and end those that are over.

        Args:
            diverged: Whether each arm's state diverged on this step, (N,).

        Returns:
            ``(terminated, truncated)`` masks of the episodes that ended on this step.
        """
        stepped = self.active
        self.steps += stepped  # +1 where active (no boolean indexing: this runs every step)
        terminated = diverged & stepped
        truncated = stepped & (self.steps >= self.limit)  # TimeLimit: regardless of terminated
        self.active = stepped & ~(terminated | truncated)
        return terminated, truncated

    def advance_one(self, i: int, diverged: bool) -> tuple[bool, bool]:
        """:meth:`advance` for episode ``i`` alone, on Python scalars.

        The single env's per-step path: a dozen numpy calls on length-1 arrays cost more than
        the simulation. An ended episode may be stepped on anyway, as Gymnasium's own envs
        allow: it then reports what stands, diverged and at its limit, and counts no more
        steps. Returns ``(terminated, truncated)``.
        """
        steps, limit = int(self.steps[i]), int(self.limit[i])
        if not self.active[i]:
            return bool(diverged), steps >= limit
        steps += 1
        self.steps[i] = steps
        terminated, truncated = bool(diverged), steps >= limit
        if terminated or truncated:
            self.active[i] = False
        return terminated, truncated

    def advance_arms(self, arms: NDArray[np.int64], diverged: BoolArray) -> int:
        """:meth:`advance` for the active episodes ``arms`` only (int64 indices), in place.

        The same rule, for a caller that keeps the list of its active arms (the harness).
        Afterwards, the entries of ``arms`` in :attr:`terminated` and :attr:`truncated` say
        which of them ended on this step (other entries keep older values). Returns how many
        ended.
        """
        return int(
            _advance_kernel(
                arms, diverged, self.steps, self.limit, self.active, self.terminated, self.truncated
            )
        )


@kernel()
def _advance_kernel(
    arms, diverged, steps, limit, active, terminated, truncated
):  # pragma: no cover
    """The rule of :meth:`EpisodeBook.advance` over the active episodes ``arms``."""
    ended = 0
    for m in range(arms.shape[0]):
        i = arms[m]
        steps[i] += 1
        terminated[i] = diverged[i]
        truncated[i] = steps[i] >= limit[i]  # TimeLimit: regardless of terminated
        if terminated[i] or truncated[i]:
            active[i] = False
            ended += 1
    return ended


def reset_mask(options: dict[str, Any] | None, num_envs: int, started: bool) -> BoolArray:
    """The sub-envs a vector env's ``reset(options=...)`` restarts: ``options["reset_mask"]``.

    The mask must be boolean (a bool array or a list of bools): an integer list such as
    ``[0, 1, 2]`` is refused, not cast. Nothing is restarted here, so a caller that checks its
    seeds as well before restarting changes nothing when either is bad.

    Raises:
        ValueError: For other options, a non-boolean mask or one of the wrong shape, or a
            partial first reset.
    """
    chosen = validation.options(options, ("reset_mask",))
    if "reset_mask" not in chosen:
        mask = np.ones(num_envs, dtype=bool)
    else:
        given = chosen["reset_mask"]
        try:
            mask = np.asarray(given)
        except (TypeError, ValueError):
            mask = np.asarray(None)
        if mask.dtype != np.bool_:
            raise ValueError(
                f"options['reset_mask'] must be a boolean array of shape ({num_envs},), got "
                f"{validation.brief(given)}"
            )
        if mask.shape != (num_envs,):
            raise ValueError(
                f"options['reset_mask'] must have shape ({num_envs},), got {mask.shape}"
            )
        mask = mask.copy()
    if not started and not mask.all():
        raise ValueError("the first reset() must reset every sub-env")
    return mask


def record_final(info: dict[str, Any], done: BoolArray, obs: NDArray[np.floating[Any]]) -> None:
    """Add the ended episodes' last observation and info to ``info`` (SAME_STEP autoreset).

    ``info["final_obs"]`` is an object array holding a copy of ``obs[i]`` where ``done[i]``;
    ``info["final_info"]`` is a copy of ``info`` (its arrays copied) whose masks are ``done``.
    Call it before the ended episodes restart and their fresh values replace those in ``info``.
    """
    final_obs = np.full(len(done), None, dtype=object)
    for i in np.flatnonzero(done):
        final_obs[i] = obs[i].copy()
    final_info = {key: np.copy(value) for key, value in info.items() if not key.startswith("_")}
    for key in list(final_info):
        final_info[f"_{key}"] = done.copy()
    info["final_obs"], info["_final_obs"] = final_obs, done.copy()
    info["final_info"], info["_final_info"] = final_info, done.copy()


def spec_with_length(spec: EnvSpec | None, steps: int, *, vector: bool) -> EnvSpec | None:
    """``spec`` (as ``gym.make`` / ``gym.make_vec`` set it) reporting ``steps`` per episode.

    The ids register no step count: each env ends its episodes itself and reports its length
    here. A single env made with ``gym.make(..., max_episode_steps=N)`` keeps N, its
    ``TimeLimit``'s; a vector env's ``steps`` already is the ``max_episode_steps`` it was made
    with (``vector``).
    """
    if spec is None or (not vector and spec.max_episode_steps is not None):
        return spec
    return replace(spec, max_episode_steps=steps)


def check_hold(hold: int, scenario: Scenario) -> int:
    """``hold`` if one held action fits in an episode of ``scenario``.

    Raises:
        ValueError: For a hold longer than the episode's control steps (one line).
    """
    steps, time = scenario.max_episode_steps, scenario.time
    if hold > steps:
        raise ValueError(
            f"hold must be in [1, {steps}] control steps (one episode of scenario "
            f"{scenario.name!r}: {scenario.episode_seconds:g} s at {time.control_period:g} s), "
            f"got {hold}"
        )
    return hold


def initial_state_option(x0: Any) -> tuple[float, float, float, float]:
    """Validate ``reset(options={"initial_state": x0})``: 4 finite real numbers."""
    try:
        x = validation.float_array("options['initial_state']", x0, (4,))
    except ValueError:
        raise ValueError(
            "options['initial_state'] must be 4 finite values [theta1, theta2, dtheta1, dtheta2], "
            f"got {validation.brief(x0)}"
        ) from None
    return (float(x[0]), float(x[1]), float(x[2]), float(x[3]))
