"""Named presets and YAML overrides (evac.core.confs), and the commands that take --conf/--config."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from evac import cli
from evac.core.confs import ConfigError, from_dict, resolve, to_dict
from evac.localize.localizer import LOCALIZER_CONFS, LocalizerConfig
from evac.mapping.build import BUILD_CONFS, BuildConfig
from evac.mapping.bundle import save_bundle
from evac.mapping.sfm import SfmEngine
from evac.server.config import ServerConfig


def write(tmp_path: Path, text: str, name: str = "overrides.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize("confs", [BUILD_CONFS, LOCALIZER_CONFS], ids=["build", "localizer"])
def test_every_preset_survives_json_and_back(confs):
    assert "default" in confs
    for name, config in confs.items():
        data = json.loads(json.dumps(to_dict(config)))
        assert from_dict(type(config), data) == config, name


def test_presets_differ_from_default_where_documented():
    assert BUILD_CONFS["fast"].pairs.window < BUILD_CONFS["default"].pairs.window
    assert BUILD_CONFS["fast"].triangulation.ba_iterations < BUILD_CONFS["default"].triangulation.ba_iterations
    assert dataclasses.replace(BUILD_CONFS["fast"], pairs=BuildConfig().pairs,
                               triangulation=BuildConfig().triangulation) == BuildConfig()
    assert LOCALIZER_CONFS["effects"] == LocalizerConfig(always_dense=True) != LOCALIZER_CONFS["default"]


def test_configs_are_frozen_and_keyword_only():
    with pytest.raises(TypeError):
        BuildConfig(BuildConfig().orb)  # noqa (positional on purpose)
    with pytest.raises(dataclasses.FrozenInstanceError):
        BuildConfig().fps = 10.0


def test_resolve_merges_nested_overrides_onto_the_preset(tmp_path):
    path = write(tmp_path, "fps: 25\npairs:\n  window: 4\nsfm:\n  engine: incremental\n"
                           "alignment:\n  wall_band: [0.5, 1.8]\n")
    config = resolve(BUILD_CONFS, "fast", path)
    assert config.fps == 25.0 and isinstance(config.fps, float)
    assert config.pairs.window == 4 and config.pairs.retrieved == BUILD_CONFS["fast"].pairs.retrieved
    assert config.triangulation == BUILD_CONFS["fast"].triangulation  # untouched parts keep the preset's
    assert config.sfm.engine is SfmEngine.INCREMENTAL and config.alignment.wall_band == (0.5, 1.8)
    assert resolve(BUILD_CONFS, "fast") is BUILD_CONFS["fast"]
    assert resolve(BUILD_CONFS, "default", write(tmp_path, "", "empty.yaml")) == BuildConfig()


def test_an_optional_nested_config_can_be_set_and_cleared(tmp_path):
    config = resolve(LOCALIZER_CONFS, "default", write(tmp_path, "orb:\n  nfeatures: 2000\nvote: null\n"))
    assert config.orb.nfeatures == 2000 and config.orb.fast_threshold == 12 and config.vote is None
    assert config.dense_pnp == LocalizerConfig().dense_pnp  # a default_factory field keeps its value


def test_a_dump_is_itself_an_override_file(tmp_path):
    dump = write(tmp_path, json.dumps(to_dict(BUILD_CONFS["fast"])), "build.json")
    assert resolve(BUILD_CONFS, "default", dump) == BUILD_CONFS["fast"]


@pytest.mark.parametrize("text, message", [
    ("pairs:\n  windw: 3\n", "unknown key pairs.windw in PairConfig; valid keys: window, retrieved"),
    ("colour: red\n", "unknown key colour in BuildConfig; valid keys: orb, keyframes"),
    ("fps: fast\n", "fps must be a number, got 'fast'"),
    ("pairs:\n  window: 2.5\n", "pairs.window must be an integer, got 2.5"),
    ("pairs: 3\n", "pairs must be a mapping of PairConfig fields"),
    ("sfm:\n  engine: magic\n", "sfm.engine must be one of 'global', 'incremental', got 'magic'"),
    ("alignment:\n  wall_band: [1, 2, 3]\n", "alignment.wall_band must have 2 items, got 3"),
    ("- 1\n- 2\n", "expected a mapping of config keys, got list"),
    ("fps: [1,\n", "not valid YAML"),
])
def test_bad_overrides_are_clear_errors(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as error:
        resolve(BUILD_CONFS, "default", path)
    assert message in str(error.value) and str(path) in str(error.value)


def test_wrong_types_in_the_localizer_config(tmp_path):
    with pytest.raises(ConfigError, match="always_dense must be true or false, got 'yes please'"):
        resolve(LOCALIZER_CONFS, "default", write(tmp_path, "always_dense: yes please\n"))
    with pytest.raises(ConfigError, match="orb.nfeatures must be an integer"):
        resolve(LOCALIZER_CONFS, "default", write(tmp_path, "orb:\n  nfeatures: many\n"))


def test_unknown_preset_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="unknown preset 'quick'; choose from default, fast"):
        resolve(BUILD_CONFS, "quick")
    with pytest.raises(ConfigError, match="cannot read config file"):
        resolve(BUILD_CONFS, "default", tmp_path / "missing.yaml")


def test_from_dict_needs_required_fields():
    with pytest.raises(ConfigError, match="ServerConfig needs floorplan"):
        from_dict(ServerConfig, {"workers": 3})
    assert from_dict(ServerConfig, {"floorplan": "f.yaml", "workers": 3}).floorplan == Path("f.yaml")


@pytest.mark.parametrize("argv", [
    ["map", "build", "--footage", "v", "--camera", "c", "--floorplan", "f.yaml", "--out", "o", "--conf", "quick"],
    ["serve", "--floorplan", "f.yaml", "--conf", "quick"],
])
def test_cli_unknown_preset_is_one_line_and_exit_2(argv, capsys):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("evac: error:") and "unknown preset 'quick'" in err


def test_cli_bad_config_file_is_one_line_and_exit_2(tmp_path, capsys):
    path = write(tmp_path, "pnp:\n  ransac_max_error: 5\n")
    assert cli.main(["serve", "--floorplan", "f.yaml", "--config", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown key pnp.ransac_max_error in PnPConfig" in err


def test_serve_passes_routing_and_localizer_settings_on(tmp_path, monkeypatch, small_yaml):
    import evac.server.launch as launch

    seen = {}
    monkeypatch.setattr(launch, "build_service", lambda config: seen.setdefault("config", config))
    monkeypatch.setattr(launch, "serve", lambda service, **kwargs: None)
    path = write(tmp_path, "min_inliers: 60\n")
    assert cli.main(["serve", "--floorplan", str(small_yaml), "--beta", "0.8", "--gamma", "2",
                     "--conf", "effects", "--config", str(path)]) == 0
    config = seen["config"]
    assert (config.beta, config.gamma) == (0.8, 2.0)
    assert config.localizer == LocalizerConfig(always_dense=True, min_inliers=60)
    command = launch.ServerProcess(config, log=tmp_path / "server.log").command()
    assert command[command.index("--beta") + 1] == "0.8" and command[command.index("--gamma") + 1] == "2.0"
    written = Path(command[command.index("--config") + 1])
    assert resolve(LOCALIZER_CONFS, "default", written) == config.localizer


@pytest.mark.filterwarnings("ignore:All-NaN slice")  # the toy map's single-view points have no parallax
def test_the_workers_localizer_gets_the_preset(tmp_path, toy_bundle):
    from evac.server.backends import map_localizer

    out = save_bundle(toy_bundle, tmp_path / "map")
    assert map_localizer(str(out)).localizer.config == LOCALIZER_CONFS["default"]
    assert map_localizer(str(out), LOCALIZER_CONFS["effects"]).localizer.config.always_dense


@pytest.mark.filterwarnings("ignore:All-NaN slice")
def test_the_effects_preset_describes_every_frame_by_its_dense_features(tmp_path, toy_bundle):
    import cv2
    import numpy as np

    from evac.localize.localizer import Localizer
    from evac.localize.timing import StageTimer

    out = save_bundle(toy_bundle, tmp_path / "map")
    noise = np.random.default_rng(0).random((60, 80)).astype(np.float32)
    image = (cv2.resize(noise, (640, 480), interpolation=cv2.INTER_CUBIC).clip(0, 1) * 255).astype(np.uint8)
    frames = {name: Localizer(out, config=LOCALIZER_CONFS[name], bundle=toy_bundle)
              .query_frame(image, toy_bundle.camera, timer=StageTimer()) for name in ("default", "effects")}
    assert not frames["default"].dense and len(frames["default"].features) >= LocalizerConfig().sparse_features
    assert frames["effects"].dense and len(frames["effects"].features) > len(frames["default"].features)
