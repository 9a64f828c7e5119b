"""The FE kernels and the discretised cell.

Element kernels, penalty contact (kernels and search), :class:`CellProblem`, its
options, and the energy's derivatives along affine directions.
"""
