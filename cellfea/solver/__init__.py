"""Solving the cell.

The Newton solve at fixed strain, the strain path and its polish, the records
and states of a solve, :func:`solve_cell`.
"""
