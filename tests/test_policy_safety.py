"""Safe model loading: the project's policies load without unpickling; SB3 zips need trust.

The shipped policy is ``train/policies/residual.safetensors`` plus its recipe; it was converted
from the SB3 ``residual.zip`` kept in the source tree (not in the wheel), and the rebuilt
network's deterministic actions equal the SB3 model's bit for bit.
"""

from __future__ import annotations

import base64
import contextvars
import hashlib
import json
import pickle
import shutil
import tomllib
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

import dzarm.train  # noqa: F401  (registers the controller "residual")
from dzarm.controllers import make_controller, parse_spec
from dzarm.eval.harness import run_batch
from dzarm.train.policy import (
    MAX_ABS_WEIGHT,
    SHIPPED_ADZI_POLICY,
    SHIPPED_POLICY,
    load_policy,
    load_residual_controller,
    pickle_trusted,
    policy_checksum,
    save_policy,
    seal_policy,
    shipped_policy,
    trusting_pickle,
)
from dzarm.train.policy import main as policy_main
from dzarm.train.residual import AGENT_OBS_DIM, OBS_CLIP, ResidualController

ROOT = Path(__file__).resolve().parent.parent
SB3_ORIGINAL = ROOT / "train" / "policies" / "residual.zip"
"""The SB3 file the shipped weights were converted from (source tree only)."""


