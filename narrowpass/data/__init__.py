"""Data files: demonstration sets, scene files and the JSONL plan streams of
``verify`` / ``densify``."""
