"""Subcommands of ``slac``: one module each, discovered by :mod:`eval.cli`."""
