"""One parser per command: ``cerg-gym NAME`` and ``python -m`` its module take the same options,
and a bad option value is reported as an error message, not a traceback."""

from __future__ import annotations

import argparse
import importlib

import pytest

from cerg_gym.training import cli


def _options(parser: argparse.ArgumentParser) -> dict[str, object]:
    return {action.dest: action.default for action in parser._actions if action.dest != "help"}


@pytest.mark.parametrize("name", sorted(cli.SHARED_COMMANDS))
def test_the_command_line_and_the_module_parse_the_same_options(name):
    subparsers = next(a for a in cli._parser()._actions if isinstance(a, argparse._SubParsersAction))
    module = importlib.import_module(cli.SHARED_COMMANDS[name].module)
    own = argparse.ArgumentParser()
    module.add_arguments(own)
    assert _options(subparsers.choices[name]) == _options(own)
    assert len(_options(own)) >= 3


def test_a_bad_option_value_is_an_error_message(capsys):
    assert cli.main(["fuzz", "--seed-episode", "3"]) == 2
    assert "--seed-episode needs exactly one --task and one --policy" in capsys.readouterr().err
