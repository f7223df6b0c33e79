"""Saved policies: the safe format, the shipped policy, and loading any as a controller.

A policy is trained for one of two tasks (the recipe's ``config.task``): ``residual``, a
residual on top of a base controller (:class:`dzarm.train.residual.ResidualController`), or
``track``, pure RL on ``dzarm/DeadZoneArmTrack-v0`` (:class:`dzarm.train.track.TrackController`);
a recipe written before tasks existed is a residual one.

The project saves a policy as two files: ``<name>.safetensors`` (the SB3 policy network's
``state_dict``, a plain tensor table) and ``<name>.json`` (its recipe: the ``TrainConfig``, the
budget, the validation, and a ``policy`` section with the algorithm, the network settings and
the spaces). Loading rebuilds the network from code and copies the weights in: nothing from
the files is executed, and weights that do not fit the recipe are refused at load.

The files prove themselves. The recipe's ``checksum`` holds the sha256 of the tensors (names,
dtypes, shapes and bytes, :func:`dzarm.train.checksum.tensors_sha256`) and that digest bound to
the recipe's ``config`` and ``policy`` sections (what the weights mean: task, algo, base, hold,
alpha, error_scale, net_arch, spaces...). Loading refuses, each in one line: weights whose
digest differs (a damaged or swapped file), a recipe whose bound sections changed since the
weights were saved (an edited ``alpha`` or ``hold``), a recipe without a checksum (add one with
:func:`seal_policy`), and weights that are not finite or exceed :data:`MAX_ABS_WEIGHT`.

A full Stable-Baselines3 ``.zip`` (``model.save``) stores objects with pickle, and loading it
runs code from the file. It is loaded only with explicit trust: ``trust_pickle=True`` or
inside :func:`trusting_pickle` (what ``dzarm eval --trust-pickle`` wraps around a run).
"""

from __future__ import annotations

import json
import sys
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from dzarm.controllers.base import control_period_argument
from dzarm.controllers.mlp import MlpActor
from dzarm.envs.params import DEFAULT_CONTROL_PERIOD
from dzarm.eval.files import atomic_path, write_text
from dzarm.eval.metrics import nan_to_none
from dzarm.train.actor import actor_from_tensors, mlp_policy_shapes
from dzarm.train.checksum import ALGORITHM, as_array, bound_sha256, tensors_sha256
from dzarm.train.residual import ERROR_SCALE, ResidualConfig, ResidualController
from dzarm.train.track import TrackController

SHIPPED_POLICY = "residual.safetensors"
"""The pretrained residual policy in :mod:`dzarm.train.policies`; its recipe is beside it."""
SHIPPED_ADZI_POLICY = "residual-adzi.safetensors"
"""The pretrained residual on ``hinf+adzi``, beside :data:`SHIPPED_POLICY`."""
WEIGHTS_SUFFIX = ".safetensors"
POLICY_FORMAT = "dzarm-residual-policy"
POLICY_FORMAT_VERSION = 1
POLICY_KWARGS = ("net_arch", "log_std_init")
"""The only network settings a recipe may pass to the policy class (JSON values)."""
TASKS = ("residual", "track")
"""The tasks a policy can be trained for (``TrainConfig.task``)."""
ENV_OF = {"residual": "the residual env", "track": "dzarm/DeadZoneArmTrack-v0"}
BOUND_SECTIONS = ("config", "policy")
"""The recipe sections the checksum binds to the weights: they define what the weights mean."""
MAX_ABS_WEIGHT = 1e4
"""The largest magnitude a policy weight may have. The shipped policies' largest is 3.13
(``residual-adzi``'s value head; the actor's stay below 1.2); a critic's bias may approach the
discounted return, at most 1 / (1 - 0.995) = 200 for rewards in [0, 1]. 1e4 leaves 3,000x
headroom while refusing saturating values such as 1e38."""
SEAL_COMMAND = "python -m dzarm.train.policy seal"
"""The command that adds a checksum to a trusted recipe written before checksums."""

_TRUST_PICKLE: ContextVar[bool] = ContextVar("dzarm_trust_pickle", default=False)


