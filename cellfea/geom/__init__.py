"""The cell's geometry and meshing.

Cut patterns, rigid-unit compatibility, the cell's dimensions, the search of the
bistable designs, the periodic gmsh mesh and its hand-over type, the drawings.
"""
