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


def test_every_ugg_spec_key_is_in_the_reference():
    """The keys come from UGGParams' fields (the spec parser's own source), so a field added there
    without its line in the Generators section fails here."""
    from ugg.gen.generator import UGGParams
    from ugg.generators.spec import field_types

    text = DOCS.read_text()
    generators = text[text.index("\n## Generators"):]
    assert [key for key in field_types(UGGParams, exclude=("checkpoint",)) if not names(generators, f"`{key}")] == []


def _documented(text: str, backend: str) -> bool:
    # A whole id: "pybullet-gravity-v2" is not found inside "pybullet-gravity-v2.1".
    return re.search(re.escape(f"`{backend}`"), text) is not None


def missing_backends(text: str) -> list[str]:
    """The backend names ``--backend`` accepts (read from the trial registry) that the reference lacks."""
    from workers.trials.registry import backend_names

    return [name for name in backend_names() if not _documented(text, name)]


def test_every_trial_backend_is_in_the_reference():
    assert missing_backends(section(DOCS.read_text(), "label")) == []


def test_a_backend_registered_once_is_offered_by_every_command_and_asked_of_the_reference(scratch_backend_registry):
    from click.testing import CliRunner

    from workers.trials.backend import register_backend
    from workers.trials.sapien_backend import SapienGravityBackend

    register_backend("dummy-gravity-v2", engine="dummy", current=True)(type("Dummy", (SapienGravityBackend,), {}))
    for command in ("label", "eval", "refresh", "loop", "replay"):
        helped = CliRunner().invoke(cli, [command, "--help"], terminal_width=1000)
        assert helped.exit_code == 0 and "|dummy|" in helped.output and "dummy-gravity-v2" in helped.output, command
    assert missing_backends(section(DOCS.read_text(), "label")) == ["dummy", "dummy-gravity-v2"]
    refused = CliRunner().invoke(cli, ["label", "--root", "r", "--backend", "mujoco"])
    assert refused.exit_code == 2 and "'dummy-gravity-v2'" in refused.output
