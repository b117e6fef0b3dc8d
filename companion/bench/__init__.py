"""Benchmarks: `companion bench NAME`, one module each; they print figures, they do not assert."""
