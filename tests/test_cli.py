"""The evac command: every subcommand is registered where COMMANDS says, errors are one line."""

from __future__ import annotations

import pytest

from evac import cli


def _commands(parser) -> set[str]:
    action = next(a for a in parser._actions if a.dest == "command")
    return set(action.choices)


def test_commands_table_matches_what_the_modules_register():
    assert _commands(cli.build_parser()) == set(cli.COMMANDS)
    for name in cli.COMMANDS:
        assert name in _commands(cli.build_parser([name])), name


def test_only_the_named_commands_modules_are_imported():
    assert cli.command_modules(["route", "x.yaml"]) == ["evac.routing.commands"]
    assert cli.command_modules(["bench", "routing"]) == ["evac.routing.commands", "evac.synth.commands"]
    assert set(cli.command_modules(["--help"])) == {m for ms in cli.COMMANDS.values() for m in ms}


def test_bad_input_is_one_line_and_exit_code_2(tmp_path, capsys):
    code = cli.main(["route", str(tmp_path / "missing.yaml"), "--agents", str(tmp_path / "a.csv"),
                     "--out", str(tmp_path / "r.json")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("evac: error:") and err.count("\n") == 1


def test_unknown_command_is_a_usage_error():
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["teleport"])
    assert exit_info.value.code == 2
