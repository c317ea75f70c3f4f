"""CLI command groups beyond recipes (each module one group, added to ``letsmap.cli.app``)."""
