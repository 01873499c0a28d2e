"""CLI conventions across every command: one meaning per option name, help text as written."""

import re

from typer.main import get_command
from typer.testing import CliRunner

from cli import land_app, rig_app

# option -> a phrase every use of it says (its meaning), checked in each command's help
MEANING = {
    "--plot": "folder",                   # where PNGs go: plan, sweep, review
    "--natnet": "Motive's address",       # the server to connect to (land fly)
    "--rate": "simulated clock",          # land fly --dry-run's clock, not a frame rate
    "--natnet-version": "NatNet version",
    "--frame-rate": "Frames per second",
}


def _options():
    """(command path, option, help) of every option of every command."""
    out = []

    def walk(cmd, prefix):
        if hasattr(cmd, "commands"):
            for name, sub in cmd.commands.items():
                walk(sub, f"{prefix} {name}")
            return
        for p in cmd.params:
            for o in getattr(p, "opts", []):
                out.append((prefix, o, getattr(p, "help", None) or ""))

    walk(get_command(land_app), "land")
    walk(get_command(rig_app), "rig")
    return out


def test_each_option_name_has_one_meaning_in_every_command():
    opts = _options()
    assert len({c for c, _, _ in opts}) >= 14
    for name, phrase in MEANING.items():
        uses = [(c, h) for c, o, h in opts if o == name]
        assert uses, f"{name} is used by no command"
        wrong = [(c, h) for c, h in uses if phrase.lower() not in h.lower()]
        assert not wrong, f"{name} means something else in: {wrong}"


def test_help_keeps_square_brackets_that_are_text_not_markup():
    runner = CliRunner()
    for cmd in ("mocap-echo", "mocap-estimate"):
        res = runner.invoke(land_app, [cmd, "--help"], terminal_width=200)
        assert res.exit_code == 0, res.output
        text = re.sub(r"\s+", " ", res.output)
        assert "with a [mocap] table" in text, text


def test_every_command_says_its_exit_codes_in_its_help():
    runner = CliRunner()
    commands = [(land_app, [c]) for c in get_command(land_app).commands] + \
               [(rig_app, [c]) for c in get_command(rig_app).commands]
    assert len(commands) >= 14
    for app, args in commands:
        res = runner.invoke(app, args + ["--help"], terminal_width=200)
        assert res.exit_code == 0, (args, res.output)
        text = re.sub(r"\s+", " ", res.output)
        assert "Exit codes: 0 " in text and " 2 bad input" in text, (args, text[-300:])
