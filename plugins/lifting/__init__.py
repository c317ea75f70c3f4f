"""Built-in lifting plugins, each registered by its own entry point."""
