"""Subcommands of the ``clarity-gym`` command line (see :mod:`clarity_gym.cli`)."""
