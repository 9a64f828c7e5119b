"""The search of ``samm design``: evaluate designs (cached, in parallel), optimise, plot.

A design is a vector ``x`` of family values (open-state energies chi(eps_s) [Pa] of the
paper's quartic family, or a cell dimension over L of a map family), one per
:class:`pipelines.design_target.Variable`. :func:`design_scene` puts the family's wells
into the base scene (:func:`dataclasses.replace`, no TOML round trip); one evaluation runs
the objective's cases (:func:`continuum.simulate.simulate`) and measures them.

:class:`Evaluator` keeps every evaluation on disk (``DIR/cache/evaluations/KEY.json``,
KEY the hash of the design's scene, the objective and the code of ``core``,
``continuum`` and ``fitting``), so that an interrupted search resumes and a repeated one
computes nothing; the designs it has not seen run in parallel on a
:mod:`fitting.maps.executors` executor (processes, or Dask with a scheduler address).

:func:`search` minimises ``(error / tolerance)^2`` over the variables scaled to ``[0, 1]``
(squared: smooth where a signed measure crosses its target, so that line searches
interpolate it)
with a bounded derivative-free method of :mod:`scipy.optimize` (``nelder-mead``,
``powell``, ``differential-evolution``), or solves for the objective's residuals with
:func:`scipy.optimize.least_squares` (``least-squares``: a forward-difference Jacobian
evaluated as one parallel batch), and stops at the first evaluation within the
tolerance. A logic objective (true or false, no distance) is searched by
:func:`window_search` instead: the window of the one variable where the table holds,
bracketed to the tolerance, and its middle.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from continuum.scene import Scene
from continuum.simulate import simulate
from core.jsonio import atomic_write_text, jsonable
from fitting.maps import Executor, code_version
from pipelines.design_objectives import Objective
from pipelines.design_target import DesignTarget

__all__ = ["Evaluation", "Evaluator", "SearchResult", "design_scene", "evaluate_point",
           "plot_convergence", "search", "window_search"]

logger = logging.getLogger(__name__)

PENALTY = 1.0e12  # loss of an evaluation without a number (no front, a failed run) [-]
CODE_PACKAGES = ("core", "continuum", "fitting")


def design_scene(target: DesignTarget, x: Sequence[float]) -> Scene:
    """The base scene with the wells the variables ``x`` set (:meth:`DesignTarget.wells`)."""
    return replace(target.scene, designs={**target.scene.designs, **target.wells(x)})


def evaluate_point(params: dict[str, Any]) -> dict[str, Any]:
    """Executor entry point: run ``params["objective"]``'s cases of ``params["scene"]``."""
    scene: Scene = params["scene"]
    objective: Objective = params["objective"]
    runs = {label: simulate(s, None, progress=False) for label, s in objective.cases(scene)}
    return objective.measure(runs)


evaluate_point.code_packages = CODE_PACKAGES  # type: ignore[attr-defined]


@dataclass(frozen=True)
class Evaluation:
    """One evaluated design.

    Attributes
    ----------
    index
        Its place in this search (0-based).
    x
        The family value per variable (its ``unit``).
    measured
        The objective's :meth:`~pipelines.design_objectives.Objective.measure`.
    error
        Distance from the target in the objective's unit (``inf``: no number).
    cached
        Read from the cache rather than computed now.
    wall_s
        Wall time of its computation [s] (when it was computed).
    failure
        The error of a run that raised, else ``None``.
    """

    index: int
    x: tuple[float, ...]
    measured: dict[str, Any]
    error: float
    cached: bool
    wall_s: float
    failure: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {"index": self.index, "x": list(self.x), "measured": self.measured,
                "error": None if not math.isfinite(self.error) else self.error,
                "cached": self.cached, "wall_s": self.wall_s, "failure": self.failure}


