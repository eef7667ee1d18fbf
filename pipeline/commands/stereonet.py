"""Placeholder: this stage's commands are being written."""

import click


@click.command("stereonet")
def stereonet() -> None:
    """(not implemented yet)"""
    raise click.ClickException("stereonet: not implemented yet")
