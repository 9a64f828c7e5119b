"""The README's timings and headline numbers, from one run of the commands it quotes.

Each case runs one ``samm`` command (or the tutorial script) in a subprocess, as a user
would, into a scratch folder, and records its wall time, its CPU time (user + system of
the process and every process it waited for: ``samm run``'s cell workers), the load
average before and after it, its exit status and the numbers it reported (read from the
files it wrote). The record states the machine (CPU model, cores, Python, numpy, the
commit) once. ::

    python benchmarks/readme_numbers.py --out benchmarks/results/readme_numbers.json
    python benchmarks/readme_numbers.py --from RECORD.json --write-readme README.md

The second form rewrites the README's generated blocks (between ``<!-- numbers:NAME -->``
and ``<!-- /numbers:NAME -->``) from that record and nothing else, so every number and
time in them comes from the same run. ``--only CASE`` (repeatable) runs some cases.
On a shared 2-core machine at load 5-11 the whole run took 28 minutes of wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
SCENES = ("strip", "bending", "accelerating", "serpentine", "timed_comb", "or_gate")


def _json(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text(encoding="utf-8"))


def _summary(out: Path) -> dict[str, Any]:
    s = _json(out / "summary.json")
    est = (s.get("front") or {}).get("velocity_error_estimate") or {}
    return {
        "status": s.get("status"),
        "stop_reason": s.get("stop_reason"),
        "velocity": (s.get("front") or {}).get("velocity"),
        "width": (s.get("front") or {}).get("width"),
        "error_estimate": est.get("total"),
        "steps": s.get("steps"),
        "t_final": s.get("t_final"),
        "monitors": s.get("monitors"),
        "notes": len(s.get("notes") or []),
    }


def _cell(out: Path) -> dict[str, Any]:
    c = _json(out / "curve.json")
    return {"verdict": c.get("verdict"), **(c.get("features_W") or {})}


def _fit(out: Path) -> dict[str, Any]:
    w = _json(out / "double_well.json")
    f = _json(out / "fit.json")
    return {"chosen": f.get("chosen"), "c2": w["coeffs"][0], "features": w.get("features")}


def _run(out: Path) -> dict[str, Any]:
    r = _json(out / "report.json")
    sim = r.get("simulation") or {}
    cells = []
    for c in r.get("cells", []):
        row = {
            k: c.get(k)
            for k in ("name", "source", "fit_chosen", "chi_b", "chi_s", "barrier", "eps_s")
        }
        row["c2"] = (c.get("coeffs") or [None])[0]
        row["mu_open"] = (c.get("handover") or {}).get("mu_open")
        row["fea_wall_s"] = c.get("fea_wall_s")
        row["cached"] = c.get("cached")
        cells.append(row)
    closed = (r.get("scene_handover") or {}).get("compare") or {}
    other = out / "simulation_closed" / "summary.json"
    v_other = (_json(other).get("front") or {}).get("velocity") if other.is_file() else None
    return {
        "velocity": sim.get("velocity"),
        "width": sim.get("width"),
        "status": sim.get("status"),
        "steps": sim.get("steps"),
        "error_estimate": (sim.get("velocity_error_estimate") or {}).get("total"),
        "cells": cells,
        "wall_s_reported": r.get("wall_s"),
        "compare_mu": closed.get("mu_state"),
        "velocity_compare_mu": v_other,
    }


def _tutorial(out: Path) -> dict[str, Any]:
    return {
        "cell": _cell(out / "cell"),
        "fit": _fit(out / "fit"),
        "simulation": _summary(out / "sim"),
    }


def cases(tmp: Path) -> dict[str, tuple[list[str], Callable[[], dict[str, Any]] | None]]:
    """Case name -> (command line, how to read its numbers afterwards)."""
    samm = [sys.executable, "-m", "pipelines.cli"]
    c: dict[str, tuple[list[str], Callable[[], dict[str, Any]] | None]] = {
        "version": ([*samm, "--version"], None),
        "cell": ([*samm, "cell", "--out", str(tmp / "cell")], lambda: _cell(tmp / "cell")),
        "fit": (
            [*samm, "fit", str(tmp / "cell"), "--out", str(tmp / "fit")],
            lambda: _fit(tmp / "fit"),
        ),
    }
    for name in SCENES:
        o = tmp / "scenes" / name
        c[f"simulate:{name}"] = (
            [
                *samm,
                "simulate",
                str(ROOT / "scenes" / f"{name}.toml"),
                "--out",
                str(o),
                "--no-progress",
            ],
            lambda o=o: _summary(o),
        )
    run = tmp / "run"
    c["run:cold"] = ([*samm, "run", "--out", str(run)], lambda: _run(run))
    c["run:cached"] = ([*samm, "run", "--out", str(run)], lambda: _run(run))
    c["tutorial"] = (
        [
            sys.executable,
            str(ROOT / "examples" / "ex03_tutorial.py"),
            "--out",
            str(tmp / "tutorial"),
        ],
        lambda: _tutorial(tmp / "tutorial"),
    )
    return c


def machine() -> dict[str, Any]:
    """The machine and the code the numbers belong to."""
    import numpy

    from core.provenance import git_describe

    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": model or platform.processor(),
        "cores": os.cpu_count(),
        "system": platform.platform(),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "commit": git_describe(),
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }


def run_case(
    argv: list[str], read: Callable[[], dict[str, Any]] | None, log: Path
) -> dict[str, Any]:
    """Run one command; its wall and CPU seconds, load, status and numbers."""
    load0 = os.getloadavg()
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    with log.open("w") as fh:
        rc = subprocess.run(
            argv, cwd=ROOT, stdout=fh, stderr=subprocess.STDOUT, check=False
        ).returncode
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    rec: dict[str, Any] = {
        "argv": [Path(a).name if a == sys.executable else a for a in argv],
        "rc": rc,
        "wall_s": wall,
        "cpu_s": cpu,
        "load_before": load0[0],
        "load_after": os.getloadavg()[0],
    }
    if read is not None and rc == 0:
        try:
            rec["numbers"] = read()
        except (OSError, KeyError, ValueError) as exc:
            rec["numbers_error"] = f"{type(exc).__name__}: {exc}"
    return rec


# -- the README's generated blocks -----------------------------------------------------------------
def _f(x: Any, fmt: str = ".4g") -> str:
    return "-" if x is None else format(x, fmt)


def _t(seconds: float) -> str:
    return f"{seconds:.1f}" if seconds < 10 else f"{seconds:.0f}"


def _load(rec: dict[str, Any]) -> str:
    return f"{rec['load_before']:.1f} / {rec['load_after']:.1f}"


def blocks(data: dict[str, Any]) -> dict[str, str]:
    """Markdown of each generated README block, from one record."""
    m, c = data["machine"], data["cases"]
    out: dict[str, str] = {}
    mach = (
        f"{m['cpu']}, {m['cores']} cores, Python {m['python']}, numpy {m['numpy']}, "
        f"commit {m['commit']}, {m['date']}"
    )
    rows = [
        "| command | wall [s] | CPU [s] | load before / after | what it reported |",
        "|---|---|---|---|---|",
    ]
    for name, rec in c.items():
        n = rec.get("numbers") or {}
        what = f"exit {rec['rc']}" if rec["rc"] else ""
        if name == "cell" and n:
            what = (
                f"{n['verdict']}: eps_b {_f(n['eps_b'])}, W_b {_f(n['W_b'])} Pa, eps_s "
                f"{_f(n['eps_s'])}, W_s {_f(n['W_s'])} Pa"
            )
        elif name == "fit" and n:
            what = f"{n['chosen']}, c2 = {_f(n['c2'])} Pa"
        elif name.startswith("simulate:") and n:
            what = (
                f"{n['status']}, v = {_f(n['velocity'])} m/s, width {_f(n['width'], '.3g')}"
                f" m, {n['steps']} steps"
            )
            bends = [
                m["max_abs_deg"]
                for m in (n.get("monitors") or {}).values()
                if isinstance(m, dict) and m.get("kind") == "bend_angle"
            ]
            if bends:
                what += f", largest bend {max(bends):.3g} deg"
        elif name.startswith("run:") and n:
            what = f"{n['status']}, v = {_f(n['velocity'])} m/s"
            fea = [x for x in n["cells"] if x["source"] == "fea"]
            if name == "run:cached" and not all(x.get("cached") for x in fea):
                what += (
                    "; its cells were recomputed, not read from the cache (the cell "
                    "code changed between the two runs)"
                )
        elif name == "tutorial" and n:
            what = f"{n['simulation']['status']}, v = {_f(n['simulation']['velocity'])} m/s"
        label = " ".join(rec["argv"][1:]).replace(str(ROOT) + "/", "")
        # a record made in another checkout: its paths relative to that checkout's root
        label = re.sub(r"\S*/((?:scenes|examples)/\S+)", r"\1", label)
        label = re.sub(r"--out \S+", "--out DIR", label).replace("-m pipelines.cli", "samm")
        label = re.sub(r"\S*/readme_numbers_[^/\s]+/(\S+)", r"DIR/\1", label)
        label = f"`{label}`" + {"run:cold": " (first run)", "run:cached": " (again, same DIR)"}.get(
            name, ""
        )
        rows.append(
            f"| {label} | {_t(rec['wall_s'])} | {_t(rec['cpu_s'])} | {_load(rec)} | {what} |"
        )
    total_wall = sum(r["wall_s"] for r in c.values())
    total_cpu = sum(r["cpu_s"] for r in c.values())
    rows.append(f"| the whole run | {total_wall / 60:.0f} min | {total_cpu / 60:.0f} min | | |")
    out["timings"] = "\n".join(
        [
            f"One run of `python benchmarks/readme_numbers.py` ({mach}; "
            "`benchmarks/results/readme_numbers.json`). CPU is user + system time of the "
            "command and its worker processes; the load average (1 min) before and after each "
            "says how busy the machine was: wall times at load L on 2 cores are up to L/2 times "
            "the idle ones, CPU times carry over.",
            "",
            *rows,
        ]
    )
    strip = (c.get("simulate:strip") or {}).get("numbers")
    if strip:
        out["strip"] = (
            f"`samm simulate scenes/strip.toml` runs the Fig. 3A strip: its front "
            f"runs at {_f(strip['velocity'], '.3g')} m/s and is "
            f"{_f(strip['width'], '.3g')} m wide, the run's own time-error "
            f"estimate {100 * strip['error_estimate']:.1f} %"
        )
    run = (c.get("run:cold") or {}).get("numbers")
    if run:
        cells = [x for x in run["cells"] if x["source"] == "fea"]
        out["run"] = (
            "The cells' fits (`auto`): "
            + "; ".join(
                f"{x['name']}: {x['fit_chosen']}, c2 = {_f(x['c2'], '.3g')} Pa, "
                f"chi_s = {_f(x['chi_s'], '.3g')} Pa, mu (open) = "
                f"{_f(x['mu_open'] / 1e3 if x['mu_open'] else None, '.3g')} kPa"
                for x in cells
            )
            + f". The front crosses the strip at {_f(run['velocity'], '.4g')} m/s "
            f"({run['status']}, time-error estimate {100 * (run['error_estimate'] or 0):.1f} "
            "%)"
            + (
                f"; with the {run['compare_mu']}-state mu at "
                f"{_f(run['velocity_compare_mu'], '.4g')} m/s"
                if run.get("velocity_compare_mu")
                else ""
            )
            + "."
        )
    return out


def write_readme(path: Path, data: dict[str, Any]) -> list[str]:
    """Replace the README's generated blocks; returns the names replaced."""
    text = path.read_text(encoding="utf-8")
    done = []
    for name, md in blocks(data).items():
        pat = re.compile(
            rf"(<!-- numbers:{re.escape(name)} -->)(.*?)(<!-- /numbers:"
            rf"{re.escape(name)} -->)",
            re.S,
        )
        if pat.search(text):
            text = pat.sub(lambda mo, md=md: f"{mo.group(1)}\n{md}\n{mo.group(3)}", text)
            done.append(name)
    path.write_text(text, encoding="utf-8")
    return done


