"""Built-in adapters plugins, each registered by its own entry point."""