class Payload:
    """Unpickling this creates ``marker``: a stand-in for arbitrary code in a pickle."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, tuple[str, str]]:
        return open, (str(self.marker), "w")


def _malicious_zip(folder: Path, marker: Path) -> Path:
    """An SB3-style zip whose ``data`` holds a ``:serialized:`` pickle, with a recipe beside."""
    path = folder / "evil.zip"
    payload = base64.b64encode(pickle.dumps(Payload(marker))).decode()
    data = {"policy_class": {":type:": "<class 'abc.ABCMeta'>", ":serialized:": payload}}
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("data", json.dumps(data))
        z.writestr("_stable_baselines3_version", "2.9.2")
    with shipped_policy() as shipped:
        shutil.copy(shipped.with_suffix(".json"), path.with_suffix(".json"))
    return path


def _forbid_unpickling(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make every way SB3 and torch unpickle a model file fail loudly."""

    def refuse(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("something tried to unpickle a model file")

    import cloudpickle
    import stable_baselines3.common.base_class as base_class
    import stable_baselines3.common.save_util as save_util

    for module, name in (
        (cloudpickle, "loads"),
        (cloudpickle, "load"),
        (torch, "load"),
        (save_util, "load_from_zip_file"),
        (base_class, "load_from_zip_file"),
        (save_util, "json_to_data"),
    ):
        monkeypatch.setattr(module, name, refuse)


def _observations(n: int = 4096) -> np.ndarray:
    """Agent observations: random ones in the clip box plus those of a real episode."""
    rng = np.random.default_rng(0)
    random_obs = rng.uniform(-OBS_CLIP, OBS_CLIP, (n, AGENT_OBS_DIM))
    small = rng.normal(0.0, 1.0, (n, AGENT_OBS_DIM))
    return np.concatenate([random_obs, small, np.zeros((1, AGENT_OBS_DIM))])


# --- the shipped policy ------------------------------------------------------------------------


def test_shipped_policy_is_the_safe_format_and_the_wheel_carries_no_zip() -> None:
    assert SHIPPED_POLICY == "residual.safetensors"
    with shipped_policy() as path:
        assert path.suffix == ".safetensors" and not zipfile.is_zipfile(path)
        recipe = json.loads(path.with_suffix(".json").read_text())
    assert recipe["policy"]["algo"] == "ppo" and recipe["policy"]["class"] == "ActorCriticPolicy"
    assert recipe["policy"]["observation_shape"] == [AGENT_OBS_DIM]
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    globs = pyproject["tool"]["setuptools"]["package-data"]["dzarm.train.policies"]
    assert "*.safetensors" in globs and not any(g.endswith(".zip") for g in globs)
    assert any(d.startswith("safetensors") for d in pyproject["project"]["dependencies"])


def test_shipped_policy_loads_and_runs_without_unpickling(monkeypatch: pytest.MonkeyPatch) -> None:
    _forbid_unpickling(monkeypatch)
    controller = make_controller("residual")
    assert isinstance(controller, ResidualController)
    (result,) = run_batch([controller], "paper", [0], seconds=2.5)
    assert not result.metrics.diverged


def test_the_residual_on_the_adaptive_inverse_ships_its_recipe_and_loads_safely(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """``residual-adzi``: weights and recipe of seed 0 of sweeps/residual-adzi-hold5-small.toml."""
    _forbid_unpickling(monkeypatch)
    with shipped_policy(SHIPPED_ADZI_POLICY) as path:
        assert path.suffix == ".safetensors" and not zipfile.is_zipfile(path)
        recipe = json.loads(path.with_suffix(".json").read_text())
    config = recipe["config"]
    manifest = tomllib.loads((ROOT / "sweeps" / "residual-adzi-hold5-small.toml").read_text())
    for key, value in manifest["train"].items():  # the manifest's recipe, seed 0 of its grid
        assert config[key] == value, key
    assert (config["seed"], config["alpha"]) == (0, [1.0, 0.25])
    controller = make_controller("residual-adzi")
    assert isinstance(controller, ResidualController) and controller.name == "residual-adzi"
    assert (controller.config.base, controller.config.hold) == ("hinf+adzi", 5)
    assert controller.config.alpha == (1.0, 0.25)
    (result,) = run_batch([controller], "paper", [0], seconds=2.5)
    assert not result.metrics.diverged


@pytest.mark.skipif(not SB3_ORIGINAL.is_file(), reason="the SB3 original is in the source tree")
def test_converted_policy_acts_like_the_sb3_original_bit_for_bit() -> None:
    import stable_baselines3 as sb3

    original = sb3.PPO.load(SB3_ORIGINAL, device="cpu")  # our own file: trusted
    with shipped_policy() as path:
        policy, recipe = load_policy(path)
        weights = load_file(str(path))
    for key, value in original.policy.state_dict().items():
        assert torch.equal(weights[key], value), key
    obs = _observations()
    expected, _ = original.predict(obs, deterministic=True)
    actual, _ = policy.predict(obs, deterministic=True)
    # The network's float32 actions, clipped to the action space: the original's float64 space
    # (residual env v0) upcasts them, exactly; the float32 space of v1 keeps them.
    assert (actual.dtype, expected.dtype) == (np.float32, np.float64)
    assert np.array_equal(actual, expected)
    assert recipe["converted_from"]["file"] == "residual.zip"
    # And in closed loop, through the controller, against the trusted SB3 zip.
    trusted = load_residual_controller(SB3_ORIGINAL, trust_pickle=True, name="residual-sb3")
    a, b = run_batch([trusted, make_controller("residual")], "paper", [0], seconds=2.5)
    np.testing.assert_array_equal(a.torque, b.torque)
    np.testing.assert_array_equal(a.theta, b.theta)


# --- SB3 zips: explicit trust only -----------------------------------------------------------


def test_sb3_zip_with_a_malicious_payload_is_refused_and_nothing_runs(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    evil = _malicious_zip(tmp_path, marker)
    with pytest.raises(ValueError, match=r"Stable-Baselines3 zip.*trust-pickle") as info:
        load_residual_controller(evil)
    assert "\n" not in str(info.value)
    with pytest.raises(ValueError, match="Stable-Baselines3 zip"):
        make_controller(f"residual:{evil}")
    renamed = tmp_path / "renamed.safetensors"  # the content decides, not the name
    shutil.copy(evil, renamed)
    shutil.copy(evil.with_suffix(".json"), renamed.with_suffix(".json"))
    with pytest.raises(ValueError, match="Stable-Baselines3 zip"):
        load_residual_controller(renamed)
    assert not marker.exists()


def test_the_same_zip_with_trust_runs_its_payload(tmp_path: Path) -> None:
    """What --trust-pickle means: the file's pickled code runs (here: it creates a file)."""
    marker = tmp_path / "pwned"
    evil = _malicious_zip(tmp_path, marker)
    with trusting_pickle(), pytest.raises(Exception):  # noqa: B017  (SB3 fails after unpickling)
        load_residual_controller(evil)
    assert marker.exists()


def test_trusting_pickle_is_a_scoped_context_variable() -> None:
    assert pickle_trusted() is False
    with trusting_pickle():
        assert pickle_trusted() is True
        assert contextvars.Context().run(pickle_trusted) is False  # other contexts untouched
        with trusting_pickle(False):
            assert pickle_trusted() is False
        assert pickle_trusted() is True
    assert pickle_trusted() is False
    with pytest.raises(RuntimeError), trusting_pickle():
        raise RuntimeError
    assert pickle_trusted() is False


@pytest.mark.skipif(not SB3_ORIGINAL.is_file(), reason="the SB3 original is in the source tree")
def test_trusted_sb3_zip_loads_by_argument_or_context(tmp_path: Path) -> None:
    copy = tmp_path / "model.zip"
    shutil.copy(SB3_ORIGINAL, copy)
    with shipped_policy() as shipped:
        shutil.copy(shipped.with_suffix(".json"), copy.with_suffix(".json"))
    with pytest.raises(ValueError, match="trust"):
        make_controller(f"residual:{copy}")
    assert isinstance(load_residual_controller(copy, trust_pickle=True), ResidualController)
    with trusting_pickle():
        assert isinstance(make_controller(f"residual:{copy}"), ResidualController)


# --- weights that do not fit the recipe ----------------------------------------------------------


def _copy_shipped(folder: Path) -> Path:
    with shipped_policy() as shipped:
        target = folder / "policy.safetensors"
        shutil.copy(shipped, target)
        shutil.copy(shipped.with_suffix(".json"), target.with_suffix(".json"))
    return target


def _edit_recipe(path: Path, edit: Any) -> None:
    recipe_file = path.with_suffix(".json")
    recipe = json.loads(recipe_file.read_text())
    edit(recipe)
    recipe_file.write_text(json.dumps(recipe))


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ("net_arch", "do not match the recipe's network"),
        ("drop_key", "missing"),
        ("float64", "float64"),
        ("observation_shape", "observation_shape"),
        ("no_policy_section", "'policy' section"),
    ],
)
def test_weights_that_do_not_match_the_recipe_are_refused_at_load(
    tmp_path: Path, change: str, match: str
) -> None:
    path = _copy_shipped(tmp_path)
    weights = load_file(str(path))
    if change == "net_arch":
        _edit_recipe(path, lambda r: r["policy"]["policy_kwargs"].update(net_arch=[32, 32]))
    elif change == "drop_key":
        weights.pop(sorted(weights)[0])
        save_file(weights, str(path))
    elif change == "float64":
        save_file({k: v.double() for k, v in weights.items()}, str(path))
    elif change == "observation_shape":
        _edit_recipe(path, lambda r: r["policy"].update(observation_shape=[15]))
    else:
        _edit_recipe(path, lambda r: r.pop("policy"))
    with pytest.raises(ValueError, match=match) as info:
        load_residual_controller(path)  # refused here, not at the first act
    assert "\n" not in str(info.value)


def test_a_truncated_weights_file_is_a_clear_error(tmp_path: Path) -> None:
    path = _copy_shipped(tmp_path)
    path.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(ValueError, match="unreadable policy weights"):
        load_residual_controller(path)


def test_residual_spec_names_the_weights_file(tmp_path: Path) -> None:
    path = _copy_shipped(tmp_path)
    assert parse_spec(f"residual:{path}") == ("residual", str(path))
    controller = make_controller(f"residual:{path}")
    assert controller.name == f"residual:{path}"
    with pytest.raises(ValueError, match=r"names the weights, not the recipe.*\.safetensors"):
        parse_spec(f"residual:{path.with_suffix('.json')}")
    path.with_suffix(".json").unlink()
    with pytest.raises(ValueError, match="no recipe"):
        parse_spec(f"residual:{path}")


def test_cli_refuses_the_pickle_zip_in_one_line_and_runs_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Through ``dzarm eval``: without --trust-pickle the payload never runs, nor the eval."""
    from dzarm.train.cli import main

    marker = tmp_path / "pwned"
    evil = _malicious_zip(tmp_path, marker)
    out = tmp_path / "out"
    assert main(["eval", "--controllers", f"residual:{evil}", "--out", str(out)]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and "trust-pickle" in err[0], err
    assert not marker.exists() and not (out / "results.json").exists()
    # With the flag the file's code does run (SB3 then fails on the fake model): one line too.
    assert (
        main(["eval", "--controllers", f"residual:{evil}", "--out", str(out), "--trust-pickle"])
        == 2
    )
    assert marker.exists()


# --- policy files that prove themselves --------------------------------------------------------


def _reseal(path: Path, weights: dict[str, torch.Tensor]) -> None:
    """Save ``weights`` at ``path`` with a recipe checksum that matches them (as training would)."""
    save_file(weights, str(path))
    _edit_recipe(path, lambda r: r.update(checksum=policy_checksum(weights, r)))


def test_the_shipped_recipes_carry_the_documented_checksum_of_their_weights() -> None:
    """sha256 over (sorted names) the header ["name","dtype",[shape]] then the bytes; then
    sha256(tensor digest hex + canonical JSON of {config, policy}): train/policies/README.md."""
    for name in (SHIPPED_POLICY, SHIPPED_ADZI_POLICY):
        with shipped_policy(name) as path:
            weights = load_file(str(path))
            recipe = json.loads(path.with_suffix(".json").read_text())
        digest = hashlib.sha256()
        for key in sorted(weights):
            tensor = weights[key]
            header = [key, str(tensor.dtype).removeprefix("torch."), list(tensor.shape)]
            digest.update(json.dumps(header, separators=(",", ":")).encode())
            digest.update(tensor.numpy().tobytes())
        sections = {"config": recipe["config"], "policy": recipe["policy"]}
        canonical = json.dumps(sections, sort_keys=True, separators=(",", ":"))
        bound = hashlib.sha256((digest.hexdigest() + canonical).encode()).hexdigest()
        assert recipe["checksum"] == {
            "algorithm": "sha256",
            "tensors": digest.hexdigest(),
            "recipe": bound,
        }, name


def test_a_flipped_byte_in_the_weights_is_refused_in_one_line(tmp_path: Path) -> None:
    path = _copy_shipped(tmp_path)
    data = bytearray(path.read_bytes())
    data[-3] ^= 0x01  # a low mantissa bit of the last weight: still finite, still small
    path.write_bytes(bytes(data))
    assert all(torch.isfinite(w).all() for w in load_file(str(path)).values())
    with pytest.raises(ValueError, match=r"weights' sha256 differs .* damaged") as info:
        load_residual_controller(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


@pytest.mark.parametrize(
    ("section", "field", "value"),
    [
        ("config", "alpha", [400.0, 100.0]),  # x100
        ("config", "hold", 1),
        ("config", "base", "hinf"),
        ("config", "error_scale", 1e-5),
        ("policy", "dtype", "float64"),
        ("policy", "policy_kwargs", {"net_arch": [64, 64], "log_std_init": 0.0}),
    ],
)
def test_a_recipe_edited_after_training_no_longer_matches_its_weights(
    tmp_path: Path, section: str, field: str, value: Any
) -> None:
    path = _copy_shipped(tmp_path)
    _edit_recipe(path, lambda r: r[section].update({field: value}))
    with pytest.raises(ValueError, match="recipe no longer matches the weights") as info:
        load_policy(path)
    assert "\n" not in str(info.value)


def test_the_recipes_free_notes_may_change(tmp_path: Path) -> None:
    """Only config and policy are bound: the command, validation and notes are documentation."""
    path = _copy_shipped(tmp_path)
    _edit_recipe(path, lambda r: r.update(command="dzarm train", validation={"note": "edited"}))
    load_policy(path)


@pytest.mark.parametrize(
    ("damage", "match"),
    [
        ("inf", r"1 non-finite value\(s\) \(NaN or inf\)"),
        ("nan-layer", r"mlp_extractor.policy_net.0.weight holds 896 non-finite"),
        ("1e38", r"magnitude 1e\+38; .* within \+-10000"),
        ("2e4", r"magnitude 2e\+04"),
    ],
)
def test_weights_that_are_not_finite_or_absurd_are_refused_at_load(
    tmp_path: Path, damage: str, match: str
) -> None:
    """Even with a matching checksum (a diverged run saves them so): refused in one line."""
    path = _copy_shipped(tmp_path)
    weights = load_file(str(path))
    layer = weights["mlp_extractor.policy_net.0.weight"]  # 64 x 14
    if damage == "inf":
        layer[3, 4] = float("inf")
    elif damage == "nan-layer":
        layer[:] = float("nan")
    else:
        layer[0, 0] = float(damage)
    _reseal(path, weights)
    with pytest.raises(ValueError, match=match) as info:
        load_residual_controller(path)  # refused here, not mid-evaluation
    assert "\n" not in str(info.value) and str(path) in str(info.value)
    assert MAX_ABS_WEIGHT == 1e4


def test_the_bound_leaves_the_shipped_weights_3000_times_headroom() -> None:
    for name in (SHIPPED_POLICY, SHIPPED_ADZI_POLICY):
        with shipped_policy(name) as path:
            peak = max(float(w.abs().max()) for w in load_file(str(path)).values())
        assert 1.0 < peak < MAX_ABS_WEIGHT / 3000, name


def test_an_all_nan_layer_is_one_line_in_the_cli_and_nothing_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from dzarm.train.cli import main

    path = _copy_shipped(tmp_path)
    weights = load_file(str(path))
    weights["action_net.weight"][:] = float("nan")
    _reseal(path, weights)
    out = tmp_path / "out"
    assert main(["eval", "--controllers", f"residual:{path}", "--out", str(out)]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and "non-finite" in err[0] and "Traceback" not in err[0], err
    assert not (out / "results.json").exists()


def test_a_recipe_without_checksum_is_refused_naming_how_to_seal_it(tmp_path: Path) -> None:
    path = _copy_shipped(tmp_path)
    _edit_recipe(path, lambda r: r.pop("checksum"))
    with pytest.raises(
        ValueError, match=r"no checksum.*`python -m dzarm.train.policy seal "
    ) as info:
        load_residual_controller(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)
    assert policy_main(["seal", str(path)]) == 0  # the command the message names
    load_residual_controller(path)
    with shipped_policy() as shipped:
        assert json.loads(path.with_suffix(".json").read_text()) == json.loads(
            shipped.with_suffix(".json").read_text()
        )
    with pytest.raises(ValueError, match="already has a checksum"):
        seal_policy(path)  # never replaced: it would bless an edited recipe


def test_sealing_checks_the_weights_first(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _copy_shipped(tmp_path)
    weights = load_file(str(path))
    weights["log_std"][:] = float("inf")
    save_file(weights, str(path))
    _edit_recipe(path, lambda r: r.pop("checksum"))
    with pytest.raises(ValueError, match="non-finite"):
        seal_policy(path)
    assert policy_main(["seal", str(path)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("python -m dzarm.train.policy seal: error: ")
    assert "checksum" not in json.loads(path.with_suffix(".json").read_text())


def test_a_checksum_of_another_kind_is_refused_in_one_line(tmp_path: Path) -> None:
    path = _copy_shipped(tmp_path)
    _edit_recipe(path, lambda r: r.update(checksum={"algorithm": "md5", "tensors": "0"}))
    with pytest.raises(ValueError, match="not a sha256 checksum") as info:
        load_policy(path)
    assert "\n" not in str(info.value)


def test_save_policy_writes_the_checksum_load_policy_checks(tmp_path: Path) -> None:
    with shipped_policy() as shipped:
        policy, recipe = load_policy(shipped)
    path = save_policy(policy, tmp_path / "saved.safetensors", {**recipe, "checksum": None})
    loaded, again = load_policy(path)
    assert again["checksum"] == recipe["checksum"]  # same weights, same bound sections
    for key, value in policy.state_dict().items():
        assert torch.equal(loaded.state_dict()[key], value)


@pytest.mark.skipif(not SB3_ORIGINAL.is_file(), reason="the SB3 original is in the source tree")
def test_a_trusted_sb3_zip_with_infinite_weights_is_refused(tmp_path: Path) -> None:
    import stable_baselines3 as sb3

    model = sb3.PPO.load(SB3_ORIGINAL, device="cpu")
    with torch.no_grad():
        model.policy.action_net.bias[0] = float("-inf")
    copy = tmp_path / "model.zip"
    model.save(copy)
    with shipped_policy() as shipped:
        shutil.copy(shipped.with_suffix(".json"), copy.with_suffix(".json"))
    with pytest.raises(ValueError, match=r"action_net.bias holds 1 non-finite") as info:
        load_residual_controller(copy, trust_pickle=True)
    assert "\n" not in str(info.value)
