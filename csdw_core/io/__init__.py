"""I/O helpers: atomic outputs, config files, datasets."""
