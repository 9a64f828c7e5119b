"""The sheet's materials.

Isotropic constants, compressible neo-Hookean in plane stress, finite-strain
J2 plasticity and its hardening table.
"""
