"""Benchmarks: machine records, closed-loop and QP-set comparisons, reports."""
