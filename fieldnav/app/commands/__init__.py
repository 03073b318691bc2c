"""Subcommand modules: each defines ``register(app)`` adding its typer commands to the CLI."""
