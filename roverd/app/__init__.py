"""The application layer: configuration, runtime, persistence and the command line."""