@contextmanager
def trusting_pickle(trust: bool = True) -> Iterator[None]:
    """Within this block, :func:`load_residual_controller` may unpickle SB3 ``.zip`` files.

    Only for files from a trusted source: unpickling runs code stored in the file.
    """
    token = _TRUST_PICKLE.set(trust)
    try:
        yield
    finally:
        _TRUST_PICKLE.reset(token)


def pickle_trusted() -> bool:
    """Whether the current context trusts pickled files (see :func:`trusting_pickle`)."""
    return _TRUST_PICKLE.get()


@contextmanager
def shipped_policy(name: str = SHIPPED_POLICY) -> Iterator[Path]:
    """The path of a shipped policy's weights, wherever the package is installed (a real file).

    ``name`` is its file in :mod:`dzarm.train.policies` (:data:`SHIPPED_POLICY` by default).
    """
    with resources.as_file(resources.files("dzarm.train.policies") / name) as path:
        yield path


def algorithm_class(name: str) -> Any:
    """The Stable-Baselines3 class of algorithm ``name`` (ppo, sac or td3)."""
    import stable_baselines3 as sb3

    return {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3}[name]


def policy_kwargs(algo: str, net_arch: Any, log_std_init: float) -> dict[str, Any]:
    """The ``policy_kwargs`` of ``MlpPolicy`` for ``algo``: training and loading share them."""
    kwargs: dict[str, Any] = {"net_arch": [int(n) for n in net_arch]}
    if algo == "ppo":
        kwargs["log_std_init"] = float(log_std_init)
    return kwargs


def recipe_path(model_path: str | Path) -> Path:
    """The JSON recipe stored next to a policy: ``<name>.json`` beside ``<name>.safetensors``."""
    return Path(model_path).with_suffix(".json")


def _zero_schedule(_: float) -> float:
    return 0.0


def task_spaces(task: str) -> tuple[Any, Any]:
    """The agent's (observation, action) spaces of ``task`` (residual or track)."""
    if task == "track":
        from dzarm.envs.task import task_spaces as track_spaces

        return track_spaces()
    if task != "residual":
        raise ValueError(f"unknown task {task!r}; valid: {', '.join(TASKS)}")
    from dzarm.train.residual_env import agent_spaces

    return agent_spaces()


def recipe_task(recipe: dict[str, Any], source: str = "recipe") -> str:
    """The task a recipe's policy was trained for (``residual`` for recipes older than tasks)."""
    task = recipe.get("config", {}).get("task", "residual")
    if task not in TASKS:
        raise ValueError(f"{source}: unknown task {task!r}; valid: {', '.join(TASKS)}")
    return str(task)


def policy_section(algo: str, kwargs: dict[str, Any], task: str = "residual") -> dict[str, Any]:
    """The recipe's ``policy`` section: how to rebuild the network the weights belong to."""
    obs_space, action_space = task_spaces(task)
    cls = algorithm_class(algo).policy_aliases["MlpPolicy"]
    return {
        "format": POLICY_FORMAT,
        "version": POLICY_FORMAT_VERSION,
        "algo": algo,
        "task": task,
        "class": cls.__name__,
        "policy_kwargs": kwargs,
        "observation_shape": list(obs_space.shape),
        "action_shape": list(action_space.shape),
        "dtype": "float32",
    }


def policy_checksum(weights: dict[str, Any], recipe: dict[str, Any]) -> dict[str, str]:
    """The recipe's ``checksum`` of ``weights``: their sha256, and it bound to the sections.

    The sections are the recipe's :data:`BOUND_SECTIONS`, as they read back from its JSON file.
    """
    tensors = tensors_sha256(weights)
    bound = {name: recipe.get(name) for name in BOUND_SECTIONS}
    return {"algorithm": ALGORITHM, "tensors": tensors, "recipe": bound_sha256(tensors, bound)}


def _write_recipe(path: Path, recipe: dict[str, Any], weights: dict[str, Any]) -> None:
    """Write ``recipe`` beside the weights ``path``, with its checksum of ``weights``."""
    doc = json.loads(json.dumps(nan_to_none(recipe)))  # hashed as it will read back
    doc["checksum"] = policy_checksum(weights, doc)
    write_text(recipe_path(path), json.dumps(doc, indent=2) + "\n")


