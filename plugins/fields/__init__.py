"""Built-in fields plugins, each registered by its own entry point."""
