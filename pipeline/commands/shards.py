"""Placeholder: this stage's commands are being written."""

import click


@click.command("stats")
def stats() -> None:
    """(not implemented yet)"""
    raise click.ClickException("stats: not implemented yet")

@click.command("inspect")
def inspect() -> None:
    """(not implemented yet)"""
    raise click.ClickException("inspect: not implemented yet")

@click.command("verify")
def verify() -> None:
    """(not implemented yet)"""
    raise click.ClickException("verify: not implemented yet")
