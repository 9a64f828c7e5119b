"""The deformed states of a cell path as a ParaView time series (``samm cell``'s ``states.pvd``).

:func:`write_state_series` writes one VTU file per chosen sample of the path into
``DIR/states/`` and a ``DIR/states.pvd`` collection whose "time" is the sample's index
along the path (forward sweep first, then the backward sweep; the strain ``eps_vol`` is a
field of each file and listed in ``states.json``, since the backward sweep revisits
strains). Each file holds the deformed cell on its reference mesh (the P1 corner nodes;
P2 midside values are not written):

- point data ``displacement`` ``u = x - X = (Fbar - I) X + w`` [m] (ParaView's "Warp By
  Vector" with scale 1 shows the deformed cell) and ``fluctuation`` ``w`` [m];
- point data ``contact_gap`` [m] (on the nodes of contact faces: the signed gap to the
  other face of the pair, negative where the penalty lets it penetrate; ``nan`` on all
  other nodes) and ``contact_pressure`` [Pa] (the penalty force over the node's
  tributary length; zero where nothing touches), :func:`cellfea.solver.states.contact_fields`;
- cell data, the largest value over the element's quadrature points of
  ``principal_strain`` (``max |lambda_i - 1|`` over the in-plane principal stretches and the
  out-of-plane stretch, the elastic-limit measure of :mod:`cellfea.post.limits`),
  ``von_mises_kirchhoff`` [Pa] (von Mises of the Kirchhoff stress) and
  ``out_of_plane_stretch`` ``s`` (plane stress), and the mesh's ``subdomain`` tag.

Which samples: every ``every``-th sample of each branch plus the tagged ones, the rest
state, the barrier (the closed branch's sample nearest the curve's ``eps_b``), the fold
(the forward sweep's last state before it snaps, i.e. before its branch switch; also the
last sample of each sweep and every branch switch) and the
open well: the state :mod:`cellfea.post.well` found exactly (``states/open_well.vtu``, tagged
``open_well`` and ``exact``, its time half a sample after the backward branch's sample
nearest ``eps_s``, which is tagged ``open_well_sample``), or that sample when the run has
no exact well; all samples with ``every = 1`` (``samm cell --all-states``).
``states.json`` lists every written file with its index (``null`` for the exact well),
strain, branch, W and tags.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from fitting.io import write_vtu

__all__ = ["DEFAULT_EVERY", "select_states", "write_state_series"]

logger = logging.getLogger(__name__)

DEFAULT_EVERY = 5  # every 5th sample: about 20 files (~0.1-0.3 MB each) for the default path


def select_states(curve: Any, every: int, eps_b: float | None = None,
                  eps_s: float | None = None) -> dict[int, list[str]]:
    """The sample indices to write, each with its tags (``rest``, ``barrier``, ...).

    Parameters
    ----------
    curve
        The :class:`cellfea.curve.EnergyCurve`.
    every
        Write every ``every``-th sample of each branch (``>= 1``).
    eps_b, eps_s
        The curve's barrier and open-well strains (``None``: not tagged).
    """
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise ValueError(f"every: need an integer >= 1, got {every!r}")
    branch = np.asarray(curve.branch)
    eps = np.asarray(curve.eps_vol)
    tags: dict[int, list[str]] = {}
    for b in np.unique(branch):
        idx = np.flatnonzero(branch == b)
        for i in idx[::every]:
            tags.setdefault(int(i), [])
        tags.setdefault(int(idx[-1]), []).append("sweep_end")
    tags.setdefault(0, []).append("rest")
    for i in np.flatnonzero(np.asarray(curve.branch_switch)):
        tags.setdefault(int(i), []).append("branch_switch")
        if branch[i] == 0 and i > 0 and branch[i - 1] == 0:  # the closed branch's last
            tags.setdefault(int(i) - 1, []).append("fold")  # state before it snaps
    for e, b, tag in ((eps_b, 0, "barrier"), (eps_s, 1, "open_well")):
        sel = np.flatnonzero(branch == b)
        if e is not None and sel.size:
            tags.setdefault(int(sel[np.argmin(np.abs(eps[sel] - e))]), []).append(tag)
    return dict(sorted(tags.items()))


def _fields(problem: Any, q: Any, eps: float, n_vertices: int) -> tuple[dict, dict]:
    from cellfea.materials.material import out_of_plane_stretch
    from cellfea.post.limits import state_measures
    from cellfea.solver.states import contact_fields

    w = problem.fluctuation(q)
    X = problem.X
    u = (problem.Fbar(eps) - np.eye(2)) @ X + w
    m = state_measures(problem, q, eps)
    w_e = w[:, problem.edofs]
    F = problem.Fbar(eps)[:, :, None, None] + np.einsum("iae,aJeq->iJeq", w_e, problem.G)
    J2 = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
    mat = problem.material
    s = out_of_plane_stretch(J2, mat.mu, mat.lam)
    pad = np.zeros((1, n_vertices))
    gap, pressure = contact_fields(problem, q, eps)
    point = {"displacement": np.vstack([u[:, :n_vertices], pad]).T,
             "fluctuation": np.vstack([w[:, :n_vertices], pad]).T,
             "contact_gap": gap[:n_vertices], "contact_pressure": pressure[:n_vertices]}
    cell = {"principal_strain": m["principal_strain"].max(axis=1),
            "von_mises_kirchhoff": m["von_mises_kirchhoff"].max(axis=1),
            "out_of_plane_stretch": s[np.arange(s.shape[0]), np.argmax(np.abs(s - 1), axis=1)]}
    return point, cell


def _exact_well(run: Any) -> Any:
    """The run's open well found exactly (:class:`cellfea.post.well.OpenWell`), or ``None``."""
    ho = getattr(run, "handover", None)
    mu = getattr(ho, "mu", None)
    well = getattr(mu, "well", None)
    return well if well is not None and getattr(well, "q", None) is not None else None


