"""Built-in pretext plugins, each registered by its own entry point."""
