"""Elastic-limit check (post.limits): closed forms on a homogeneous cell, warnings, regions."""

from __future__ import annotations

import copy
import logging
from dataclasses import replace

import numpy as np
import pytest
from testmeshes import RHOMBUS, block_cell

from cellfea.materials.material import Material, out_of_plane_stretch
from cellfea.materials.plasticity import J2Material
from cellfea.post.limits import ElasticLimit, elastic_limit, elastic_limit_check, state_measures
from cellfea.solver.solve import CellProblem, SolverOptions
from cellfea.solver.states import PathStates


def _homogeneous(material, eps_list, mesh=None):
    mesh = mesh or block_cell(3, 0.01, lattice=RHOMBUS)
    prob = CellProblem(mesh, material, SolverOptions())
    st = PathStates(eps=list(eps_list), q=[np.zeros(prob.n_dofs) for _ in eps_list])
    return prob, st


def test_measures_of_a_homogeneous_expansion():
    m = Material.latex()
    eps = 0.2
    prob, _ = _homogeneous(m, [eps])
    meas = state_measures(prob, np.zeros(prob.n_dofs), eps)
    f = 1 + eps
    s = float(out_of_plane_stretch(np.array(f * f), m.mu, m.lam))
    # the out-of-plane contraction (nu = 0.45) exceeds the in-plane stretch here
    assert np.allclose(meas["principal_strain"], max(eps, 1 - s), rtol=1e-12)
    tau = m.mu * (f * f - 1) + m.lam * np.log(f * f * s)  # equal principal tau: vM = |tau|
    assert np.allclose(meas["von_mises_kirchhoff"], abs(tau), rtol=1e-10)


def test_acetal_past_yield_warns_and_names_the_place(caplog):
    prob, st = _homogeneous(Material.acetal(), [0.0, 0.005, 0.03])
    lim = elastic_limit(prob.material)
    assert lim.measure == "von_mises_kirchhoff"
    assert lim.value == pytest.approx(40.62e6)
    # tag element 0 as ligament 3: the largest value of a homogeneous state is element 0
    mesh = replace(prob.mesh, subdomains={"hinge": np.array([0]), "hinge3": np.array([0])})
    prob.mesh = mesh
    with caplog.at_level(logging.WARNING, logger="cellfea.post.limits"):
        rep = elastic_limit_check(prob, st, branch=np.array([0, 0, 1]))
    assert rep.exceeded
    assert (rep.eps, rep.branch, rep.point) == (0.03, 1, 2)
    assert rep.region == "hinge3"
    assert rep.used > 1
    assert rep.to_dict()["used"] == rep.used
    assert "% of it used" in rep.message()
    assert any("EXCEEDED" in r.message for r in caplog.records if r.levelno == logging.WARNING)
    assert rep.per_point[0] == pytest.approx(0.0, abs=1e-6)
    assert rep.to_dict()["exceeded"] is True


def test_latex_within_its_limit_does_not_warn(caplog):
    prob, st = _homogeneous(Material.latex(), [0.0, 0.3])
    with caplog.at_level(logging.WARNING, logger="cellfea.post.limits"):
        rep = elastic_limit_check(prob, st)
    assert rep.limit == 3.0
    assert not rep.exceeded
    assert rep.region == "block"
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]
    # a user limit overrides the preset
    rep2 = elastic_limit_check(prob, st, limit=ElasticLimit("principal_strain", 0.1))
    assert rep2.exceeded


def test_elastoplastic_material_is_reported_not_warned(caplog):
    prob, st = _homogeneous(Material.acetal(), [0.03])
    prob_j2 = copy.copy(prob)
    prob_j2.material = J2Material.acetal()
    with caplog.at_level(logging.WARNING, logger="cellfea.post.limits"):
        rep = elastic_limit_check(prob_j2, st)
    assert rep.elastoplastic
    assert rep.max_value > rep.limit
    assert not rep.exceeded
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]


def test_bad_input():
    prob, st = _homogeneous(Material.latex(), [0.0])
    with pytest.raises(ValueError, match="states is empty"):
        elastic_limit_check(prob, PathStates())
    with pytest.raises(ValueError, match="branch must have shape"):
        elastic_limit_check(prob, st, branch=np.zeros(3))
    with pytest.raises(ValueError, match="measure must be one of"):
        ElasticLimit("strain", 1.0)
    assert elastic_limit(Material(E=1e6, nu=0.3)) is None