@dataclass
class Evaluator:
    """Evaluates designs of ``target`` with a disk cache and an optional executor.

    Parameters
    ----------
    target
        The checked target.
    cache_dir
        Folder of the evaluation cache (created on demand).
    executor
        Runs the uncached designs of a batch of two or more; ``None``: this process.
    budget
        Evaluations the progress bar counts to.
    """

    target: DesignTarget
    cache_dir: Path
    executor: Executor | None = None
    budget: int = 0
    history: list[Evaluation] = field(default_factory=list)
    version: str = field(default_factory=lambda: code_version(CODE_PACKAGES))

    def __post_init__(self) -> None:
        self.cache_dir = Path(self.cache_dir)
        self._bar = tqdm(total=self.budget or None, desc="designs", unit="eval",
                         disable=None, leave=False)

    @property
    def computed(self) -> int:
        """Evaluations computed in this search (not read from the cache)."""
        return sum(not e.cached for e in self.history)

    def key(self, scene: Scene) -> str:
        """Cache key of a design's scene under this objective and code."""
        blob = json.dumps(jsonable({"scene": scene.to_dict(),
                                    "objective": self.target.objective.to_dict(),
                                    "version": self.version}), sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:24]

    def evaluate(self, xs: Sequence[Sequence[float]]) -> list[Evaluation]:
        """Evaluate a batch of designs (cached ones are read, the rest computed)."""
        scenes = [design_scene(self.target, x) for x in xs]
        keys = [self.key(s) for s in scenes]
        found: dict[int, tuple[dict[str, Any], float, str | None, bool]] = {}
        todo = []
        for k, key in enumerate(keys):
            hit = self._read(key)
            if hit is not None:
                found[k] = (*hit, True)
            elif key in (keys[j] for j in todo):
                continue  # the same design twice in one batch: computed once
            else:
                todo.append(k)
        for k, (measured, wall, failure) in self._compute([scenes[k] for k in todo], todo):
            self._write(keys[k], xs[k], measured, wall, failure)
            found[k] = (measured, wall, failure, False)
        out = []
        for k, x in enumerate(xs):
            if k not in found:  # a duplicate of an earlier design in this batch
                found[k] = (*self._read(keys[k]), True)  # type: ignore[misc]
            measured, wall, failure, cached = found[k]
            err = math.inf if failure else self.target.objective.error(measured)
            ev = Evaluation(len(self.history), tuple(float(v) for v in x), measured, err,
                            cached, wall, failure)
            self.history.append(ev)
            out.append(ev)
            self._bar.update(1)
            self._bar.set_postfix(error=f"{err:.3g}", cached=cached)
            logger.debug("design %s: error %.4g %s", ev.x, err, "(cached)" if cached else "")
        return out

    def close(self) -> None:
        """Close the progress bar."""
        self._bar.close()

    def _compute(self, scenes: list[Scene], idx: list[int]
                 ) -> Iterator[tuple[int, tuple[dict[str, Any], float, str | None]]]:
        """Yield each design's outcome as it finishes (the caller caches it at once)."""
        obj = self.target.objective
        if not scenes:
            return
        if self.executor is None or len(scenes) == 1:
            for k, s in zip(idx, scenes, strict=True):
                t0 = time.perf_counter()
                try:
                    m = evaluate_point({"scene": s, "objective": obj})
                    yield k, (m, time.perf_counter() - t0, None)
                except (ValueError, RuntimeError, ArithmeticError) as exc:
                    yield k, ({}, time.perf_counter() - t0, f"{type(exc).__name__}: {exc}")
            return
        items = [{"scene": s, "objective": obj} for s in scenes]
        for j, rec in self.executor.run(evaluate_point, items):
            if rec.ok:
                yield idx[j], (rec.result, rec.wall_s, None)
            elif rec.cacheable:
                yield idx[j], ({}, rec.wall_s, rec.error)
            else:  # the executor failed, not the design: not cached, counted as no number
                raise RuntimeError(f"design evaluation: executor failure: {rec.error}")

    def _path(self, key: str) -> Path:
        return self.cache_dir / f"{key}.json"

    def _read(self, key: str) -> tuple[dict[str, Any], float, str | None] | None:
        p = self._path(key)
        if not p.is_file():
            return None
        try:
            d = json.loads(p.read_text())
            return dict(d["measured"]), float(d["wall_s"]), d.get("failure")
        except (OSError, ValueError, KeyError, TypeError) as exc:
            logger.warning("ignoring cache entry %s (recomputing): %s", p, exc)
            return None

    def _write(self, key: str, x: Sequence[float], measured: dict[str, Any], wall: float,
               failure: str | None) -> None:
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self._path(key), json.dumps(jsonable({
            "x": [float(v) for v in x], "variables": [v.design for v in self.target.variables],
            "measured": measured, "wall_s": wall, "failure": failure,
            "version": self.version}), indent=1) + "\n")


