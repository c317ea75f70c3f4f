"""Built-in run loggers: ``jsonl`` (metrics.jsonl) and ``tensorboard`` (event files under tb/)."""