def save_policy(policy: Any, path: str | Path, recipe: dict[str, Any]) -> Path:
    """Write the SB3 ``policy``'s weights to ``path`` (.safetensors) and ``recipe`` beside it.

    Both files are written atomically; the recipe gets the weights' ``checksum``
    (:func:`policy_checksum`). ``recipe`` must hold a ``policy`` section (:func:`policy_section`).
    """
    from safetensors.torch import save_file

    path = Path(path)
    if path.suffix != WEIGHTS_SUFFIX:
        raise ValueError(f"policy weights are saved as {WEIGHTS_SUFFIX}, got {path.name!r}")
    tensors = {k: v.detach().cpu().clone().contiguous() for k, v in policy.state_dict().items()}
    with atomic_path(path) as temp:
        save_file(tensors, str(temp), metadata={"format": POLICY_FORMAT})
    _write_recipe(path, recipe, tensors)
    return path


def check_weights(weights: dict[str, Any], source: str) -> None:
    """Refuse weights that are not finite or exceed :data:`MAX_ABS_WEIGHT` in magnitude.

    ``weights`` maps names to torch tensors or numpy arrays.

    Raises:
        ValueError: One line naming the first offending tensor (in name order).
    """
    for name in sorted(weights):
        values = as_array(weights[name])
        if not np.issubdtype(values.dtype, np.floating) or values.size == 0:
            continue
        bad = int((~np.isfinite(values)).sum())
        if bad:
            raise ValueError(
                f"{source}: {name} holds {bad} non-finite value(s) (NaN or inf); "
                "a policy's weights must be finite"
            )
        peak = float(np.abs(values).max())
        if peak > MAX_ABS_WEIGHT:
            raise ValueError(
                f"{source}: {name} holds a weight of magnitude {peak:.3g}; a policy's "
                f"weights must lie within +-{MAX_ABS_WEIGHT:g}"
            )


def verify_checksum(path: Path, recipe: dict[str, Any], weights: dict[str, Any]) -> None:
    """Check the recipe's ``checksum`` against ``weights`` and the recipe's bound sections.

    Raises:
        ValueError: One line: no checksum (and how to add one), another algorithm, weights
            that are not the ones hashed, or a recipe edited since the weights were saved.
    """
    source = recipe_path(path)
    stored = recipe.get("checksum")
    if stored is None:
        raise ValueError(
            f"{source}: no checksum, so nothing proves the weights are the ones it "
            f"describes; if you trust both files, add one with `{SEAL_COMMAND} "
            f"{path}`"
        )
    if not isinstance(stored, dict) or stored.get("algorithm") != ALGORITHM:
        raise ValueError(
            f"{source}: the checksum is not a {ALGORITHM} checksum section "
            "(algorithm, tensors, recipe)"
        )
    expected = policy_checksum(weights, recipe)
    if stored.get("tensors") != expected["tensors"]:
        raise ValueError(
            f"{path}: the weights' sha256 differs from the recipe's checksum: the "
            "file is damaged or not the one its recipe was written for"
        )
    if stored.get("recipe") != expected["recipe"]:
        raise ValueError(
            f"{source}: the recipe no longer matches the weights: its "
            f"{' or '.join(BOUND_SECTIONS)} section changed after they were saved "
            "(task, base, hold, alpha, ... define what the weights mean)"
        )


def command_line() -> str | None:
    """The ``dzarm`` command of this process, for recipes (None when not run as ``dzarm``)."""
    return "dzarm " + " ".join(sys.argv[1:]) if Path(sys.argv[0]).name == "dzarm" else None


def _read_recipe(path: Path) -> dict[str, Any]:
    recipe = recipe_path(path)
    if not recipe.is_file():
        raise ValueError(f"no recipe {recipe.name} beside {path}; it is written with the model")
    try:
        doc = json.loads(recipe.read_text())
        doc["config"]["algo"]
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{recipe}: not a policy recipe ({exc})") from None
    return dict(doc)


def build_policy(section: dict[str, Any], source: str = "recipe", task: str = "residual") -> Any:
    """The untrained SB3 policy network a recipe's ``policy`` section describes (eval mode).

    Raises:
        ValueError: If the section is not this format, or its spaces are not ``task``'s.
    """
    algo, kwargs = _checked_section(section, source, task)
    obs_space, action_space = task_spaces(task)
    cls = algorithm_class(algo).policy_aliases["MlpPolicy"]
    policy = cls(obs_space, action_space, _zero_schedule, **kwargs)
    policy.set_training_mode(False)
    return policy


