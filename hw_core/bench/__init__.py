"""Benchmarks: scripts that print figures (tables, or one JSON object with --json)."""
