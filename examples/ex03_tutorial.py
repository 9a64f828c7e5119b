r"""The newcomer's chain, end to end: your own cell -> its double well -> your own scene.

This is ``docs/tutorial.md`` as one script. Each stage is the ``samm`` command the page
shows (run in this process through :func:`pipelines.cli.main`), and after each the
script reads back what the stage wrote and says what it found:

1. ``samm cell``: a coarse P1 cell with a thicker hinge, c = 0.012 L (the default
   design has c = 0.01 L), L = 27 mm, latex. Verdict and features in ``curve.json``.
2. ``samm fit``: the double well chi(eps) (chi = W / 3) that holds that curve's barrier,
   open well and closed well, in ``double_well.json``.
3. A scene file written by hand (:data:`SCENE`): a 1 m x 0.2 m strip of that cell, closed
   at its left end, with ``file = "double_well.json"``.
4. ``samm simulate``: the front, ``summary.json`` and the ParaView series ``fields.pvd``.

The meshes are tiny so that it runs in about a minute on one core (the test
``tests/test_tutorial.py`` runs it); the numbers are not mesh-converged. Run it with::

    python examples/ex03_tutorial.py --out out/tutorial

and open ``out/tutorial/sim/fields.pvd`` in ParaView.
"""

from __future__ import annotations

import argparse
import json
import sys
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

from pipelines.cli import main as samm

#: ``samm cell`` options of the tutorial's cell: hinge thickness c = 0.012 L, a coarse
#: linear (P1) mesh (hinge elements 3 c, far field 0.4 L), strain steps <= 0.025 up to 0.33
CELL_ARGS: tuple[str, ...] = (
    "--c", "0.012L", "--order", "1", "--h-hinge", "3", "--h-max", "0.4",
    "--d-eps-max", "0.025", "--eps-max", "0.33",
)

#: ``samm fit``'s options of step 2: ``auto``, the default, named: the candidate that
#: holds the curve's barrier from the open well, open well and closed well (chi''(0))
#: within 5 %, smooth enough for the continuum, with the smallest rms (docs/fitting.md)
FIT_ARGS: tuple[str, ...] = ("--use", "auto")

#: The scene of step 3. Energies in Pa: this latex cell's fitted well has chi_b = 14.5 Pa,
#: about 1/270 of the paper's (3.9 kPa); mu and beta are the paper's strip's (1 MPa,
#: 200 Pa s) divided by 100 and 125, which run the front across the strip (divided by 270
#: it stalls: the wells differ in shape, not only in scale; docs/tutorial.md).
SCENE = """\
schema = 1
name = "my-strip"

[geometry]
kind = "rectangle"
length = 1.0          # [m]
width = 0.2           # [m]

[designs.mine]
file = "fit/double_well.json"   # relative paths are read next to the scene file

[material]
design = "mine"
mu = 1.0e4            # [Pa] shear modulus of the continuum
beta = 1.6            # [Pa s] viscosity
rho = 0.0             # overdamped

[impact]
x_max = 0.15          # cells with centroid x <= 0.15 m start closed

[time]
dt = 2.0e-3           # [s]
t_end = 0.5           # [s]

[stop]
front_reached = "end"
front_stalled = 50

[output]
snapshots = [0.01, 0.03, 0.05]
every = 10            # a VTU frame every 10 steps, and always the final state
vtu = true

[model]
kind = "lattice"      # the sheet as the lattice of its cells (docs/structure_models.md)
cell_size = 0.027     # [m] the cell's L (samm cell's default); no mesh to choose
"""


def run_tutorial(out: Path, log_level: str = "WARNING") -> dict[str, Any]:
    """Run the four steps into ``out``; returns what each found (and raises on failure).

    Returns
    -------
    dict
        ``cell`` (verdict and features in W units, Pa), ``well`` (the fitted chi's
        features, Pa), ``summary`` (``summary.json`` of the simulation) and ``vtu_times``
        (the times of the ``fields.pvd`` frames, s).
    """
    out = Path(out)
    cell_dir, fit_dir, sim_dir = out / "cell", out / "fit", out / "sim"
    lv = ["--log-level", log_level]
    # 1. the cell
    if samm([*lv, "cell", "--out", str(cell_dir), *CELL_ARGS]) != 0:
        raise RuntimeError("samm cell failed; see its log")
    curve = json.loads((cell_dir / "curve.json").read_text())
    # 2. its double well
    if samm([*lv, "fit", str(cell_dir), "--out", str(fit_dir), *FIT_ARGS]) != 0:
        raise RuntimeError("samm fit failed; see its log")
    well = json.loads((fit_dir / "double_well.json").read_text())
    # 3. the scene, by hand (here from the template above)
    scene = out / "my_strip.toml"
    scene.write_text(SCENE)  # out/my_strip.toml beside out/fit/
    # 4. the simulation
    if samm([*lv, "simulate", str(scene), "--out", str(sim_dir), "--no-progress"]) != 0:
        raise RuntimeError("samm simulate failed; see summary.json")
    summary = json.loads((sim_dir / "summary.json").read_text())
    pvd = ET.parse(sim_dir / "fields.pvd").getroot()
    times = [float(d.get("timestep")) for d in pvd.iter("DataSet")]
    return {"cell": {"verdict": curve["verdict"], **curve["features_W"]},
            "well": well, "summary": summary, "vtu_times": times}


def describe(found: dict[str, Any]) -> str:
    """What the chain found, in a few lines with units."""
    c, s = found["cell"], found["summary"]
    f = found["well"].get("features") or {}
    bal = s["energy"]["balance"]

    def q(x: Any, unit: str = "") -> str:
        return "null" if x is None else f"{x:.4g}{' ' + unit if unit else ''}"

    return "\n".join([
        f"cell: {c['verdict']}, eps_b = {q(c['eps_b'])}, W_b = {q(c['W_b'], 'Pa')}, "
        f"eps_s = {q(c['eps_s'])}, W_s = {q(c['W_s'], 'Pa')}",
        f"fit: chi coefficients {found['well']['coeffs']} Pa"
        + (f", chi_s = {q(f.get('chi_s'), 'Pa')}" if f else ""),
        f"simulation: {s['status']} ({s['stop_reason']}), front velocity "
        f"{q(s['front']['velocity'], 'm/s')}, width {q(s['front']['width'], 'm')}, "
        f"t_final {q(s['t_final'], 's')}",
        f"energy balance: released {q(bal['released'], 'J/m')}, dissipated "
        f"{q(bal['dissipated'], 'J/m')}, relative gap {q(bal['relative_gap'])} "
        f"(first order in dt, scale {q(bal['expected_gap_scale'])})",
        f"ParaView: {len(found['vtu_times'])} frames in fields.pvd, the last at "
        f"t = {q(found['vtu_times'][-1], 's')}",
    ])


def main(argv: list[str] | None = None) -> int:
    """Command line: ``--out DIR`` (default ``out/tutorial``)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("out/tutorial"))
    args = p.parse_args(argv)
    print(describe(run_tutorial(args.out, log_level="INFO")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
