"""docs/generated/cli_reference.inc is what the command line's parsers give (make docs rewrites it)."""

from pathlib import Path

from fipyseg.cli import _parser
from fipyseg.cli_reference import reference_rst

REFERENCE = Path(__file__).resolve().parents[1] / "docs" / "generated" / "cli_reference.inc"


def test_the_committed_reference_is_the_generated_one():
    assert REFERENCE.read_text(encoding="utf-8") == reference_rst(), (
        "the command line changed: run 'python -m fipyseg.cli_reference docs/generated/cli_reference.inc' (make docs)"
    )


def test_the_reference_names_every_command_and_option():
    text = reference_rst()
    for name, command in _parser().commands.items():
        assert f"``fipyseg {name}``" in text
        for action in command._actions:
            for flag in action.option_strings:
                if flag not in ("-h", "--help"):
                    assert f"``{flag}" in text, (name, flag)
