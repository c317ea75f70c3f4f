"""LetsMap's built-in plugins, installed as ``letsmap.builtins``: each module registers through the
``letsmap`` entry points exactly as a third-party package would, and imports its siblings relatively."""
