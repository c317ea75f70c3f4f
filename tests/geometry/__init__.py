"""Tests of letsmap.geometry (a package, so module names cannot clash with other test folders)."""