# -- the search ------------------------------------------------------------------------------
@dataclass(frozen=True)
class SearchResult:
    """Outcome of :func:`search`.

    Attributes
    ----------
    best
        The evaluation chosen (the smallest error; for a logic objective, the window's
        middle).
    reached
        Whether it is within the tolerance (and, for a logic objective, the window's
        half-width reaches the margin asked for).
    method
        The search method.
    history
        Every evaluation, in order.
    window
        Logic objectives: ``{"lo", "hi", "lo_bracket", "hi_bracket", "margin"}`` (the
        variable's unit).
    """

    best: Evaluation
    reached: bool
    method: str
    history: tuple[Evaluation, ...]
    window: dict[str, Any] | None = None


class _Reached(Exception):
    """Raised by the objective wrapper at the first design within the tolerance."""

    def __init__(self, ev: Evaluation) -> None:
        self.ev = ev


class _Spent(Exception):
    """Raised by the objective wrapper when the evaluation budget is spent."""


def search(target: DesignTarget, evaluator: Evaluator) -> SearchResult:
    """Search the design space of ``target``: scipy's method, or the window of a logic table."""
    if target.objective.window:
        return window_search(target, evaluator)
    from scipy import optimize

    tol = target.objective.tolerance
    lo = np.array([v.lo for v in target.variables])
    hi = np.array([v.hi for v in target.variables])
    n = lo.size
    budget = target.search.max_evaluations
    u0 = (np.array([v.start for v in target.variables]) - lo) / (hi - lo)

    def to_x(u: Any) -> list[float]:
        return list(lo + np.clip(np.asarray(u, dtype=float), 0.0, 1.0) * (hi - lo))

    def losses(us: Sequence[Any]) -> list[float]:
        room = budget - len(evaluator.history)
        if room <= 0:
            raise _Spent
        evs = evaluator.evaluate([to_x(u) for u in us[:room]])
        for ev in evs:
            if ev.error <= tol:
                raise _Reached(ev)
        out = [(ev.error / tol) ** 2 if math.isfinite(ev.error) else PENALTY for ev in evs]
        return out + [PENALTY] * (len(us) - len(out))

    method = target.search.method
    bounds = [(0.0, 1.0)] * n
    try:
        if method == "nelder-mead":
            step = np.where(u0 < 0.5, 0.1, -0.1)  # into the box from the start
            simplex = np.vstack([u0, u0 + np.diag(step)])
            losses(list(simplex))  # the first simplex in parallel (then read from the cache)
            optimize.minimize(lambda u: losses([u])[0], u0, method="Nelder-Mead",
                              bounds=bounds, options={"initial_simplex": simplex,
                                                      "maxfev": budget, "xatol": 1e-4,
                                                      "fatol": 0.01})
        elif method == "powell":
            optimize.minimize(lambda u: losses([u])[0], u0, method="Powell", bounds=bounds,
                              options={"maxfev": budget, "xtol": 1e-4, "ftol": 1e-3})
        elif method == "least-squares":
            _least_squares(target, evaluator, u0, to_x, budget)
        else:
            pop = max(5, 2 * target.search.workers)
            optimize.differential_evolution(
                lambda u: losses([u])[0], bounds, x0=u0, seed=target.search.seed,
                popsize=max(1, math.ceil(pop / n)), maxiter=max(1, budget // pop),
                polish=False, updating="deferred", tol=0.0,
                workers=lambda _f, us: losses(list(us)))
    except _Reached:
        pass
    except _Spent:
        logger.warning("search: the budget of %d evaluations is spent", budget)
    hist = tuple(evaluator.history)
    best = min(hist, key=lambda e: e.error)
    return SearchResult(best=best, reached=best.error <= tol, method=method, history=hist)


FD_STEP = 0.05  # finite-difference step of least-squares, in the scaled variables [-]
NO_NUMBER = 1.0e3  # residual of a run without a number, in tolerances [-]


def _least_squares(target: DesignTarget, evaluator: Evaluator, u0: Any, to_x: Any,
                   budget: int) -> None:
    """Bounded least squares on the objective's residuals, the Jacobian in one batch.

    :func:`scipy.optimize.least_squares` (``dogbox``: a rectangular trust region inside
    the bounds [0, 1], full Gauss-Newton steps where they fit) on the residuals over
    the tolerance; its Jacobian is a forward difference of step :data:`FD_STEP` (into
    the box), whose ``n`` designs are evaluated as one parallel batch. Raises
    :class:`_Reached` at the first design within the tolerance, :class:`_Spent` when the
    budget is spent.
    """
    from scipy import optimize

    tol = target.objective.tolerance
    memo: dict[tuple[float, ...], Any] = {}

    def batch(us: list[Any]) -> list[Any]:
        todo = [u for u in us if tuple(u) not in memo]
        room = budget - len(evaluator.history)
        if todo and room < len(todo):
            raise _Spent
        for u, ev in zip(todo, evaluator.evaluate([to_x(u) for u in todo]), strict=True):
            if ev.error <= tol:
                raise _Reached(ev)
            r = np.array(target.objective.residuals(ev.measured) if ev.measured else
                         [math.inf], dtype=float) / tol
            memo[tuple(u)] = np.where(np.isfinite(r), r, NO_NUMBER)
        return [memo[tuple(u)] for u in us]

    def fun(u: Any) -> Any:
        return batch([np.asarray(u, dtype=float)])[0]

    def jac(u: Any) -> Any:
        u = np.asarray(u, dtype=float)
        steps = np.where(u + FD_STEP <= 1.0, FD_STEP, -FD_STEP)
        pts = [np.clip(u + np.eye(u.size)[i] * steps[i], 0.0, 1.0) for i in range(u.size)]
        f0, *fs = batch([u, *pts])
        return np.column_stack([(f - f0) / h for f, h in zip(fs, steps, strict=True)])

    optimize.least_squares(fun, u0, jac=jac, bounds=(0.0, 1.0), method="dogbox",
                           max_nfev=budget, xtol=1e-6, ftol=1e-6)


def window_search(target: DesignTarget, evaluator: Evaluator) -> SearchResult:
    """The window of the one variable where a logic table holds, and its middle.

    A first batch samples the bounds evenly (at least five designs, or two per worker)
    and the start; the run of holding samples around the start (else the longest run)
    gives the window's two edges, each bracketed between a holding and a failing design.
    Each round bisects the open brackets (several points per bracket with more workers)
    until both are within the tolerance or the budget is spent; the design is the middle
    of the holding designs at the edges and its margin their half-distance. A bound with
    no failing design beyond it is an edge of the window as searched.
    """
    v = target.variables[0]
    tol = target.objective.tolerance
    budget = target.search.max_evaluations
    workers = target.search.workers
    n0 = min(budget - 2, max(5, 2 * workers))  # room for the start and the middle
    grid = sorted({*np.linspace(v.lo, v.hi, n0).tolist(), v.start})
    holds: dict[float, bool] = {}
    for ev in evaluator.evaluate([[g] for g in grid]):
        holds[ev.x[0]] = ev.error == 0.0
    xs = sorted(holds)
    ok = [holds[x] for x in xs]
    if not any(ok):
        best = min(evaluator.history, key=lambda e: e.error)
        return SearchResult(best, False, "window", tuple(evaluator.history),
                            {"lo": None, "hi": None, "margin": None})
    runs, k = [], 0
    while k < len(xs):  # runs of consecutive holding samples: [first, last] indices
        if ok[k]:
            j = k
            while j + 1 < len(xs) and ok[j + 1]:
                j += 1
            runs.append((k, j))
            k = j + 1
        else:
            k += 1
    i_s = xs.index(v.start)
    run = next((r for r in runs if r[0] <= i_s <= r[1]),
               max(runs, key=lambda r: xs[r[1]] - xs[r[0]]))
    # brackets (holding side, failing side); None: the bound itself holds
    low = (xs[run[0]], xs[run[0] - 1]) if run[0] > 0 else (xs[0], None)
    high = (xs[run[1]], xs[run[1] + 1]) if run[1] < len(xs) - 1 else (xs[-1], None)
    while len(evaluator.history) < budget - 1:  # the last evaluation is the middle's
        open_ = [b for b in (low, high) if b[1] is not None and abs(b[1] - b[0]) > tol]
        if not open_:
            break
        per = max(1, workers // len(open_))
        room = budget - 1 - len(evaluator.history)
        pts = [h + (f - h) * (j + 1) / (per + 1) for h, f in open_ for j in range(per)][:room]
        for ev in evaluator.evaluate([[p] for p in pts]):
            holds[ev.x[0]] = ev.error == 0.0
        low, high = (_narrow(b, holds) for b in (low, high))
    centre = 0.5 * (low[0] + high[0])
    ev = evaluator.evaluate([[centre]])[0]
    margin = 0.5 * (high[0] - low[0])
    window = {"lo": low[0], "hi": high[0], "lo_bracket": list(low), "hi_bracket": list(high),
              "margin": margin}
    reached = ev.error == 0.0 and margin >= target.objective.margin
    logger.info("window search: the table holds for %s in [%.6g, %.6g] %s (edges within "
                "%s / %s); middle %.6g, margin %.4g", v.design, low[0], high[0], v.unit,
                None if low[1] is None else abs(low[1] - low[0]),
                None if high[1] is None else abs(high[1] - high[0]), centre, margin)
    return SearchResult(ev, reached, "window", tuple(evaluator.history), window)


def _narrow(bracket: tuple[float, float | None], holds: dict[float, bool]
            ) -> tuple[float, float | None]:
    """The bracket after new samples: the first failing sample from the holding side."""
    h, f = bracket
    if f is None:
        return bracket
    inside = sorted((x for x in holds if min(h, f) < x < max(h, f)), key=lambda x: abs(x - h))
    for x in inside:
        if not holds[x]:
            return (h, x)
        h = x
    return (h, f)


# -- the plot --------------------------------------------------------------------------------
def plot_convergence(path: Path, target: DesignTarget, result: SearchResult) -> None:
    """``convergence.png``: error per evaluation (or the logic window's samples)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    hist = result.history
    fig, ax = plt.subplots(figsize=(6.0, 3.8), constrained_layout=True)
    k = np.arange(1, len(hist) + 1)
    obj = target.objective
    if result.window is None:
        err = np.array([e.error for e in hist])
        fin = np.isfinite(err)
        floor = 1e-3 * obj.tolerance
        ax.semilogy(k[fin], np.maximum(err[fin], floor), "o", ms=4, label="evaluation")
        if (~fin).any():
            ax.semilogy(k[~fin], np.full((~fin).sum(), max(err[fin].max(initial=1.0), 1.0)),
                        "x", color="tab:red", label="no number (plotted at the top)")
        best = np.minimum.accumulate(np.where(fin, err, np.inf))
        ok = np.isfinite(best)
        ax.semilogy(k[ok], np.maximum(best[ok], floor), "-", color="k", lw=1,
                    label="best so far")
        ax.axhline(obj.tolerance, color="tab:green", ls="--", lw=1, label="tolerance")
        ax.set_ylabel(f"|achieved - target| [{obj.unit}]")
    else:
        x = np.array([e.x[0] for e in hist])
        good = np.array([e.error == 0.0 for e in hist])
        ax.plot(k[good], x[good], "o", ms=4, color="tab:green", label="table holds")
        ax.plot(k[~good], x[~good], "x", ms=5, color="tab:red", label="table fails")
        w = result.window
        if w.get("lo") is not None:
            ax.axhspan(w["lo"], w["hi"], color="tab:green", alpha=0.12, label="window")
        ax.set_ylabel(f"{target.variables[0].design} [{target.variables[0].unit}]")
    ax.set_xlabel("evaluation")
    ax.set_title(f"{target.name}: {result.method}, {len(hist)} evaluations "
                 f"({sum(not e.cached for e in hist)} computed)")
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=120)
    plt.close(fig)
