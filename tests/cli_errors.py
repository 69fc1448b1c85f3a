"""The command line's error contract, checked by the tests that give it bad input."""

from __future__ import annotations

from fipyseg.cli import main


def one_line_error(capsys, argv: list[str], *words: str) -> str:
    """Run ``fipyseg argv``: exit code 2, one line ``fipyseg: error: ...`` on standard error naming ``words``, no
    traceback. Returns the line."""
    code = main(argv)
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("fipyseg: error:") and "Traceback" not in err, err
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]
