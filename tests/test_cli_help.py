"""Every ``--help`` is a user's page: the command and each subcommand describe themselves in whole
sentences, every option says what it does, and none points into the source."""

import argparse

import pytest

from clarity_gym.cli import build_parser


def _subparsers(parser):
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices


def _check_page(parser):
    text = parser.description or ""
    assert text.strip().endswith("."), f"{parser.prog}: description {text!r}"
    page = parser.format_help()
    for source_only in (":mod:", ":func:", ":data:", "``"):
        assert source_only not in page, f"{parser.prog} --help shows {source_only!r}"


def test_the_command_describes_itself():
    parser = build_parser()
    _check_page(parser)
    assert "evaluate" in parser.description


@pytest.mark.parametrize("name", sorted(_subparsers(build_parser())))
def test_every_subcommand_and_option_has_help(name):
    top = build_parser()
    sub = _subparsers(top)[name]
    _check_page(sub)
    listed = {a.dest: a.help for a in next(a for a in top._actions if isinstance(a, argparse._SubParsersAction))._choices_actions}
    assert listed.get(name), f"{name} has no line in clarity-gym --help"
    for action in sub._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        assert action.help and action.help.strip(), f"clarity-gym {name} {'/'.join(action.option_strings) or action.dest}: no help"


@pytest.mark.parametrize("name", sorted(_subparsers(build_parser())))
def test_a_repeated_key_value_option_keeps_every_value(name):
    """``--set a=1 --set b=2`` is ``--set a=1 b=2``: no KEY=VALUE option drops the earlier ones."""
    sub = _subparsers(build_parser())[name]
    lists = [a for a in sub._actions if a.nargs == "*" and a.metavar == "KEY=VALUE"]
    for action in lists:
        flag = action.option_strings[0]
        ns = argparse.Namespace(**{action.dest: action.default})
        for value in (["a=1"], ["b=2"]):  # what parsing ``FLAG a=1 FLAG b=2`` does with it
            action(sub, ns, value, flag)
        assert getattr(ns, action.dest) == ["a=1", "b=2"], f"clarity-gym {name} {flag}"
