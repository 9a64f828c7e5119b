"""The path of a (possibly stopped) cell run, read back from its progress log.

A run stopped by hand writes no curve; its log still holds every converged point. Two
log formats are read:

- ``benchmarks/bench_plastic.py --verbose``: a ``cellfea.solver.path`` step line (branch, eps to
  six digits, W, branch-switch mark) followed by the ``__main__ point`` line of the same
  point (``Pi``, ``trP``, ``stored``, ``dissipated`` per unit sheet thickness [J/m] and the
  point's largest equivalent plastic strain);
- ``samm cell``: the step lines only (eps, W, switch).

Writes ``{eps, W_Pa, branch, switch}`` and, from a bench log, ``trP_Pa``, ``stored_Pa``,
``dissipated_Pa``, ``alpha_max`` (energies and stresses divided by the cell area) as one
JSON file. Run: ``python benchmarks/plastic_log.py LOG OUT.json --what "..."``.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path
from typing import Any

_STEP = re.compile(
    r"step (\d+) branch (\d+) eps ([-+0-9.eE]+) W ([-+0-9.eE]+) Pa iters (\d+).*?(BRANCH SWITCH)?$"
)
_POINT = re.compile(
    r"point eps ([-+0-9.eE]+) Pi ([-+0-9.eE]+) alpha_max ([-+0-9.eE]+) trP ([-+0-9.eE]+) "
    r"stored ([-+0-9.eEnaN]+) dissipated ([-+0-9.eEnaN]+)"
)

# periodic 2L x L cell of the default geometry at L = 0.027 m: sqrt(3) L^2 [m^2]
_CELL_AREA = 3.0**0.5 * 0.027**2


def read_log(path: Path, area: float = _CELL_AREA) -> dict[str, Any]:
    """The converged points of a run's log, in path order (see the module docstring)."""
    out: dict[str, list] = {k: [] for k in ("eps", "W_Pa", "branch", "switch", "iters")}
    pts: dict[str, list] = {k: [] for k in ("trP_Pa", "stored_Pa", "dissipated_Pa",
                                            "alpha_max")}  # fmt: skip
    pending = False
    for line in path.read_text().splitlines():
        m = _STEP.search(line)
        if m:
            out["eps"].append(float(m.group(3)))
            out["W_Pa"].append(float(m.group(4)))
            out["branch"].append(int(m.group(2)))
            out["switch"].append(m.group(6) is not None)
            out["iters"].append(int(m.group(5)))
            pending = True
            continue
        p = _POINT.search(line)
        if p and pending:  # the start point has no step line: skipped
            pts["trP_Pa"].append(float(p.group(4)) / area)
            pts["stored_Pa"].append(float(p.group(5)) / area)
            pts["dissipated_Pa"].append(float(p.group(6)) / area)
            pts["alpha_max"].append(float(p.group(3)))
            pending = False
    res: dict[str, Any] = dict(out)
    if pts["trP_Pa"]:
        n = min(len(out["eps"]), len(pts["trP_Pa"]))
        res = {k: v[:n] for k, v in res.items()} | {k: v[:n] for k, v in pts.items()}
    return res


def main() -> None:
    """Parse the log and write the JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--what", default="", help="what the run was (recorded in the file)")
    args = ap.parse_args()
    data = {"what": args.what, "log": args.log.name, "cell_area_m2": _CELL_AREA}
    data |= read_log(args.log)
    args.out.write_text(json.dumps(data, separators=(",", ":")))


if __name__ == "__main__":
    main()
