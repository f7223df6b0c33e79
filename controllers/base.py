"""The controller interface shared by the harness, the residual-RL wrapper and SB3-style code.

A controller maps observations of :class:`dzarm.envs.DeadZoneArmEnv` to commanded torques. It is
batched: it holds the adaptive state of N arms, and ``act`` takes ``(N, 10)`` observations
(or one ``(10,)`` observation) and returns ``(N, 2)`` (or ``(2,)``) torques [N m], integrating
its adaptation over one control period per call. It sees only the observation, the nominal
model and its own gains, never the env's true parameters. The one exception is a controller
that declares itself :attr:`Controller.privileged` (the ``oracle`` upper anchor): the harness
hands it each episode's true plant through :meth:`Controller.set_truths`, and hands it to no
other controller.

Writing one: subclass :class:`Controller` and implement two methods,

- ``reset(num_arms)``: set the adaptive state of ``num_arms`` arms to its initial value;
- ``compute_torque(obs)``: the torques ``(N, 2)`` [N m] for a checked batch ``(N, 10)`` of
  observations (float64, C-contiguous, finite, N the number reset for), advancing the state
  by one control period.

Callers use ``act(obs)`` or SB3's ``predict(obs, state, episode_start, deterministic)``: both
check the input, reshape one ``(10,)`` observation to a batch of one, and call
``compute_torque``. ``act`` itself is not overridden: a subclass that defines ``act`` (or the
old name ``_act``) is refused when the class is created, with a ``TypeError`` naming
``compute_torque``, so that the checks below always run.

Inputs are checked before any adaptive state moves: an observation of the wrong shape or of a
non-real dtype, or one with a NaN or infinite entry, is a ``ValueError`` naming the offending
entries (a NaN would otherwise flow through eqs. 26-31 into NaN torques and NaN estimates
until the next reset). The finiteness check is one pass per call,
:func:`dzarm.envs.validation.all_finite` (``np.isfinite(obs).all()`` compiled).
"""

from __future__ import annotations

import warnings
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from dzarm.envs.arrays import FloatArray
from dzarm.envs.observation import NAMES as OBS_NAMES
from dzarm.envs.observation import OBS_DIM
from dzarm.envs.params import DEFAULT_CONTROL_PERIOD, Truth
from dzarm.envs.validation import all_finite, brief, real_number


def _as_observations(obs: Any) -> FloatArray:
    """``obs`` as a float64 ``(10,)`` or ``(N, 10)`` array of finite values, or a ValueError."""
    try:
        raw = np.asarray(obs)
    except (TypeError, ValueError) as exc:  # e.g. ragged nested lists
        raise ValueError(f"observation must be a numeric array: {exc}") from None
    if raw.dtype.kind not in "iuf":
        raise ValueError(f"observation must be real numbers (int or float), got dtype {raw.dtype}")
    if raw.ndim not in (1, 2) or raw.shape[-1] != OBS_DIM or raw.size == 0:
        raise ValueError(
            f"observation must have shape ({OBS_DIM},) or (N, {OBS_DIM}) with N >= 1, "
            f"got {raw.shape}"
        )
    x = np.ascontiguousarray(raw, dtype=np.float64)
    if not all_finite(x):  # the one finiteness pass per call (np.isfinite(x).all(), compiled)
        raise ValueError(f"observation must be finite; {_non_finite(x)}")
    return x


def _non_finite(x: FloatArray, limit: int = 5) -> str:
    """Name the NaN / inf entries of observations ``x`` (error path only)."""
    batch = x.reshape(-1, OBS_DIM)
    arms, cols = np.nonzero(~np.isfinite(batch))
    single = x.ndim == 1
    shown = ", ".join(
        f"{OBS_NAMES[c]}={batch[a, c]}" if single else f"arm {a} {OBS_NAMES[c]}={batch[a, c]}"
        for a, c in zip(arms[:limit], cols[:limit], strict=True)
    )
    more = f" and {len(arms) - limit} more" if len(arms) > limit else ""
    return f"non-finite {shown}{more}"


