"""roverd: a road-following rover daemon that evolves where its camera looks."""

__version__ = "0.1.0"