def main(argv: list[str] | None = None) -> int:
    """Run the cases into a scratch folder (or read a record) and write the JSON record."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--out", type=Path, default=ROOT / "benchmarks" / "results" / "readme_numbers.json"
    )
    ap.add_argument("--only", action="append", default=[], help="run only these cases")
    ap.add_argument(
        "--from", dest="source", type=Path, default=None, help="read this record instead of running"
    )
    ap.add_argument("--write-readme", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.source is not None:
        data = json.loads(args.source.read_text(encoding="utf-8"))
    else:
        data = {"machine": machine(), "cases": {}}
        with tempfile.TemporaryDirectory(prefix="readme_numbers_") as d:
            tmp = Path(d)
            for name, (cmd, read) in cases(tmp).items():
                if args.only and name not in args.only:
                    continue
                rec = run_case(cmd, read, tmp / f"{name.replace(':', '_')}.log")
                data["cases"][name] = rec
                print(
                    f"{name}: rc {rec['rc']}, wall {rec['wall_s']:.1f} s, cpu "
                    f"{rec['cpu_s']:.1f} s, load {_load(rec)}",
                    flush=True,
                )
                args.out.parent.mkdir(parents=True, exist_ok=True)
                args.out.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    if args.write_readme is not None:
        print("replaced:", ", ".join(write_readme(args.write_readme, data)) or "nothing")
    return 0


if __name__ == "__main__":
    sys.exit(main())
