"""The typer CLI: commands, flag names, output formatting; the only layer that knows flags."""
