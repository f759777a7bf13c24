"""legnet runtime: clocks, links, master, configuration, CLI."""
__version__ = "0.1.0"
