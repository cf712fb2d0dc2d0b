"""The evac command: every subcommand is registered where COMMANDS says, one grammar, errors are one line."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from evac import cli
from evac.core.confs import from_dict, resolve, to_dict
from evac.mapping.build import BUILD_CONFS, BuildConfig
from evac.mapping.bundle import save_bundle


def _commands(parser) -> set[str]:
    action = next(a for a in parser._actions if a.dest == "command")
    return set(action.choices)


def test_commands_table_matches_what_the_modules_register():
    assert _commands(cli.build_parser()) == set(cli.COMMANDS)
    for name in cli.COMMANDS:
        assert name in _commands(cli.build_parser([name])), name


def test_only_the_named_commands_modules_are_imported():
    assert cli.command_modules(["route", "x.yaml"]) == ["evac.routing.commands"]
    assert cli.command_modules(["bench", "routing"]) == ["evac.routing.commands", "evac.synth.commands",
                                                        "evac.harness.commands"]
    assert set(cli.command_modules(["--help"])) == {m for ms in cli.COMMANDS.values() for m in ms}


def test_bad_input_is_one_line_and_exit_code_2(tmp_path, capsys):
    code = cli.main(["route", "--floorplan", str(tmp_path / "missing.yaml"), "--agents", str(tmp_path / "a.csv"),
                     "--out", str(tmp_path / "r.json")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("evac: error:") and err.count("\n") == 1


def test_unknown_command_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["teleport"])
    assert exit_info.value.code == 2
    assert capsys.readouterr().err.count("\n") == 1


@pytest.mark.parametrize("argv", [
    ["route", "--agents", "a.csv"],  # no floorplan
    ["route", "--floorplan", "f.yaml", "--agents", "a.csv", "--beta", "2"],  # beta outside [0, 1]
    ["bench", "routing", "--floorplan", "f.yaml", "--agents", "0"],
    ["map", "info"],  # no map
    ["simulate", "--floorplan", "f.yaml", "--out", "o", "--agents", "3", "--density", "0.1"],
    ["serve", "--floorplan", "f.yaml", "--tick-hz", "0"],
    ["simulate", "--floorplan", "f.yaml", "--out", "o", "--seed", "-1"],  # seeds are 0..2^32-1
    ["floorplan", "generate", "--kind", "office", "--seed", "-1", "--out", "o"],
    ["synth", "--floorplan", "f.yaml", "--out", "o", "--scene-seed", "4294967296"],
    ["bench", "routing", "--floorplan", "f.yaml", "--json", "x.yaml"],  # --json is a switch
])
def test_usage_errors_are_one_line_and_exit_code_2(argv, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(argv)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and err.count("\n") == 1 and ": error: " in err


def test_version(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.strip() == f"evac {cli.version()}"
    from importlib.metadata import version

    import evac
    assert cli.version() == version("evac-ar") == evac.__version__


def test_help_documents_exit_codes_and_defaults(capsys):
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "0 ok" in out and "1 failure" in out and "2 bad input" in out
    with pytest.raises(SystemExit):
        cli.main(["route", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "--beta BETA" in out and "(default: 0.5)" in out and "(default: 5.0)" in out


def _options_without_help(parser) -> list[str]:
    missing = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                missing += _options_without_help(child)
        elif action.option_strings and not action.help and action.dest != "help":
            missing.append(f"{parser.prog} {action.option_strings[0]}")
    return missing


def test_every_option_has_help():
    assert _options_without_help(cli.build_parser()) == []


@pytest.mark.parametrize("argv, attribute, value, new", [
    (["route", "f.yaml", "--agents", "a.csv"], "floorplan", Path("f.yaml"), "--floorplan f.yaml"),
    (["bench", "routing", "f.yaml"], "floorplan", Path("f.yaml"), "--floorplan f.yaml"),
    (["bench", "synth", "f.yaml"], "floorplan", Path("f.yaml"), "--floorplan f.yaml"),
    (["synth", "f.yaml", "--out", "o"], "floorplan", Path("f.yaml"), "--floorplan f.yaml"),
    (["simulate", "f.yaml", "--out", "o"], "floorplan", Path("f.yaml"), "--floorplan f.yaml"),
    (["localize", "m", "--footage", "v", "--camera", "c", "--out", "o"], "map", Path("m"), "--map m"),
    (["map", "info", "m"], "map", Path("m"), "--map m"),
    (["bench", "routing", "--floorplan", "f.yaml", "--json", "r.json"], "report", Path("r.json"), "--report r.json"),
    (["replay", "--server", "u", "--footage", "d", "--json", "r.json"], "report", Path("r.json"), "--report r.json"),
])
def test_deprecated_spellings_still_parse_and_warn_once(argv, attribute, value, new, capsys):
    args = cli.build_parser(argv).parse_args(argv)
    assert getattr(args, attribute) == value
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("evac: warning: ") and " is deprecated; use '" in err[0]
    assert err[0].endswith(f"{new}'")
    assert not any(key.startswith("_") for key in vars(args) if key != "_children")


@pytest.mark.parametrize("argv, attribute, value", [
    (["route", "--floorplan", "f.yaml", "--agents", "a.csv", "--json"], "json", True),
    (["bench", "routing", "--floorplan", "f.yaml", "--json"], "json", True),
    (["bench", "routing", "--floorplan", "f.yaml", "--json", "--report", "r.json"], "report", Path("r.json")),
    (["replay", "--server", "u", "--footage", "d1", "d2", "--json"], "json", True),
    (["map", "info", "--map", "m", "--json"], "json", True),
    (["map", "build", "--footage", "v", "--camera", "c", "--floorplan", "f.yaml", "--out", "o", "--quiet",
      "--conf", "fast", "--config", "c.yaml"], "conf", "fast"),
    (["serve", "--floorplan", "f.yaml", "--beta", "0.7", "--gamma", "2", "--conf", "effects"], "beta", 0.7),
])
def test_new_grammar_parses_without_warnings(argv, attribute, value, capsys):
    args = cli.build_parser(argv).parse_args(argv)
    assert getattr(args, attribute) == value
    assert capsys.readouterr().err == ""


def test_map_info_prints_the_build_config(tmp_path, toy_bundle, capsys):
    config = resolve(BUILD_CONFS, "fast")
    toy_bundle.build = {"conf": "fast", "config": to_dict(config)}
    out = save_bundle(toy_bundle, tmp_path / "map")
    assert cli.main(["map", "info", "--map", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["build_conf"] == "fast" and from_dict(BuildConfig, info["build_config"]) == config
    assert info["keyframes"] == 6 and "build_config_note" not in info
    assert cli.main(["map", "info", "--map", str(out)]) == 0
    text = capsys.readouterr().out.splitlines()
    assert "build_conf: fast" in text and "build_config.pairs.window: 3" in text
    assert "build_config.triangulation.ba_iterations: 20" in text


def test_map_info_of_a_bundle_without_a_recorded_config(tmp_path, toy_bundle, capsys):
    out = save_bundle(toy_bundle, tmp_path / "map")
    assert cli.main(["map", "info", str(out), "--json"]) == 0  # old spelling too
    info = json.loads(capsys.readouterr().out)
    assert info["build_config"] is None and info["build_config_note"] == "not recorded in the manifest"
