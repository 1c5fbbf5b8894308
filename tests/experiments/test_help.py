"""Every command-line flag of the researcher-facing scripts explains itself with its default."""

from __future__ import annotations

import argparse

import pytest

from .conftest import load_script

SCRIPTS = ("run", "evaluate", "table1", "plots", "dr_compare")


def _help_texts(parser: argparse.ArgumentParser) -> dict[str, str]:
    """{flag: its help as --help prints it (the formatter's own additions included)}."""
    formatter = parser._get_formatter()
    return {action.option_strings[-1]: formatter._expand_help(action) if action.help else ""
            for action in parser._actions
            if action.option_strings and not isinstance(action, argparse._HelpAction)}


@pytest.mark.parametrize("name", SCRIPTS)
def test_every_flag_has_help_with_its_default(name):
    texts = _help_texts(load_script(name).build_parser())
    assert texts, name
    missing = sorted(flag for flag, text in texts.items() if "(default" not in text)
    assert not missing, f"{name}.py flags without a default in --help: {missing}"


def test_run_help_names_the_videos_flag_and_its_folder():
    texts = _help_texts(load_script("run").build_parser())
    assert "videos/final_step<S>_ep<i>.gif" in texts["--videos"] and "(default: 1, or the run's with --resume)" in texts["--videos"]
