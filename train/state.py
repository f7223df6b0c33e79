"""The exact state of a training run, captured at a rollout boundary and stored without pickle.

A snapshot holds everything a run needs to continue bit for bit: the SB3 model's weights and
optimiser states (and SAC's entropy coefficient), its counters (``num_timesteps``,
``_n_updates``, learning-rate progress), ``_last_obs`` / ``_last_episode_starts``, the
episode-info buffers, the off-policy replay buffer, every random generator (torch, numpy's
global one, python's ``random``, the action space's, and each arm's generator, noise block
and cursor in :class:`dzarm.envs.batch.ArmBatch`), the training vector env (arm arrays,
episodes, :class:`dzarm.envs.episodes.EpisodeBook`; for the residual env the composer's held
residuals, hold counters and the base controller's adaptive estimates, for the Track task's
:class:`dzarm.envs.task.TaskBatch` its held actions and lost-tracking flags), plus the caller's
JSON state (the run's evaluations and schedule).

A snapshot is one ``.safetensors`` file: tensors and arrays in the tensor table, everything
else as JSON in its metadata. Loading it runs no code from the file. The objects are read and
written through their public arrays (and the few private ones that carry state, listed here),
so the lower layers need no hooks.

The metadata also holds a checksum (version 2): the sha256 of the tensor table bound to the
JSON state (:mod:`dzarm.train.checksum`). Reading recomputes it, so a file changed after it was
written (overwritten bytes, a flipped bit) is a :class:`CorruptSnapshot` rather than a state
with garbage weights. Version-1 files (before the checksum) are still read, unverified.
"""

from __future__ import annotations

import json
import random
from collections import deque
from dataclasses import dataclass, fields, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dzarm.controllers import Controller
from dzarm.envs.params import (
    ArmParams,
    DeadZoneParams,
    Disturbance,
    PointToPoint,
    Reference,
    SensorNoise,
    SineSum,
    Truth,
)
from dzarm.envs.scenarios import EpisodeSpec
from dzarm.envs.task import DeadZoneArmTrackVectorEnv, TaskBatch
from dzarm.eval.files import atomic_path
from dzarm.train.checksum import ALGORITHM, bound_sha256, tensors_sha256
from dzarm.train.residual_env import ResidualVectorEnv

TrainingEnv = ResidualVectorEnv | DeadZoneArmTrackVectorEnv
"""The native vector envs ``dzarm train`` trains on (task residual, task track)."""

FORMAT = "dzarm-training-state"
FORMAT_VERSION = 2
READ_VERSIONS = (1, 2)
"""Versions :meth:`Snapshot.read` accepts: 1 has no checksum, 2 carries one."""

ARM_ARRAYS = (
    "state",
    "t",
    "obs",
    "commanded",
    "applied",
    "tip",
    "ref_tip",
    "reward",
    "diverged",
    "_noise",
    "_cursor",
)
"""ArmBatch arrays that change while stepping (the episode constants are in ``plant``)."""
COMPOSER_ARRAYS = ("residual", "reference", "_since_action")
TASK_ARRAYS = ("last_action", "lost")
"""TaskBatch arrays that change while stepping: the held actions, the lost-tracking flags."""
BOOK_ARRAYS = ("limit", "steps", "active")
REPLAY_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")
MODEL_COUNTERS = ("num_timesteps", "_n_updates", "_episode_num", "_current_progress_remaining")
"""SB3 counters that shape training (``_num_timesteps_at_start`` only times a session)."""
_DATACLASSES = {
    cls.__name__: cls
    for cls in (
        EpisodeSpec,
        Truth,
        ArmParams,
        DeadZoneParams,
        Disturbance,
        SensorNoise,
        Reference,
        SineSum,
        PointToPoint,
    )
}
"""The only classes a snapshot may rebuild (episodes, with their references), by name. A
snapshot from before episodes carried their reference rebuilds them on eq. 49, which is what
they tracked."""


class CorruptSnapshot(ValueError):
    """A snapshot file that cannot be read (truncated, changed since written, wrong version)."""


