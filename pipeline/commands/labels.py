"""Placeholder: this stage's commands are being written."""

import click


@click.command("labels")
def labels() -> None:
    """(not implemented yet)"""
    raise click.ClickException("labels: not implemented yet")

@click.command("index")
def index() -> None:
    """(not implemented yet)"""
    raise click.ClickException("index: not implemented yet")
