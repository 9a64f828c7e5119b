r"""Fig. 3B: front speed and width of the Fig. 3A strip against its width h and mu.

The strip (``scenes/strip.toml``: 3 m long, the paper's quartic
:math:`\chi = 585000 e^2 - 3677630 e^3 + 6041910 e^4` Pa, :math:`\beta` = 200 Pa s) is
closed at its left end; a transition front runs to the right. The paper's claims: the
front's speed and width grow close to linearly with h, and both grow with mu.

Each model of the structure (``docs/structure_models.md``) runs the same cases:
``lattice`` (Eq. 5 on the lattice of the sheet's cells, ``scenes/strip.toml``, the
default), ``eq5`` (Eq. 5 on a mesh, ``scenes/eq5/strip.toml``: its numbers belong to the
mesh) and ``length`` (the length model, ``scenes/length/strip.toml``, adaptive). Run::

    python examples/ex04_front_map.py --out out/front_map            # lattice, minutes
    python examples/ex04_front_map.py --out out/front_map --full     # h 0.1-0.6, mu 0.25-4 MPa
    python examples/ex04_front_map.py --out out/fm --models lattice,eq5,length

It writes ``DIR/front_map.json`` (``rows``: ``{model, h, mu, velocity, width, error}`` in SI
units, with the log-log ``slopes`` of speed and width against h) and ``DIR/front_map.png``.
Importing the module builds the base scenes only (``MODELS``).
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from continuum.front_map import front_map, plot_front_map
from continuum.scene import load_scene

SCENES = Path(__file__).resolve().parents[1] / "scenes"
MODELS = {"lattice": SCENES / "strip.toml", "eq5": SCENES / "eq5" / "strip.toml",
          "length": SCENES / "length" / "strip.toml"}
HS = [0.1, 0.15, 0.2, 0.3, 0.45, 0.6]  # [m]
MUS = [0.5e6, 1.0e6, 2.0e6]  # [Pa]
HS_FULL = [0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6]
MUS_FULL = [0.25e6, 0.5e6, 1.0e6, 2.0e6, 4.0e6]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/front_map"))
    ap.add_argument("--models", default="lattice",
                    help="comma-separated, of " + ", ".join(MODELS) + " (default: lattice)")
    ap.add_argument("--full", action="store_true", help="the paper's whole range of h and mu")
    ap.add_argument("--workers", type=int, default=2, help="parallel runs (default: 2)")
    args = ap.parse_args(argv)
    names = [m.strip() for m in args.models.split(",") if m.strip()]
    bad = [m for m in names if m not in MODELS]
    if bad or not names:
        ap.error(f"--models: unknown {bad}; choose from {list(MODELS)}")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    models = {m: load_scene(MODELS[m]) for m in names}
    hs, mus = (HS_FULL, MUS_FULL) if args.full else (HS, MUS)
    fm = front_map(models, hs, mus, workers=args.workers)
    args.out.mkdir(parents=True, exist_ok=True)
    fm.save(args.out / "front_map.json")
    plot_front_map(fm, args.out / "front_map.png")
    for s in fm.to_dict()["slopes"]:
        logging.getLogger(__name__).info(
            "%s, mu = %g MPa: d ln v / d ln h = %.2f, d ln w / d ln h = %.2f", s["model"],
            s["mu"] / 1e6, s["velocity_vs_h"], s["width_vs_h"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
