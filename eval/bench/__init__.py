"""Benchmarks run by ``make bench``: each module here exposes ``main() -> None`` printing a table."""
