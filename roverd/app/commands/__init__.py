"""Subcommands of the roverd command line, one module each."""
