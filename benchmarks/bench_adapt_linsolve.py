# ruff: noqa: E501, E702, B023, B007  (measurement script, kept as run; to tidy)
"""Linear-solve options on continuum tangents (regularised strip, uniform h = ell/2 and ell)."""
import json
import sys
import time

import numpy as np
import qdldl
import scipy.sparse as sp
import scipy.sparse.linalg as spla

sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
from bench_adapt import strip

from continuum.adapt import adapted_properties
from continuum.mesh import build_mesh, select
from continuum.scene import scene_from_dict
from continuum.simulate import initial_displacement
from continuum.solve import Stepper

h = float(sys.argv[1])
sc = scene_from_dict(strip(h, 1e-4, {}))
mesh = build_mesh(sc.geometry)
props = adapted_properties(sc, mesh)  # the start state from public functions
closed = np.any([select(b, mesh.selection_points) for b in sc.impact], axis=0)
target = np.where(closed, 0.0, props.eps_open)
st = Stepper(mesh, props, 0.0, initial_displacement(mesh, target))
Ks = []
for k in range(4):
    st.step(1e-4)
    Ks.append(st.newton_system(1e-4))
n = Ks[0][0].shape[0]
def tm(f, rep=3):
    best = 1e9
    for _ in range(rep):
        t0 = time.perf_counter(); out = f(); best = min(best, time.perf_counter() - t0)
    return best, out
res = {"h": h, "n": n, "nnz": Ks[0][0].nnz}
for name, kw in (("superlu MMD_AT_PLUS_A sym", dict(permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})),
                 ("superlu MMD_ATA", dict(permc_spec="MMD_ATA")),
                 ("superlu COLAMD", dict(permc_spec="COLAMD")),
                 ("superlu NATURAL (RCM input)", dict(permc_spec="NATURAL", diag_pivot_thresh=0.0, options={"SymmetricMode": True}))):
    K, b = Ks[1]
    t, lu = tm(lambda: spla.splu(K.tocsc(), **kw))
    ts, x = tm(lambda: lu.solve(-b))
    res[name] = {"factor_ms": 1e3*t, "solve_ms": 1e3*ts, "fill": int(lu.L.nnz + lu.U.nnz), "resid": float(np.linalg.norm(K@x + b)/np.linalg.norm(b))}
K0 = Ks[0][0]
U0 = sp.triu(K0, format="csc")
t, F = tm(lambda: qdldl.Solver(U0, upper=True))
K, b = Ks[1]
U = sp.triu(K, format="csc")
tu, _ = tm(lambda: F.update(U, upper=True))
ttr, _ = tm(lambda: sp.triu(K, format="csc"))
ts, x = tm(lambda: F.solve(-b))
res["qdldl"] = {"first_factor_ms": 1e3*t, "update_ms": 1e3*tu, "triu_extract_ms": 1e3*ttr, "solve_ms": 1e3*ts, "resid": float(np.linalg.norm(K@x + b)/np.linalg.norm(b))}
# CG preconditioned by the factor of the previous tangent
lu0 = spla.splu(Ks[0][0].tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
M = spla.LinearOperator((n, n), matvec=lu0.solve)
for j in (1, 3):
    K, b = Ks[j]
    its = [0]
    def cb(xk): its[0] += 1
    t0 = time.perf_counter()
    x, info = spla.cg(K, -b, M=M, rtol=1e-10, maxiter=200, callback=cb)
    res[f"pcg (factor of tangent 0) on tangent {j}"] = {"ms": 1e3*(time.perf_counter()-t0), "its": its[0], "info": int(info), "resid": float(np.linalg.norm(K@x + b)/np.linalg.norm(b))}
print(json.dumps(res, indent=1))