def _checked_section(section: dict[str, Any], source: str, task: str) -> tuple[str, dict[str, Any]]:
    """The algorithm and ``policy_kwargs`` of a recipe's ``policy`` section, checked."""
    if section.get("format") != POLICY_FORMAT or section.get("version") != POLICY_FORMAT_VERSION:
        raise ValueError(f"{source}: no version-{POLICY_FORMAT_VERSION} 'policy' section")
    algo = section.get("algo")
    if algo not in ("ppo", "sac", "td3"):
        raise ValueError(f"{source}: unknown algo {algo!r}; valid: ppo, sac, td3")
    if section.get("task", task) != task:
        raise ValueError(
            f"{source}: the policy section is of task {section.get('task')!r}, the "
            f"config of task {task!r}"
        )
    obs_space, action_space = task_spaces(task)
    for what, space in (("observation_shape", obs_space), ("action_shape", action_space)):
        if list(section.get(what, [])) != list(space.shape):
            raise ValueError(
                f"{source}: {what} {section.get(what)} does not match "
                f"{ENV_OF[task]}'s {list(space.shape)}"
            )
    kwargs = dict(section.get("policy_kwargs", {}))
    if set(kwargs) - set(POLICY_KWARGS):
        raise ValueError(
            f"{source}: unknown policy_kwargs {sorted(set(kwargs) - set(POLICY_KWARGS))}"
        )
    return algo, policy_kwargs(algo, kwargs.get("net_arch", ()), kwargs.get("log_std_init", 0.0))


def _check_weights(
    path: Path, expected: dict[str, tuple[tuple[int, ...], str]], weights: dict[str, Any]
) -> None:
    """Refuse ``weights`` whose names, shapes or dtypes (by name) differ from ``expected``."""
    found = {k: (tuple(v.shape), str(v.dtype).removeprefix("torch.")) for k, v in weights.items()}
    problems = [f"missing {k}" for k in expected if k not in found]
    problems += [f"unexpected {k}" for k in found if k not in expected]
    for k, (shape, dtype) in expected.items():
        if k in found and found[k] != (shape, dtype):
            problems.append(f"{k}: {found[k][0]} {found[k][1]}, expected {shape} {dtype}")
    if problems:
        shown = "; ".join(problems[:3]) + (
            f"; and {len(problems) - 3} more" if len(problems) > 3 else ""
        )
        raise ValueError(f"{path}: weights do not match the recipe's network ({shown})")


def load_policy(path: str | Path) -> tuple[Any, dict[str, Any]]:
    """Load safe-format weights and their recipe; returns ``(policy, recipe)``. Runs no pickle.

    Raises:
        ValueError: Missing files, a recipe without ``policy`` section, weights whose names,
            shapes or dtypes differ from the network the recipe describes, weights that are
            not finite or too large (:func:`check_weights`), or a checksum that is missing or
            does not match (:func:`verify_checksum`).
    """
    import torch

    path = Path(path)
    policy, recipe, weights = _checked_weights(path)
    verify_checksum(path, recipe, weights)
    with torch.no_grad():
        policy.load_state_dict(weights, strict=True)
    return policy, recipe


def _read_tensors(path: Path, load_file: Any) -> dict[str, Any]:
    """The tensor table of the weights file ``path``, read by safetensors' ``load_file``.

    Raises:
        ValueError: One line, for a file safetensors cannot read.
    """
    try:
        return dict(load_file(str(path)))
    except Exception as exc:  # safetensors raises its own error types
        raise ValueError(f"{path}: unreadable policy weights ({exc})") from None


def _checked_weights(path: Path) -> tuple[Any, dict[str, Any], dict[str, Any]]:
    """The untrained network, the recipe and the weights, checked to fit and to be sane."""
    from safetensors.torch import load_file

    recipe = _read_recipe(path)
    source = str(recipe_path(path))
    policy = build_policy(recipe.get("policy", {}), source, recipe_task(recipe, source))
    weights = _read_tensors(path, load_file)
    expected = {
        k: (tuple(v.shape), str(v.dtype).removeprefix("torch."))
        for k, v in policy.state_dict().items()
    }
    _check_weights(path, expected, weights)
    check_weights(weights, str(path))
    return policy, recipe, weights


