"""MCAP logs: writing (recorder), reading (replay, export, scoring) and well-known names."""
