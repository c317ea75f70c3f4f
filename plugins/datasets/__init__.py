"""Built-in dataset plugins, with the readers and writers of their on-disk formats (``formats``) and the
procedural world the synthetic dataset generates (``synthetic_world``)."""
