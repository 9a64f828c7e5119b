"""What a solved cell gives.

Eq. 5's mu and the relaxed tangent, the open well found exactly, the elastic
limits, the lowest branch near the open well, beta of the viscous base material.
"""