# --- JSON + tensor table -----------------------------------------------------------------------


def _pack(value: Any, key: str, tensors: dict[str, Any]) -> Any:
    """``value`` as JSON, with every tensor and array moved (copied) into ``tensors``."""
    import torch

    if isinstance(value, torch.Tensor):
        tensors[key] = value.detach().cpu().clone().contiguous()
        return {"__tensor__": key}
    if isinstance(value, np.ndarray):
        if value.dtype == object:
            raise TypeError(f"{key}: object arrays cannot be stored")
        tensors[key] = torch.from_numpy(np.array(value, copy=True, order="C"))
        return {"__array__": key}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        if all(isinstance(k, str) and not k.startswith("__") for k in value):
            return {k: _pack(v, f"{key}/{k}", tensors) for k, v in value.items()}
        return {
            "__items__": [
                [_pack(k, f"{key}/k{i}", tensors), _pack(v, f"{key}/{i}", tensors)]
                for i, (k, v) in enumerate(value.items())
            ]
        }
    if isinstance(value, tuple):
        return {"__tuple__": [_pack(v, f"{key}/{i}", tensors) for i, v in enumerate(value)]}
    if isinstance(value, list):
        return [_pack(v, f"{key}/{i}", tensors) for i, v in enumerate(value)]
    if value is None or isinstance(value, bool | int | float | str):
        return value
    raise TypeError(f"{key}: cannot store {type(value).__name__}")


def _unpack(value: Any, tensors: dict[str, Any]) -> Any:
    """Inverse of :func:`_pack`: arrays come back as numpy, tensors as torch."""
    if isinstance(value, list):
        return [_unpack(v, tensors) for v in value]
    if not isinstance(value, dict):
        return value
    if "__tensor__" in value:
        return tensors[value["__tensor__"]].clone()
    if "__array__" in value:
        return tensors[value["__array__"]].numpy().copy()
    if "__tuple__" in value:
        return tuple(_unpack(v, tensors) for v in value["__tuple__"])
    if "__items__" in value:
        return {_unpack(k, tensors): _unpack(v, tensors) for k, v in value["__items__"]}
    return {k: _unpack(v, tensors) for k, v in value.items()}


@dataclass
class Snapshot:
    """A packed state: JSON-ready ``meta`` and the tensors it refers to (already copies)."""

    meta: dict[str, Any]
    tensors: dict[str, Any]

    @classmethod
    def pack(cls, state: dict[str, Any]) -> Snapshot:
        """Copy ``state`` (nested dicts of arrays, tensors and JSON values) into a snapshot."""
        tensors: dict[str, Any] = {}
        meta = _pack(state, "s", tensors)
        return cls(meta, tensors)

    def unpack(self) -> dict[str, Any]:
        """The state, as fresh copies."""
        return dict(_unpack(self.meta, self.tensors))

    def write(self, path: str | Path) -> Path:
        """Write atomically (temp file beside ``path``, fsync, rename)."""
        from safetensors.torch import save_file

        header = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "state": self.meta,
            ALGORITHM: self.checksum(),
        }
        with atomic_path(path) as temp:
            save_file(self.tensors, str(temp), metadata={FORMAT: json.dumps(header)})
        return Path(path)

    def checksum(self) -> str:
        """The sha256 of the tensors bound to the JSON state (:func:`bound_sha256`)."""
        return bound_sha256(tensors_sha256(self.tensors), self.meta)

    @classmethod
    def read(cls, path: str | Path) -> Snapshot:
        """Read a snapshot and verify its checksum; no code from the file runs.

        Raises:
            CorruptSnapshot: If the file is truncated, not a snapshot, of another version, or
                its tensors or state differ from those its checksum was computed on.
        """
        from safetensors import safe_open

        try:
            with safe_open(str(path), framework="pt") as f:
                header = json.loads((f.metadata() or {})[FORMAT])
                tensors = {k: f.get_tensor(k) for k in f.keys()}
            version, state = header.get("version"), header["state"]
        except Exception as exc:  # safetensors raises its own error types
            reason = " ".join(str(exc).split())  # its messages may span lines
            raise CorruptSnapshot(f"{path}: unreadable training state ({reason})") from None
        if header.get("format") != FORMAT or version not in READ_VERSIONS:
            versions = " or ".join(map(str, READ_VERSIONS))
            raise CorruptSnapshot(f"{path}: not a version-{versions} training state")
        snapshot = cls(state, tensors)
        if (version != 1 or ALGORITHM in header) and header.get(ALGORITHM) != snapshot.checksum():
            raise CorruptSnapshot(
                f"{path}: checksum mismatch, the file changed after it was "
                "written (overwritten or flipped bytes)"
            )
        return snapshot


