"""Benchmarks: scripts that print ratios against a peer run in the same process."""
