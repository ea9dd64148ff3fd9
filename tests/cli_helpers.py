"""Helpers of the command-line bad-input tests (the ``work`` fixture, an empty working directory,
is in ``conftest.py``): a directory's listing, and a command that must fail with one
``octscan: error:`` line."""

from __future__ import annotations

from pathlib import Path

import pytest

from agents.cli import main

USAGE, RUNTIME = 2, 1  # exit statuses: argparse's usage error, a CLIError / ConfigError


def listing(d: Path) -> dict[str, int]:
    return {str(p.relative_to(d)): p.stat().st_size for p in sorted(d.rglob("*"))}


def fails(argv: list[str], capsys: pytest.CaptureFixture[str], status: int = RUNTIME) -> str:
    """Run ``argv``: it must exit ``status`` with one ``octscan: error:`` line (returned)."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    code, err = exc.value.code, capsys.readouterr().err
    if isinstance(code, str):  # printed by the interpreter at exit, status 1
        err, code = err + code + "\n", 1
    assert code == status, err
    errors = [x for x in err.splitlines() if x.startswith("octscan: error:")]
    assert len(errors) == 1, err
    return errors[0]