def _nanmin(a: Any) -> float | None:
    a = np.asarray(a, dtype=float)
    return float(np.nanmin(a)) if np.any(np.isfinite(a)) else None


def write_state_series(out: Path, run: Any, every: int = DEFAULT_EVERY,
                       eps_b: float | None = None, eps_s: float | None = None) -> list[str]:
    """Write ``out/states.pvd``, ``out/states/*.vtu`` and ``out/states.json``.

    Parameters
    ----------
    out
        Output directory.
    run
        A :class:`cellfea.job.CellRun` with its ``states``.
    every, eps_b, eps_s
        As :func:`select_states`.

    Returns
    -------
    list of str
        The written files, relative to ``out``.
    """
    from cellfea.fe.problem import CellProblem

    curve, mesh, states = run.curve, run.mesh, run.states
    if states is None or len(states) != curve.n:
        raise ValueError(f"write_state_series: need one state per curve point ({curve.n}), "
                         f"got {0 if states is None else len(states)}")
    chosen = select_states(curve, every, eps_b, eps_s)
    problem = CellProblem(mesh, run.job.material, run.job.solver)
    nv = mesh.p.shape[1]
    if not np.allclose(problem.X[:, :nv], mesh.p):
        raise ValueError("write_state_series: the FE basis does not number the mesh's "
                         "vertices first; cannot write nodal fields on the P1 mesh")
    (out / "states").mkdir(parents=True, exist_ok=True)
    sub = mesh.subdomain_tags()
    rows, index = [], []
    for k, (i, tags) in enumerate(chosen.items()):
        name = f"states/state_{k:04d}.vtu"
        point, cell = _fields(problem, states.q[i], float(curve.eps_vol[i]), nv)
        cell.update(subdomain=sub, eps_vol=np.full(mesh.t.shape[1], float(curve.eps_vol[i])))
        write_vtu(out / name, mesh.p, mesh.t, point_data=point, cell_data=cell)
        rows.append(f'    <DataSet timestep="{i}" group="" part="0" file="{name}"/>')
        index.append({"file": name, "index": i, "eps_vol": float(curve.eps_vol[i]),
                      "branch": int(curve.branch[i]), "W": float(curve.W[i]), "tags": tags,
                      "max_principal_strain": float(cell["principal_strain"].max()),
                      "max_von_mises_kirchhoff": float(cell["von_mises_kirchhoff"].max()),
                      "max_contact_pressure": float(point["contact_pressure"].max()),
                      "min_contact_gap": _nanmin(point["contact_gap"])})
    well = _exact_well(run)
    if well is not None:  # the open well itself (cellfea.post.well), not its nearest sample
        name = "states/open_well.vtu"
        point, cell = _fields(problem, well.q, well.eps_s, nv)
        cell.update(subdomain=sub, eps_vol=np.full(mesh.t.shape[1], well.eps_s))
        write_vtu(out / name, mesh.p, mesh.t, point_data=point, cell_data=cell)
        pos = next((k + 1 for k, r in enumerate(index) if "open_well" in r["tags"]),
                   len(index))  # after the sample nearest it (in the order of the path)
        near = index[pos - 1]["index"] if pos > 0 else 0
        for r in index:  # the sample beside it keeps its place, tagged as what it is
            r["tags"] = ["open_well_sample" if t == "open_well" else t for t in r["tags"]]
        rows.insert(pos, f'    <DataSet timestep="{near + 0.5}" group="" part="0" '
                         f'file="{name}"/>')
        index.insert(pos, {"file": name, "index": None, "eps_vol": well.eps_s, "branch": 1,
                      "W": well.W_s, "tags": ["open_well", "exact"],
                      "max_principal_strain": float(cell["principal_strain"].max()),
                      "max_von_mises_kirchhoff": float(cell["von_mises_kirchhoff"].max()),
                      "max_contact_pressure": float(point["contact_pressure"].max()),
                      "min_contact_gap": _nanmin(point["contact_gap"])})
    (out / "states.pvd").write_text(
        '<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n  <Collection>\n'
        + "\n".join(rows) + "\n  </Collection>\n</VTKFile>\n")
    meta = {"every": every, "time": "sample index along the path (see eps_vol)",
            "fields": {"point": ["displacement [m]", "fluctuation [m]", "contact_gap [m]",
                                 "contact_pressure [Pa]"],
                       "cell": ["principal_strain [-]", "von_mises_kirchhoff [Pa]",
                                "out_of_plane_stretch [-]", "subdomain", "eps_vol [-]"]},
            "states": index}
    (out / "states.json").write_text(json.dumps(meta, indent=2) + "\n")
    logger.info("deformed states: %d of %d samples in %s", len(index), curve.n,
                out / "states.pvd")
    return ["states.pvd", "states.json", *(r["file"] for r in index)]
