"""Tests of the benchmarks package: one module per benchmark module, named after it."""