def seal_policy(path: str | Path) -> Path:
    """Add the ``checksum`` to the recipe of a policy written before checksums (trusted files).

    The weights are checked as at load (they fit the recipe's network, finite, bounded); the
    recipe is rewritten with its checksum, the weights are not touched.

    Raises:
        ValueError: Weights that would be refused at load, or a recipe that has a checksum.
    """
    path = Path(path)
    _, recipe, weights = _checked_weights(path)
    if "checksum" in recipe:
        raise ValueError(f"{recipe_path(path)} already has a checksum; it is never replaced")
    _write_recipe(path, recipe, weights)
    return recipe_path(path)


def load_actor(path: str | Path) -> tuple[MlpActor, dict[str, Any]]:
    """Load safe-format weights as the float64 kernel's actor, and their recipe; no torch.

    What the controllers evaluate (:mod:`dzarm.controllers.mlp`): the same checks as
    :func:`load_policy`, against the tensors SB3's network of the recipe has
    (:func:`dzarm.train.actor.mlp_policy_shapes`), without importing torch or SB3.

    Raises:
        ValueError: As :func:`load_policy`.
    """
    from safetensors.numpy import load_file

    path = Path(path)
    recipe = _read_recipe(path)
    source = str(recipe_path(path))
    task = recipe_task(recipe, source)
    algo, kwargs = _checked_section(recipe.get("policy", {}), source, task)
    obs_space, action_space = task_spaces(task)
    weights = _read_tensors(path, load_file)
    shapes = mlp_policy_shapes(algo, kwargs["net_arch"], obs_space.shape[0], action_space.shape[0])
    _check_weights(path, {k: (shape, "float32") for k, shape in shapes.items()}, weights)
    check_weights(weights, str(path))
    verify_checksum(path, recipe, weights)
    return actor_from_tensors(algo, weights, action_space.low, action_space.high), recipe


def _load_sb3_zip(path: Path, algo: str, task: str = "residual") -> Any:
    """Unpickle an SB3 ``.zip`` (trusted callers only); check its spaces and its weights.

    The recipe beside a zip has no checksum (SB3 writes the zip), but its weights must be
    finite and bounded (:func:`check_weights`) like those of the safe format.
    """
    model = algorithm_class(algo).load(path, device="cpu")
    check_weights(model.policy.state_dict(), str(path))
    obs_space, action_space = task_spaces(task)
    if (
        model.observation_space.shape != obs_space.shape
        or model.action_space.shape != action_space.shape
    ):
        raise ValueError(
            f"{path}: spaces {model.observation_space.shape} -> {model.action_space.shape} do "
            f"not match {ENV_OF[task]}'s {obs_space.shape} -> {action_space.shape}"
        )
    return model


def _load_any(path: Path, want: str, trust_pickle: bool) -> tuple[Any, dict[str, Any]]:
    """The policy and recipe at ``path`` of task ``want``.

    A safetensors file's kernel actor (:func:`load_actor`, no torch), or a trusted SB3 zip's
    model.
    """
    spec = {"residual": "residual:PATH", "track": "track:PATH"}
    if not path.is_file():
        raise ValueError(f"no {want} policy at {path}; train one with `dzarm train --task {want}`")
    packed = zipfile.is_zipfile(path)
    if packed and not (trust_pickle or pickle_trusted()):
        raise ValueError(
            f"{path} is a Stable-Baselines3 zip: loading it unpickles, and so runs, code "
            "stored in the file; refused. Use the project's .safetensors policies, or pass "
            "--trust-pickle (trust_pickle=True) only for a file from a source you trust"
        )
    recipe = _read_recipe(path)
    task = recipe_task(recipe, str(recipe_path(path)))
    if task != want:
        raise ValueError(
            f"{path} is a {task} policy (its recipe's task); evaluate it as "
            f"{spec[task]}, not {spec[want]}"
        )
    if packed:
        return _load_sb3_zip(path, recipe["config"]["algo"], task), recipe
    return load_actor(path)


