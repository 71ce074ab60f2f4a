"""The one console command: subcommands, --help everywhere, and clear errors."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from server.cli import build_parser, main


def subcommands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def test_help_lists_the_subcommands(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    for name in ("serve", "tasks", "demos", "bench", "train", "verify", "screen", "pilot", "protocol", "study",
                 "enroll", "export", "db", "user", "analyze"):
        assert name in out


@pytest.mark.parametrize("name", sorted(subcommands()))
def test_every_subcommand_has_help(name, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main([*name.split(), "--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: teleop-study")
    assert len(out.splitlines()) > 3, "a useful --help says more than its usage line"


def test_a_user_error_is_one_line_and_exit_status_2(capsys, tmp_path):
    code = main(["demos", "--task", "nope", "--episodes", "1", "--seed", "0", "--out", str(tmp_path)])
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: unknown task 'nope'; known tasks: ")
    assert "Traceback" not in err


def test_the_console_script_is_installed():
    result = subprocess.run(
        [sys.executable, "-m", "server.cli", "tasks", "--json"], capture_output=True, text=True, check=False
    )
    assert result.returncode == 0, result.stderr
    assert '"pick_place"' in result.stdout