def control_period_argument(control_period: float, dt: float | None, owner: str) -> float:
    """``control_period``, or the deprecated keyword ``dt`` of ``owner`` when that is given."""
    if dt is None:
        return control_period
    warnings.warn(
        f"{owner}(dt=...) is deprecated: use control_period=", DeprecationWarning, stacklevel=3
    )
    return dt


class Controller(ABC):
    """Base class: batched, stateful, with an SB3-style ``predict`` adapter.

    Subclasses implement :meth:`reset` and :meth:`compute_torque` (see the module docstring);
    the optional hooks (:meth:`set_references`, :meth:`set_truths`, :meth:`set_active`,
    :meth:`estimates`, :meth:`reset_arms`, :meth:`describe`) have defaults.

    Example::

        class PD(Controller):
            name = "pd"

            def reset(self, num_arms=1):
                self.num_arms = num_arms

            def compute_torque(self, obs):  # obs (N, 10): theta, dtheta, theta_d, ...
                e, de = obs[:, 0:2] - obs[:, 4:6], obs[:, 2:4] - obs[:, 6:8]
                return -50.0 * e - 5.0 * de

    Attributes:
        name: Display name in tables and figures (default: the class's name).
        control_period: Control period over which ``act`` integrates the adaptation [s].
        privileged: Whether it reads the episode's true plant (:meth:`set_truths`). Only a
            privileged controller is told the truth; it is an upper anchor for scores, never a
            baseline a learned controller can be asked to beat.
    """

    name: str = "controller"
    privileged: ClassVar[bool] = False

    def __init_subclass__(cls, **kwargs: Any) -> None:
        """Refuse an override of ``act``; name a subclass that sets no ``name`` after itself."""
        super().__init_subclass__(**kwargs)
        for method in ("act", "_act"):
            if method in vars(cls):
                raise TypeError(
                    f"{cls.__qualname__} defines {method}(); implement compute_torque(obs) "
                    "instead (Controller.act checks the observation, then calls compute_torque)"
                )
        if cls.name == Controller.name:
            cls.name = cls.__name__

    def __init__(self, control_period: float = DEFAULT_CONTROL_PERIOD) -> None:
        self.control_period = real_number(
            f"{type(self).__name__}.control_period [s]", control_period, positive=True
        )
        self.num_arms = 0

    @property
    def dt(self) -> float:
        """Deprecated name of :attr:`control_period` [s]."""
        warnings.warn(
            "Controller.dt is deprecated: use Controller.control_period",
            DeprecationWarning,
            stacklevel=2,
        )
        return self.control_period

    @abstractmethod
    def reset(self, num_arms: int = 1) -> None:
        """Reset the adaptive state of ``num_arms`` arms to its initial value.

        An implementation sets ``self.num_arms = num_arms`` (``act`` checks batches against it).
        """

    @abstractmethod
    def compute_torque(self, obs: FloatArray) -> FloatArray:
        """Torques (N, 2) [N m] for observations (N, 10); advances the adaptation by one period.

        What a subclass implements. ``obs`` is already checked: float64, C-contiguous, finite,
        two-dimensional, N equal to the ``num_arms`` of the last :meth:`reset`. The columns are
        :data:`dzarm.envs.observation.NAMES`. Call :meth:`act`, not this, from outside.
        """

    def act(self, obs: Any) -> FloatArray:
        """Commanded torque [N m] for one ``(10,)`` or a batch ``(N, 10)`` of observations.

        Checks ``obs``, then calls :meth:`compute_torque` on it as a batch. Not overridden.

        Raises:
            ValueError: For a wrong shape or dtype, a NaN or infinite entry (named in the
                message), or a batch size other than the one reset for; nothing has changed.
        """
        return self._act_checked(_as_observations(obs))

    def _act_checked(self, x: FloatArray) -> FloatArray:
        """:meth:`act` on observations already checked (float64, finite, (10,) or (N, 10))."""
        single = x.ndim == 1
        batch = x.reshape(1, -1) if single else x
        if self.num_arms != batch.shape[0]:
            if self.num_arms == 0:
                self.reset(batch.shape[0])
            else:
                raise ValueError(
                    f"{self.name} was reset for {self.num_arms} arm(s) but got a batch of "
                    f"{batch.shape[0]}; call reset({batch.shape[0]}) first"
                )
        tau = self.compute_torque(np.ascontiguousarray(batch))
        return tau[0] if single else tau

    def set_references(self, rows: FloatArray) -> None:  # noqa: B027  (optional hook)
        """Tell the controller each arm's reference ``[A1, A2, w]`` (eq. 49), (N, 3).

        The task, not the plant: the harness calls it after ``reset``. The paper's laws read
        theta_d from the observation and ignore it; a learned controller may scale by it.
        """

    def set_truths(self, truths: Sequence[Truth]) -> None:  # noqa: B027  (optional hook)
        """Tell a privileged controller each arm's true plant, one :class:`Truth` per arm.

        The harness calls it after ``reset``, and only when :attr:`privileged` is True, so a
        controller that is not privileged never sees the truth. The default ignores it.
        """

    def set_active(self, active: NDArray[np.bool_]) -> None:  # noqa: B027  (optional hook)
        """Tell the controller which of its N arms still run, (N,) bool.

        The harness calls it when some of a controller's arms finish their episodes; ``act``
        still takes all N rows (zeros for finished arms) and their torques are discarded, so a
        controller may skip work for them. ``reset`` makes every arm active again.
        """

    def estimates(self) -> dict[str, FloatArray]:
        """The adaptive estimates by name, each with a leading arm axis (empty if none)."""
        return {}

    def predict(
        self,
        observation: Any,
        state: tuple[FloatArray, ...] | None = None,
        episode_start: FloatArray | None = None,
        deterministic: bool = True,
    ) -> tuple[FloatArray, tuple[FloatArray, ...] | None]:
        """SB3-style policy adapter: ``(action, state)``; ``episode_start`` resets those arms.

        The controller's adaptive state lives in the object, so ``state`` is passed through.

        Raises:
            ValueError: For an observation ``act`` refuses, or an ``episode_start`` that is not
                one flag per arm; checked before any arm is reset.
        """
        obs = _as_observations(observation)
        n = 1 if obs.ndim == 1 else obs.shape[0]
        if episode_start is not None:
            start = self._episode_start(episode_start, n)
            if start.any():
                if self.num_arms != n or start.all():
                    self.reset(n)
                else:
                    self.reset_arms(start)
        return self._act_checked(obs), state

    @staticmethod
    def _episode_start(episode_start: Any, n: int) -> NDArray[np.bool_]:
        """``episode_start`` as n flags: a bool or 0/1 array of shape (n,) (or () for n = 1)."""
        try:
            raw = np.asarray(episode_start)
        except (TypeError, ValueError):
            raw = np.asarray(None)
        flags = raw.reshape(-1) if raw.shape in ((), (1,)) and n == 1 else raw
        ok = raw.dtype.kind in "biuf" and flags.shape == (n,)
        if ok and raw.dtype.kind != "b":
            ok = bool(np.isin(flags, (0, 1)).all())  # SB3 passes float 0.0 / 1.0 flags
        if not ok:
            raise ValueError(
                f"episode_start must be {n} flag(s) (bools, or 0/1 as SB3 passes them) for "
                f"observations of {n} arm(s), got {brief(episode_start)}"
            )
        return flags.astype(bool)

    def reset_arms(self, mask: NDArray[np.bool_]) -> None:
        """Reset only the arms where ``mask`` is True (default: the whole batch)."""
        self.reset(self.num_arms)

    def describe(self) -> dict[str, Any]:
        """Gains and settings as plain data, for logs and metadata."""
        info: dict[str, Any] = {"name": self.name, "control_period": self.control_period}
        if self.privileged:
            info["privileged"] = True
        return info