def load_residual_controller(
    model_path: str | Path,
    control_period: float = DEFAULT_CONTROL_PERIOD,
    name: str = "residual",
    trust_pickle: bool = False,
    *,
    dt: float | None = None,
) -> ResidualController:
    """Load a saved residual policy and the residual settings it was trained with.

    Args:
        model_path: The policy weights ``.safetensors`` with its recipe ``.json`` beside it; or
            a full SB3 ``.zip`` (with its recipe), which needs trust.
        control_period: Control period [s].
        name: The controller's display name.
        trust_pickle: Allow unpickling an SB3 ``.zip`` (runs code from the file); also
            allowed inside :func:`trusting_pickle`.
        dt: The deprecated name of ``control_period``.

    Raises:
        ValueError: A missing file or recipe, an untrusted SB3 zip, or weights that do not
            match the recipe.
    """
    control_period = control_period_argument(control_period, dt, "load_residual_controller")
    policy, recipe = _load_any(Path(model_path), "residual", trust_pickle)
    config = recipe["config"]
    residual = ResidualConfig(
        base=config["base"],
        hold=config["hold"],
        alpha=tuple(config["alpha"]),
        error_scale=config.get("error_scale", ERROR_SCALE),  # recipes before it: 1 mrad
    )
    return ResidualController(policy, residual, control_period=control_period, name=name)


def load_track_controller(
    model_path: str | Path,
    control_period: float = DEFAULT_CONTROL_PERIOD,
    name: str = "track",
    trust_pickle: bool = False,
    *,
    dt: float | None = None,
) -> TrackController:
    """Load a saved Track-task policy (``--task track``) as a controller, with its hold.

    Args:
        model_path: The policy weights ``.safetensors`` with its recipe ``.json`` beside it; or
            a full SB3 ``.zip`` (with its recipe), which needs trust.
        control_period: Control period [s].
        name: The controller's display name.
        trust_pickle: Allow unpickling an SB3 ``.zip`` (as :func:`load_residual_controller`).
        dt: The deprecated name of ``control_period``.

    Raises:
        ValueError: A missing file or recipe, a residual policy, an untrusted SB3 zip, or
            weights that do not match the recipe.
    """
    control_period = control_period_argument(control_period, dt, "load_track_controller")
    policy, recipe = _load_any(Path(model_path), "track", trust_pickle)
    return TrackController(
        policy, hold=int(recipe["config"]["hold"]), control_period=control_period, name=name
    )


def load_controller(
    model_path: str | Path,
    control_period: float = DEFAULT_CONTROL_PERIOD,
    name: str | None = None,
    trust_pickle: bool = False,
    *,
    dt: float | None = None,
) -> ResidualController | TrackController:
    """Load a saved policy as the controller of the task its recipe names (residual or track)."""
    control_period = control_period_argument(control_period, dt, "load_controller")
    path = Path(model_path)
    if not path.is_file():
        raise ValueError(f"no policy at {path}; train one with `dzarm train`")
    task = recipe_task(_read_recipe(path), str(recipe_path(path)))
    if task == "track":
        return load_track_controller(path, control_period, name or "track", trust_pickle)
    return load_residual_controller(path, control_period, name or "residual", trust_pickle)


def main(argv: list[str] | None = None) -> int:
    """``python -m dzarm.train.policy seal PATH.safetensors ...``: see :func:`seal_policy`."""
    import argparse

    parser = argparse.ArgumentParser(
        prog=SEAL_COMMAND.removesuffix(" seal"),
        description="Add the checksum to the recipes of trusted policies written before "
        "checksums (the weights are checked as at load, and not changed).",
    )
    commands = parser.add_subparsers(dest="command", required=True)
    seal = commands.add_parser("seal", help="add the checksum to PATH's recipe (PATH.json)")
    seal.add_argument("paths", nargs="+", metavar="PATH", help="policy weights (.safetensors)")
    args = parser.parse_args(argv)
    for path in args.paths:
        try:
            print(f"wrote {seal_policy(path)}")
        except ValueError as exc:
            print(f"{parser.prog} seal: error: {exc}", file=sys.stderr)
            return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
