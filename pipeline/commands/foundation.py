"""Placeholder: this stage's commands are being written."""

import click


@click.command("manifest")
def manifest() -> None:
    """(not implemented yet)"""
    raise click.ClickException("manifest: not implemented yet")

@click.command("synth")
def synth() -> None:
    """(not implemented yet)"""
    raise click.ClickException("synth: not implemented yet")