# --- random generators ------------------------------------------------------------------------


def _generator_state(rng: np.random.Generator) -> dict[str, Any]:
    return dict(rng.bit_generator.state)


def _generator(state: dict[str, Any]) -> np.random.Generator:
    bit_generator = getattr(np.random, state["bit_generator"])()
    bit_generator.state = state
    return np.random.Generator(bit_generator)


def global_rng_state() -> dict[str, Any]:
    """The process-wide generators SB3 draws from: torch, numpy's legacy global, python's."""
    import torch

    numpy_state = np.random.get_state(legacy=False)  # noqa: NPY002  (SB3 draws from it)
    assert isinstance(numpy_state, dict)
    key = numpy_state["state"]["key"].astype(np.int64)  # the tensor table has no uint32
    numpy_state = {**numpy_state, "state": {**numpy_state["state"], "key": key}}
    return {
        "torch": torch.get_rng_state(),
        "numpy": numpy_state,
        "python": json.dumps(random.getstate()),
    }


def set_global_rng_state(state: dict[str, Any]) -> None:
    """Restore :func:`global_rng_state`."""
    import torch

    torch.set_rng_state(state["torch"])
    numpy_state = state["numpy"]
    key = np.asarray(numpy_state["state"]["key"]).astype(np.uint32)
    np.random.set_state({**numpy_state, "state": {**numpy_state["state"], "key": key}})  # noqa: NPY002
    version, internal, gauss = json.loads(state["python"])
    random.setstate((version, tuple(internal), gauss))


# --- the residual vector env ------------------------------------------------------------------


