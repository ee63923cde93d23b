"""Synchronisation of two free-running videos: offset, drift, geometric check (docs/sync.md)."""
