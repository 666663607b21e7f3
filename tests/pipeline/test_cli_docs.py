"""docs/cli.md is the command line reference: every command has its section, and every
long option of a command is named in that command's section (an option added without its
documentation fails here)."""

import re
from pathlib import Path

import click

from pipeline.cli import cli

DOCS = Path(__file__).resolve().parents[2] / "docs" / "cli.md"


def commands(group: click.Group, path: tuple[str, ...] = ()):
    for name, command in sorted(group.commands.items()):
        if isinstance(command, click.Group):
            yield from commands(command, (*path, name))
        else:
            yield " ".join((*path, name)), command


def section(text: str, name: str) -> str | None:
    """The text under ``## `name` `` up to the next second-level heading."""
    heading = f"\n## `{name}`\n"
    start = text.find(heading)
    if start < 0:
        return None
    end = text.find("\n## ", start + len(heading))
    return text[start: end if end >= 0 else None]


def names(body: str, option: str) -> bool:
    """Whether ``body`` names ``option`` itself, not only a longer one (``--round`` in ``--rounds``)."""
    return re.search(re.escape(option) + r"(?![\w-])", body) is not None


def test_every_command_and_option_is_in_the_reference():
    text = DOCS.read_text()
    missing = []
    for name, command in commands(cli):
        body = section(text, name)
        if body is None:
            missing.append(f"{name}: no section")
            continue
        missing += [f"{name} {opt}" for param in command.params for opt in param.opts
                    if opt.startswith("--") and not names(body, opt)]
    assert not missing, f"{DOCS.name} lacks: {', '.join(missing)}"


def test_the_check_sees_a_missing_option():
    text = DOCS.read_text()
    body = section(text, "label")
    assert body is not None and names(body, "--max-in-flight")
    assert not names(section(text.replace("--max-in-flight", "--elsewhere"), "label"), "--max-in-flight")
    assert not names("--rounds 0,1", "--round") and names("[--round K]", "--round")
