"""The one closed loop (envs/loop.py) and the episode batch over it (envs/episode_batch.py).

The loop's Python path against the plant stepped by hand (the same bits, through sensor-noise
refills, divergence and lost tracking), and the one meaning of ``torque_rms``.
"""

from __future__ import annotations

import numpy as np

import dzarm.envs
from dzarm.controllers import make_controller
from dzarm.envs.batch import LOST_TRACKING, ArmBatch
from dzarm.envs.episode_batch import DEFAULT_HOLD, HeldTorque
from dzarm.envs.episodes import EpisodeBook
from dzarm.envs.loop import closed_loop
from dzarm.envs.task import TASK_TORQUE_LIMIT, TaskBatch


def _arms(scenario: str) -> tuple[ArmBatch, EpisodeBook]:
    sim = ArmBatch(3, dzarm.envs.get_scenario(scenario))
    sim.restart(np.arange(3), [0, 1, 2])
    book = EpisodeBook(3, [700, 650, 700])
    book.start(np.arange(3))
    return sim, book


def test_the_loop_steps_as_the_plant_stepped_by_hand() -> None:
    """700 steps of sensor noise (blocks of 256 refill), an arm kicked off the reference
    (lost tracking), one shorter episode: the loop's arrays equal a hand-written loop's."""
    kick = np.array([[0.0, 0.0], [0.0, 0.0], [400.0, -300.0]])

    def runs(by_hand: bool) -> tuple[ArmBatch, EpisodeBook, np.ndarray]:
        sim, book = _arms("sensor-noise")
        hinf = make_controller("hinf-proj", sim.dt)
        hinf.reset(3)
        lost = np.zeros(3, dtype=bool)

        class Kicked:
            def act(self, obs: np.ndarray) -> np.ndarray:
                return hinf.act(obs) + kick

        if not by_hand:
            closed_loop(sim, book, Kicked(), 800, lost_tracking=LOST_TRACKING, lost=lost)
            return sim, book, lost
        for _ in range(800):
            active = book.active.copy()
            if not active.any():
                break
            tau = Kicked().act(np.where(active[:, None], sim.obs, 0.0))
            sim.step(tau, active)
            off = sim.lost_tracking(active)
            lost |= off
            book.advance(sim.diverged | off)
        return sim, book, lost

    (a, book_a, lost_a), (b, book_b, lost_b) = runs(False), runs(True)
    for name in ("state", "t", "obs", "commanded", "applied", "reward", "diverged"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    np.testing.assert_array_equal(book_a.steps, book_b.steps)
    np.testing.assert_array_equal(lost_a, lost_b)
    assert lost_a[2] and not lost_a[:2].any() and book_a.steps[1] == 650


def test_torque_rms_is_the_per_joint_rms_of_the_commanded_torque_over_the_hold() -> None:
    """One meaning everywhere: per joint, over the hold's control steps, after saturation."""
    batch = TaskBatch(2, dzarm.envs.get_scenario("paper"))
    batch.restart(np.arange(2), [0, 1])
    commanded = []

    class Recorded(HeldTorque):
        def act(self, obs: np.ndarray) -> np.ndarray:
            commanded.append(batch.sim.commanded.copy())
            return super().act(obs)

    torque = np.array([[0.5, -0.25], [-1.0, 0.1]]) * np.asarray(TASK_TORQUE_LIMIT)
    batch.hold_step(Recorded(torque))
    _, _, _, info = batch.hold_step(Recorded(torque * 0.5))
    commanded = [*commanded[DEFAULT_HOLD + 1 :], batch.sim.commanded.copy()]
    assert info["torque_rms"].shape == (2, 2)
    expected = np.sqrt(np.mean(np.square(commanded), axis=0))
    np.testing.assert_allclose(info["torque_rms"], expected, rtol=1e-12)
    np.testing.assert_allclose(info["torque_rms"], np.abs(torque * 0.5), rtol=1e-12)
