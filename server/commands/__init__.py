"""Subcommands of the ``teleop-study`` console command, one module per feature area."""
