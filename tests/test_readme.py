"""The README is a newcomer's guide that holds: at most 350 lines, every ``mirrorlab`` command in it (its code blocks
and its results table) parses as the command line would parse it (a dry run: options, types and choices checked,
nothing run; paths need not exist here), and its Python example runs."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import click
import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def _commands() -> list[str]:
    """Every ``mirrorlab ...`` command of the README: lines of its ``sh`` blocks and backticked table cells."""
    text = README.read_text()
    out = []
    for block in re.findall(r"```sh\n(.*?)```", text, re.S):
        out += [ln.split("#", 1)[0].strip() for ln in block.splitlines() if ln.strip().startswith("mirrorlab ")]
    out += [c for c in re.findall(r"`(mirrorlab [^`]+)`", text) if not c.endswith("...")]
    return sorted(set(out))


def _dry_run(argv: list[str]) -> dict:
    """Parse ``argv`` down to its command and return the parsed parameters, invoking nothing."""
    from mirrorlab.cli import main

    cmd, ctx = main, main.make_context("mirrorlab", argv)
    while isinstance(cmd, click.Group):
        name, sub, rest = cmd.resolve_command(ctx, [*ctx._protected_args, *ctx.args])
        ctx, cmd = sub.make_context(name, rest, parent=ctx), sub
    return ctx.params


def test_the_readme_is_short_enough():
    assert len(README.read_text().splitlines()) <= 350


def test_every_command_of_the_readme_parses(monkeypatch):
    monkeypatch.setattr(click.Path, "convert", lambda self, value, param, ctx: value)   # paths of a user's machine
    cmds = _commands()
    assert len(cmds) >= 30, cmds           # the commands in pipeline order, the reports, the results table
    seen = set()
    for c in cmds:
        argv = shlex.split(c)[1:]
        try:
            _dry_run(argv)
        except click.UsageError as e:
            pytest.fail(f"README command does not parse: {c}\n  {e.format_message()}")
        seen.add(argv[0])
    from mirrorlab.cli import main

    # every top-level command appears in the README
    assert set(main.commands) <= seen, sorted(set(main.commands) - seen)


def test_a_wrong_command_does_not_parse(monkeypatch):
    """The dry run can fail: an unknown option, a bad choice and a missing required option are refused."""
    monkeypatch.setattr(click.Path, "convert", lambda self, value, param, ctx: value)
    for bad in (["render", "dataset", "--scene", "x", "--out", "y", "--pares", "3"],
                ["export", "c.json", "--format", "png", "--out", "o"],
                ["score", "c.json", "--out", "s.json"]):
        with pytest.raises(click.UsageError):
            _dry_run(bad)


@pytest.mark.slow
def test_the_python_example_runs(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code = re.search(r"```python\n(.*?)```", README.read_text(), re.S).group(1)
    exec(compile(code, str(README), "exec"), {"__name__": "readme"})
    out = capsys.readouterr().out
    assert "jud2014-bottom: deviation from the design" in out and "rig check passed" in out and "rig 0.5" in out
