"""The mesh settings: one MeshSpec, its presets, and the commands' defaults taken from them."""

from __future__ import annotations

import dataclasses
import inspect

import pytest

from cellfea.geom.meshing import build_cell_mesh
from cellfea.geom.meshspec import MESH_PRESETS, MeshSpec


def test_presets_are_the_job_default_and_build_cell_mesh_defaults():
    assert MeshSpec.preset("graded") == MeshSpec()
    sig = inspect.signature(build_cell_mesh).parameters
    ungraded = MeshSpec.preset("ungraded")
    for f in dataclasses.fields(MeshSpec):
        assert sig[f.name].default == getattr(ungraded, f.name), f.name
    assert (ungraded.h_hinge, ungraded.h_max, ungraded.h_corner) == (0.25, 0.06, None)


def test_the_commands_mesh_defaults_are_the_ungraded_preset():
    from fitting.maps.map_points import MAP_MESH_DEFAULTS
    from pipelines.fit_and_simulate import FEA_MESH_DEFAULTS

    for defaults in (MAP_MESH_DEFAULTS, FEA_MESH_DEFAULTS):
        assert MeshSpec(**defaults) == MESH_PRESETS["ungraded"]


def test_unknown_preset_names_the_presets():
    with pytest.raises(ValueError, match=r"unknown preset 'coarse'; the presets are \['graded'"):
        MeshSpec.preset("coarse")
    with pytest.raises(TypeError):
        MESH_PRESETS["coarse"] = MeshSpec()  # type: ignore[index]
