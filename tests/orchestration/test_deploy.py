"""Every deployment example runs a real command of this CLI with options it accepts."""

from __future__ import annotations

import shlex
import warnings
from pathlib import Path

import click
import pytest
import yaml

from pipeline.cli import cli

DEPLOY = Path(__file__).resolve().parents[2] / "orchestration" / "deploy"


def _entrypoints(document) -> list[str]:
    """Every RayJob ``spec.entrypoint`` in a document, including RayJobs embedded as ConfigMap text."""
    found = []
    if isinstance(document, dict):
        if document.get("kind") == "RayJob":
            found.append(document["spec"]["entrypoint"])
        if document.get("kind") == "ConfigMap":
            for text in document.get("data", {}).values():
                for inner in yaml.safe_load_all(text):
                    found += _entrypoints(inner)
    return found


def _parse(command: str) -> click.Context:
    """Parse an ``ugg-pipeline ...`` line as the CLI would, down to the leaf command, without running it."""
    # click 8.2 deprecates ``protected_args`` (folded into ``args`` in 9.0); both are read here.
    warnings.filterwarnings("ignore", "'protected_args' is deprecated", DeprecationWarning)
    words = shlex.split(command)
    assert words[0] == "ugg-pipeline", command
    ctx = cli.make_context("ugg-pipeline", words[1:])
    group, args = cli, [*ctx.protected_args, *ctx.args]
    while isinstance(group, click.Group):
        name, command_, args = group.resolve_command(ctx, args)
        ctx = command_.make_context(name, args, parent=ctx)
        group, args = command_, [*ctx.protected_args, *ctx.args]
    return ctx


MANIFESTS = sorted(DEPLOY.glob("*.yaml"))


@pytest.mark.parametrize("path", MANIFESTS, ids=[p.name for p in MANIFESTS])
def test_every_entrypoint_is_a_valid_command_line(path):
    entrypoints = [e for doc in yaml.safe_load_all(path.read_text()) for e in _entrypoints(doc)]
    assert entrypoints, f"{path.name} runs no ugg-pipeline command"
    for line in entrypoints:
        assert _parse(line).command.name in {"label", "refresh"}


def test_the_parser_refuses_an_unknown_option():
    with pytest.raises(click.UsageError):
        _parse("ugg-pipeline refresh --root r --objects o --no-such-option")
    with pytest.raises(click.UsageError):
        _parse("ugg-pipeline refresh --root r")  # --objects is required


def test_the_readme_cron_line_is_a_valid_command_line():
    readme = (DEPLOY.parents[1] / "README.md").read_text()
    crons = [line for line in readme.splitlines() if "ugg-pipeline" in line and line.lstrip().startswith(("0 ", "#0 "))]
    assert crons, "README has no cron line"
    for line in crons:
        command = line.split("ugg-pipeline", 1)[1].split(">>", 1)[0].split(";", 1)[0]
        assert _parse("ugg-pipeline" + command).command.name == "refresh"
