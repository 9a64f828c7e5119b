"""The resolved sheet.

The cell's mesh tiled into a patch of cells, the static two-phase row, the
moving front, and the overdamped steps they take.
"""
