r"""Fig. 4E-G: the logic table of the soft mechanical OR gate (``scenes/or_gate.toml``).

A tuning fork: inputs A (top) and B (bottom) meet in a junction that feeds one output
branch. Open cells are the gate's rest state; an impact closes an input's left end and
the transition front carries the signal. Each input ends in a narrow neck next to the
junction, behind a band of higher-barrier cells; a rigid defect (stiff bars) sits at the
crotch in cells of a still higher barrier. A front from an input crosses its band (the
closed input behind it drives it; the narrow open neck ahead hardly resists) and runs
through the junction into the output; a front coming back from the junction through the
other input's neck meets that input's band with the wide open input ahead of it and
stops. So the output switches exactly when A or B (or both) are impacted, and a front from
one input does not run back up the other.

The shipped gate is the lattice of the sheet's cells (``[model] kind = "lattice"``,
5586 cells, dt under error control: a minute or two of CPU per impacted case on 2
cores), so importing the module runs the four cases of the paper's Eq. 5 gate on a coarse
mesh (``scenes/eq5/or_gate.toml``, ``TABLE``, about 30 s at 0.05 m: the necks' corners lie
on a 0.05 m grid, so no coarser crossed mesh fits); as a script it writes each case's
files and the table of the shipped gate::

    python examples/ex02_or_table.py --out out/or_table

Eq. 5's table holds on the 0.05 m mesh only (its direction effect is lost at 0.025 m);
the shipped lattice gate's table and its bands' window: ``benchmarks/lattice.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
from pathlib import Path

from continuum.scene import load_scene
from continuum.studies import logic_table

SCENE = Path(__file__).resolve().parents[1] / "scenes" / "or_gate.toml"
SCENE_EQ5 = SCENE.parent / "eq5" / "or_gate.toml"


def scene_at(mesh_size: float = 0.05, scene: Path = SCENE_EQ5):
    """The OR gate ``scene`` on a crossed mesh of ``mesh_size`` [m].

    The default is Eq. 5's gate at 0.05 m (6 elements across a branch).
    """
    s = load_scene(scene)
    return dataclasses.replace(s, geometry=dataclasses.replace(s.geometry, mesh_size=mesh_size))


TABLE = logic_table(scene_at())

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/or_table"))
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    args.out.mkdir(parents=True, exist_ok=True)
    lt = logic_table(load_scene(SCENE), args.out)
    logging.getLogger(__name__).info("OR table (1 = impacted input / switched region):\n%s\n"
                                     "switched fractions %s", lt.markdown(), lt.fractions)
