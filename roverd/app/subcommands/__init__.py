"""The `roverd` subcommands: one module each (run, sim, experiment, bench, config, token, firmware)."""
