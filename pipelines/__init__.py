"""pipelines: the command-line entry points (thin: parse, call the library, write)."""
