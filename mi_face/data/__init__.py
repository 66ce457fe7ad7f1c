"""Image I/O, colour conversion and datasets."""
