r"""Fig. 3E: the largest bend angle of the layered strip over m and delta_chi.

The strip of Fig. 3D (``scenes/bending.toml``: l = 8h, h = 0.3 m) is built of ``m`` equal
horizontal layers whose open-state energy rises from the bottom layer,
:math:`\chi_1(\varepsilon_s)` = 2237.6 Pa (the paper's quartic), to the top layer,
:math:`\chi_m(\varepsilon_s) = \chi_1(\varepsilon_s) + \delta\chi`, in equal steps; all
layers share :math:`\varepsilon_s` = 0.289 and :math:`\chi(\varepsilon_b = 0.16752)` =
3886.1 Pa (:func:`continuum.studies.design_quartic`). Impacted at its left end, the front
runs fastest in the top layer and the strip bends toward its top. The paper's claim: the
bend angle grows with :math:`\delta\chi` and shrinks as m grows at fixed thickness.

Run as a script for the map of the shipped scene (the lattice of the sheet's cells,
``[model] kind = "lattice"``, dt under error control: 12 runs of 15-20 CPU s each) and
its plot; importing the module computes a coarse 2 x 2 map in seconds (``MAP``) of the
paper's Eq. 5 on a coarse mesh (``scenes/eq5/bending.toml`` at 0.075 m)::

    python examples/ex01_bend_map.py --out out/bend_map
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
from pathlib import Path

from continuum.scene import load_scene
from continuum.studies import BendMap, bend_map

SCENE = Path(__file__).resolve().parents[1] / "scenes" / "bending.toml"
SCENE_EQ5 = SCENE.parent / "eq5" / "bending.toml"
MS = [2, 3, 4, 6]
DELTA_CHI = [250.0, 500.0, 1000.0]  # [Pa]


def coarse_scene(mesh_size: float = 0.075):
    """The Eq. 5 bending scene on a crossed mesh of ``mesh_size`` (4 elements across h)."""
    s = load_scene(SCENE_EQ5)
    return dataclasses.replace(s, geometry=dataclasses.replace(s.geometry, mesh_size=mesh_size,
                                                               mesher="crossed"))


MAP = bend_map(coarse_scene(), [2, 4], [250.0, 1000.0])


def plot(bm: BendMap, path: Path) -> None:
    """Bend angle against delta_chi, one line per m (the steady and the largest angle)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.6), constrained_layout=True)
    for i, m in enumerate(bm.m):
        axes[0].plot(bm.delta_chi, bm.max_deg[i], "o-", label=f"m = {m}")
        axes[1].plot(bm.delta_chi, bm.steady_deg[i], "o-", label=f"m = {m}")
    for ax, what in zip(axes, ("largest bend angle", "steady bend angle"), strict=True):
        ax.set_xlabel(r"$\delta\chi = \chi_m(\varepsilon_s) - \chi_1(\varepsilon_s)$ [Pa]")
        ax.set_ylabel(f"{what} [deg]")
        ax.legend(fontsize=8)
    fig.suptitle("Fig. 3E: bend of the layered strip (l = 8h, h = 0.3 m)")
    fig.savefig(path, dpi=130)
    plt.close(fig)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/bend_map"))
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    scene = load_scene(SCENE)
    args.out.mkdir(parents=True, exist_ok=True)
    bm = bend_map(scene, MS, DELTA_CHI, out_dir=args.out)
    plot(bm, args.out / "bend_map.png")
    logging.getLogger(__name__).info("largest bend angle [deg] (rows m = %s, columns "
                                     "delta_chi = %s Pa):\n%s", MS, DELTA_CHI, bm.max_deg)