def _to_json_dataclass(obj: Any) -> Any:
    if is_dataclass(obj) and not isinstance(obj, type):
        kind = type(obj).__name__
        assert kind in _DATACLASSES, kind
        return {
            "__class__": kind,
            **{f.name: _to_json_dataclass(getattr(obj, f.name)) for f in fields(obj)},
        }
    if isinstance(obj, tuple | list):
        return [_to_json_dataclass(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _from_json_dataclass(value: Any) -> Any:
    if isinstance(value, dict):
        cls = _DATACLASSES[value["__class__"]]  # only the whitelisted episode classes
        kwargs = {k: _from_json_dataclass(v) for k, v in value.items() if k != "__class__"}
        return cls(**kwargs)
    if isinstance(value, list):
        return tuple(_from_json_dataclass(v) for v in value)
    return value


_EPISODE_JSON: dict[int, tuple[EpisodeSpec, str]] = {}
"""JSON of recent episodes by identity (an episode is drawn once and snapshotted many times)."""


def _episode_json(episode: EpisodeSpec | None) -> str:
    if episode is None:
        return "null"
    cached = _EPISODE_JSON.get(id(episode))
    if cached is not None and cached[0] is episode:
        return cached[1]
    if len(_EPISODE_JSON) > 4096:
        _EPISODE_JSON.clear()
    text = json.dumps(_to_json_dataclass(episode))
    _EPISODE_JSON[id(episode)] = (episode, text)
    return text


def _controller_state(ctrl: Controller) -> dict[str, Any]:
    """The arrays of a controller (e.g. e_beta, beta_a) and of controllers it wraps."""
    state: dict[str, Any] = {"num_arms": int(ctrl.num_arms), "arrays": {}, "inner": {}}
    for name, value in vars(ctrl).items():
        if isinstance(value, np.ndarray):
            state["arrays"][name] = value
        elif isinstance(value, Controller):
            state["inner"][name] = _controller_state(value)
    return state


def _set_controller_state(ctrl: Controller, state: dict[str, Any]) -> None:
    ctrl.num_arms = int(state["num_arms"])
    for name, value in state["arrays"].items():
        setattr(ctrl, name, np.array(value, copy=True))
    for name, inner in state["inner"].items():
        _set_controller_state(getattr(ctrl, name), inner)


def env_state(env: TrainingEnv) -> dict[str, Any]:
    """Everything that changes in a training vector env (references, not yet copies)."""
    batch = env.batch
    sim = batch.sim
    state: dict[str, Any] = {
        "num_envs": env.num_envs,
        "started": bool(getattr(env, "_started")),  # noqa: B009
        "arm": {name: getattr(sim, name) for name in ARM_ARRAYS},
        "plant": {name: getattr(sim.plant, name) for name in sim.plant.fields},
        "noise_blocks": getattr(sim, "_blocks"),  # noqa: B009
        "rngs": [None if r is None else _generator_state(r) for r in sim.rngs],
        "episodes": "[" + ",".join(_episode_json(e) for e in sim.episodes) + "]",
        "book": {name: getattr(batch.book, name) for name in BOOK_ARRAYS},
    }
    if isinstance(batch, TaskBatch):
        state["task"] = {name: getattr(batch, name) for name in TASK_ARRAYS}
    else:
        composer = batch.composer
        state["composer"] = {name: getattr(composer, name) for name in COMPOSER_ARRAYS}
        state["base"] = _controller_state(composer.base)
    return state


def set_env_state(env: TrainingEnv, state: dict[str, Any]) -> None:
    """Restore :func:`env_state` into an env built with the same settings.

    Raises:
        ValueError: A state of another number of arms, or of the other kind of env.
    """
    if state["num_envs"] != env.num_envs:
        raise ValueError(f"the state holds {state['num_envs']} arms, the env {env.num_envs}")
    batch = env.batch
    track = isinstance(batch, TaskBatch)
    if track != ("task" in state):
        kinds = ("a residual env", "a Track-task env")
        raise ValueError(f"the state is of {kinds['task' in state]}, the env {kinds[track]}")
    sim = batch.sim
    for name, value in state["arm"].items():
        getattr(sim, name)[...] = value
    sim.restore_plant(state["plant"])
    blocks = state["noise_blocks"]
    sim._blocks = None if blocks is None else np.array(blocks, copy=True)
    sim.rngs = [None if r is None else _generator(r) for r in state["rngs"]]
    sim.episodes = [
        None if e is None else _from_json_dataclass(e) for e in json.loads(state["episodes"])
    ]
    for name, value in state["book"].items():
        getattr(batch.book, name)[...] = value
    if isinstance(batch, TaskBatch):
        for name, value in state["task"].items():
            getattr(batch, name)[...] = value
    else:
        composer = batch.composer
        for name, value in state["composer"].items():
            getattr(composer, name)[...] = value
        _set_controller_state(composer.base, state["base"])
    env._started = bool(state["started"])


# --- the SB3 model ------------------------------------------------------------------------------


def _replay_buffer(model: Any) -> Any:
    return getattr(model, "replay_buffer", None)


def _rows_ahead(model: Any) -> int:
    """Replay-buffer rows the next rollout of an off-policy model may overwrite."""
    freq = getattr(model, "train_freq", None)
    return max(int(getattr(freq, "frequency", 1)), 1)


def model_state(model: Any) -> dict[str, Any]:
    """The SB3 model's training state (references; :meth:`Snapshot.pack` copies them).

    For an off-policy model the replay buffer is described by its position and the rows the
    next rollout may overwrite; :func:`replay_arrays` adds the arrays when writing to disk.
    """
    _, variables = model._get_torch_save_params()
    state: dict[str, Any] = {
        "algo": type(model).__name__,
        "parameters": model.get_parameters(),
        "variables": {name: _getattr_path(model, name) for name in variables},
        "counters": {name: getattr(model, name) for name in MODEL_COUNTERS},
        "last_obs": model._last_obs,
        "last_episode_starts": model._last_episode_starts,
        "last_original_obs": model._last_original_obs,
        "ep_info_buffer": json.dumps(_plain(list(model.ep_info_buffer or []))),
        "ep_success_buffer": json.dumps(_plain(list(model.ep_success_buffer or []))),
        "action_space_rng": _generator_state(model.action_space.np_random),
        "rng": global_rng_state(),
    }
    buffer = _replay_buffer(model)
    if buffer is not None:
        rows = [(buffer.pos + k) % buffer.buffer_size for k in range(_rows_ahead(model))]
        state["replay"] = {
            "pos": int(buffer.pos),
            "full": bool(buffer.full),
            "rows": np.asarray(rows, dtype=np.int64),
            "saved": {name: getattr(buffer, name)[rows] for name in _replay_names(buffer)},
        }
    return state


def _replay_names(buffer: Any) -> list[str]:
    return [n for n in REPLAY_ARRAYS if isinstance(getattr(buffer, n, None), np.ndarray)]


def replay_arrays(model: Any, replay: dict[str, Any]) -> dict[str, np.ndarray]:
    """The replay buffer as it was at the snapshot: the filled rows, overwritten rows put back."""
    buffer = _replay_buffer(model)
    used = buffer.buffer_size if replay["full"] else replay["pos"]
    out = {}
    for name in _replay_names(buffer):
        array = np.array(getattr(buffer, name)[:used], copy=True)
        rows = np.asarray(replay["rows"])
        keep = rows < used
        array[rows[keep]] = np.asarray(replay["saved"][name])[keep]
        out[name] = array
    return out


def set_model_state(model: Any, state: dict[str, Any]) -> None:
    """Restore :func:`model_state` into a model built with the same config and env."""
    import torch

    if state["algo"] != type(model).__name__:
        raise ValueError(f"the state is of {state['algo']}, the model is {type(model).__name__}")
    model.set_parameters(state["parameters"], exact_match=True, device="cpu")
    with torch.no_grad():
        for name, value in state["variables"].items():
            _getattr_path(model, name).copy_(value)
    for name, value in state["counters"].items():
        setattr(model, name, value)
    model._last_obs = state["last_obs"]
    model._last_episode_starts = state["last_episode_starts"]
    model._last_original_obs = state["last_original_obs"]
    window = model._stats_window_size
    model.ep_info_buffer = deque(json.loads(state["ep_info_buffer"]), maxlen=window)
    model.ep_success_buffer = deque(json.loads(state["ep_success_buffer"]), maxlen=window)
    model.action_space._np_random = _generator(state["action_space_rng"])
    replay = state.get("replay")
    if replay is not None:
        buffer = _replay_buffer(model)
        for name, array in replay.get("arrays", {}).items():
            getattr(buffer, name)[: len(array)] = array
        buffer.pos, buffer.full = int(replay["pos"]), bool(replay["full"])
    set_global_rng_state(state["rng"])


def _getattr_path(obj: Any, path: str) -> Any:
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


def _plain(value: Any) -> Any:
    """Turn numpy scalars inside episode-info dicts into python numbers."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def with_replay(snapshot: Snapshot, model: Any) -> Snapshot:
    """``snapshot`` plus the off-policy replay buffer's arrays as they were when it was taken.

    The in-memory snapshot of an off-policy model holds only the buffer's position and the
    rows its next rollout may overwrite; this adds the arrays for writing to disk.
    """
    replay = snapshot.meta.get("model", {}).get("replay")
    if replay is None:
        return snapshot
    tensors = dict(snapshot.tensors)
    arrays = replay_arrays(model, _unpack(replay, tensors))
    packed = _pack(arrays, "s/model/replay/arrays", tensors)
    model_meta = {**snapshot.meta["model"], "replay": {**replay, "arrays": packed}}
    return Snapshot({**snapshot.meta, "model": model_meta}, tensors)
