"""continuum: the paper's continuum model (Eq. 5) on constant-strain triangles."""
