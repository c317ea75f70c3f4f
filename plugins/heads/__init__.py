"""Built-in heads plugins, each registered by its own entry point."""
