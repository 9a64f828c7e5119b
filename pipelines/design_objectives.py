"""Objectives of ``samm design``: the number a structure's runs are measured by.

An objective says which runs one evaluation of a design needs (:meth:`cases`: one run,
or one per row of a logic table), what it reads from them (:meth:`measure`, plain JSON)
and how far that is from the target (:meth:`error`, in the objective's unit; ``inf``
when the runs did not give the number, e.g. no front arrived). Kinds (``[objective]
kind``), registered in :data:`OBJECTIVES`:

``bend``
    the steady bend angle of a ``bend_angle`` monitor [deg]
    (:func:`continuum.studies.steady_bend`; ``measure = "max"``: the monitor's largest
    signed angle instead), Fig. 3D-F;
``arrival``
    arrival times [s] at named ``arrival`` monitors (``times = {b0 = 0.07, ...}``), or
    delays after a reference monitor (``delays = {b4 = 0.005, ...}``, ``reference =
    "b2"``), Fig. 4H-K; the error is the largest deviation;
``speed``
    a front speed profile ``profile = [[x, v], ...]`` [m, m/s] along the probe line
    (:func:`continuum.observables.velocity_profile`, interpolated), Fig. 4A-D;
``logic``
    a logic table ``rows = [{A = 1, B = 0, out = 1, ...}, ...]`` over the scene's
    ``[logic]`` inputs and its ``switched`` monitors, Fig. 4E-G: its error is the number of
    rows that do not hold. The search places the one variable in the middle of the window
    where the table holds and reports its half-width as the margin; ``margin`` [Pa] is the
    half-width asked for, ``tolerance`` [Pa] the resolution of the window's edges.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, ClassVar

import numpy as np

from continuum.scene import Box, Scene
from continuum.simulate import SimulationResult
from continuum.studies import steady_bend
from pipelines.design_readers import number

__all__ = ["OBJECTIVES", "ArrivalObjective", "BendObjective", "LogicObjective", "Objective",
           "SpeedObjective"]


def _check(t: dict[str, Any], allowed: set[str]) -> None:
    unknown = sorted(set(t) - allowed)
    if unknown:
        raise ValueError(f"objective: unknown key(s) {unknown} for kind = {t.get('kind')!r}; "
                         f"allowed keys are {sorted(allowed)}")


def _num(t: dict[str, Any], key: str, lo: float = -math.inf, open_lo: bool = False,
         default: float | None = None) -> float:
    return number(t, key, "objective", lo=lo, open_lo=open_lo, default=default)


def _monitors(scene: Scene, kind: str) -> list[str]:
    return [m.name or f"{m.kind}{i}" for i, m in enumerate(scene.monitors) if m.kind == kind]


def _named(name: Any, scene: Scene, kind: str, where: str) -> str:
    names = _monitors(scene, kind)
    if not isinstance(name, str) or name not in names:
        raise ValueError(f"{where}: the scene has no {kind} monitor named {name!r}; its "
                         f"{kind} monitors are {names}")
    return name


class Objective:
    """Protocol of an objective (see the module docstring); subclasses are frozen dataclasses."""

    kind: ClassVar[str]
    unit: ClassVar[str]
    window: ClassVar[bool] = False  # True: the search brackets a window (logic)
    tolerance: float

    def cases(self, scene: Scene) -> tuple[tuple[str, Scene], ...]:
        """The runs of one evaluation: ``(label, scene)``."""
        return (("run", scene),)

    def measure(self, runs: dict[str, SimulationResult]) -> dict[str, Any]:
        """What the runs give (JSON)."""
        raise NotImplementedError

    def error(self, measured: dict[str, Any]) -> float:
        """Distance from the target in :attr:`unit` (``inf`` without a number)."""
        raise NotImplementedError

    def residuals(self, measured: dict[str, Any]) -> list[float]:
        """Signed deviations from the target (:attr:`unit`): ``error`` is their largest size.

        ``inf`` where the runs gave no number; a true-or-false objective has none.
        """
        raise NotImplementedError(f"objective kind {self.kind!r} has no residuals")

    def to_dict(self) -> dict[str, Any]:
        """design.json's form of the objective."""
        raise NotImplementedError


@dataclass(frozen=True)
class BendObjective(Objective):
    """Bend angle [deg] of a ``bend_angle`` monitor: steady (default) or the largest."""

    target: float
    tolerance: float
    monitor: str = "bend"
    measure_as: str = "steady"
    kind: ClassVar[str] = "bend"
    unit: ClassVar[str] = "deg"

    @classmethod
    def from_table(cls, t: dict[str, Any], scene: Scene) -> BendObjective:
        """Read ``[objective]`` with ``kind = "bend"``."""
        _check(t, {"kind", "target", "tolerance", "monitor", "measure"})
        names = _monitors(scene, "bend_angle")
        mon = _named(t.get("monitor", names[0] if len(names) == 1 else None), scene,
                     "bend_angle", "objective.monitor")
        how = t.get("measure", "steady")
        if how not in ("steady", "max"):
            raise ValueError(f"objective.measure: must be 'steady' or 'max', got {how!r}")
        return cls(target=_num(t, "target"), tolerance=_num(t, "tolerance", 0.0, True),
                   monitor=mon, measure_as=how)

    def measure(self, runs: dict[str, SimulationResult]) -> dict[str, Any]:
        """``{"bend_deg", "max_deg", "status"}``."""
        res = runs["run"]
        steady = steady_bend(res, self.monitor)
        mx = float(res.monitors[self.monitor]["signed_deg"])
        val = steady if self.measure_as == "steady" else mx
        return {"bend_deg": None if math.isnan(val) else val, "max_deg": mx,
                "status": res.status}

    def error(self, measured: dict[str, Any]) -> float:
        """``|bend - target|`` [deg]."""
        return abs(self.residuals(measured)[0])

    def residuals(self, measured: dict[str, Any]) -> list[float]:
        """``[bend - target]`` [deg]."""
        v = measured.get("bend_deg")
        return [math.inf if v is None else float(v) - self.target]

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {"kind": self.kind, "monitor": self.monitor, "measure": self.measure_as,
                "target": self.target, "tolerance": self.tolerance, "unit": self.unit}


@dataclass(frozen=True)
class ArrivalObjective(Objective):
    """Arrival times [s] at ``arrival`` monitors, absolute or after a reference monitor."""

    targets: dict[str, float]
    tolerance: float
    reference: str | None = None
    kind: ClassVar[str] = "arrival"
    unit: ClassVar[str] = "s"

    @classmethod
    def from_table(cls, t: dict[str, Any], scene: Scene) -> ArrivalObjective:
        """Read ``[objective]`` with ``kind = "arrival"``: ``times`` or ``delays``."""
        _check(t, {"kind", "times", "delays", "reference", "tolerance"})
        given = [k for k in ("times", "delays") if k in t]
        if len(given) != 1:
            raise ValueError(f"objective: give exactly one of 'times', 'delays'; got {given}")
        key = given[0]
        table = t[key]
        if not isinstance(table, dict) or not table:
            raise ValueError(f"objective.{key}: expected a table {{monitor = seconds, ...}}")
        ref = None
        if key == "delays":
            ref = _named(t.get("reference"), scene, "arrival", "objective.reference")
        elif "reference" in t:
            raise ValueError("objective.reference: only with 'delays'")
        targets = {}
        for name in table:
            _named(name, scene, "arrival", f"objective.{key}.{name}")
            targets[name] = _num(table, name, lo=0.0 if key == "times" else -math.inf)
        return cls(targets=targets, tolerance=_num(t, "tolerance", 0.0, True), reference=ref)

    def measure(self, runs: dict[str, SimulationResult]) -> dict[str, Any]:
        """``{"times": {monitor: s or None}, "status"}``."""
        res = runs["run"]
        names = set(self.targets) | ({self.reference} if self.reference else set())
        return {"times": {n: res.monitors[n]["time"] for n in sorted(names)},
                "status": res.status}

    def error(self, measured: dict[str, Any]) -> float:
        """Largest ``|time (or delay) - target|`` [s]."""
        return max(abs(r) for r in self.residuals(measured))

    def residuals(self, measured: dict[str, Any]) -> list[float]:
        """``time (or delay) - target`` per monitor of ``targets`` [s]."""
        times = measured["times"]
        t0 = 0.0
        if self.reference is not None:
            if times.get(self.reference) is None:
                return [math.inf] * len(self.targets)
            t0 = float(times[self.reference])
        return [math.inf if times.get(n) is None else float(times[n]) - t0 - v
                for n, v in self.targets.items()]

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        key = "delays" if self.reference else "times"
        return {"kind": self.kind, key: dict(self.targets), "reference": self.reference,
                "tolerance": self.tolerance, "unit": self.unit}


@dataclass(frozen=True)
class SpeedObjective(Objective):
    """Front speed profile ``[[x, v], ...]`` [m, m/s] along the probe line."""

    profile: tuple[tuple[float, float], ...]
    tolerance: float
    kind: ClassVar[str] = "speed"
    unit: ClassVar[str] = "m/s"

    @classmethod
    def from_table(cls, t: dict[str, Any], scene: Scene) -> SpeedObjective:
        """Read ``[objective]`` with ``kind = "speed"``."""
        _check(t, {"kind", "profile", "tolerance"})
        prof = t.get("profile")
        try:
            pts = tuple((float(x), float(v)) for x, v in prof)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"objective.profile: expected [[x, v], ...] [m, m/s], got "
                             f"{prof!r}") from exc
        if not pts or not all(math.isfinite(c) for p in pts for c in p):
            raise ValueError(f"objective.profile: need at least one finite [x, v], got {prof!r}")
        return cls(profile=pts, tolerance=_num(t, "tolerance", 0.0, True))

    def measure(self, runs: dict[str, SimulationResult]) -> dict[str, Any]:
        """``{"velocity_profile": [[x, v], ...], "velocity", "status"}``."""
        res = runs["run"]
        return {"velocity_profile": np.asarray(res.velocity_profile).tolist(),
                "velocity": float(res.velocity), "status": res.status}

    def error(self, measured: dict[str, Any]) -> float:
        """Largest ``|v(x) - v_target|`` [m/s] (``inf`` for an ``x`` outside the measured bins)."""
        return max(abs(r) for r in self.residuals(measured))

    def residuals(self, measured: dict[str, Any]) -> list[float]:
        """``v(x) - v_target`` per profile point [m/s]."""
        vp = np.asarray(measured["velocity_profile"], dtype=float).reshape(-1, 2)
        if vp.shape[0] < 2:
            return [math.inf] * len(self.profile)
        vp = vp[np.argsort(vp[:, 0])]
        return [math.inf if not vp[0, 0] <= x <= vp[-1, 0] else
                float(np.interp(x, vp[:, 0], vp[:, 1])) - v for x, v in self.profile]

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {"kind": self.kind, "profile": [list(p) for p in self.profile],
                "tolerance": self.tolerance, "unit": self.unit}


@dataclass(frozen=True)
class LogicObjective(Objective):
    """A logic table over the scene's ``[logic]`` inputs and its ``switched`` monitors."""

    rows: tuple[tuple[tuple[str, ...], dict[str, bool]], ...]
    margin: float
    tolerance: float
    kind: ClassVar[str] = "logic"
    unit: ClassVar[str] = "rows"
    window: ClassVar[bool] = True

    @classmethod
    def from_table(cls, t: dict[str, Any], scene: Scene) -> LogicObjective:
        """Read ``[objective]`` with ``kind = "logic"`` (``rows``, ``margin``, ``tolerance``)."""
        _check(t, {"kind", "rows", "margin", "tolerance"})
        if scene.logic is None:
            raise ValueError("objective.kind = 'logic': the scene has no [logic] table")
        inputs = tuple(scene.logic.inputs)
        outs = _monitors(scene, "switched")
        rows_t = t.get("rows")
        if not isinstance(rows_t, list) or not rows_t:
            raise ValueError("objective.rows: expected an array of tables {A = 0/1, ..., "
                             "out = 0/1}")
        rows = []
        for i, r in enumerate(rows_t):
            where = f"objective.rows[{i}]"
            if not isinstance(r, dict):
                raise ValueError(f"{where}: expected a table, got {r!r}")
            bad = sorted(set(r) - set(inputs) - set(outs))
            if bad:
                raise ValueError(f"{where}: unknown name(s) {bad}; inputs are {list(inputs)}, "
                                 f"switched monitors {outs}")
            if any(v not in (0, 1) or isinstance(v, float) for v in r.values()):
                raise ValueError(f"{where}: values must be 0 or 1, got {r}")
            wanted = {k: bool(v) for k, v in r.items() if k in outs}
            if not wanted:
                raise ValueError(f"{where}: name at least one switched monitor of {outs}")
            rows.append((tuple(n for n in inputs if r.get(n, 0) == 1), wanted))
        return cls(rows=tuple(rows), margin=_num(t, "margin", 0.0, default=0.0),
                   tolerance=_num(t, "tolerance", 0.0, True))

    def cases(self, scene: Scene) -> tuple[tuple[str, Scene], ...]:
        """One run per row: the row's inputs impacted, nothing else."""
        assert scene.logic is not None
        out = []
        for impacted, _ in self.rows:
            boxes: tuple[Box, ...] = tuple(scene.logic.inputs[n] for n in impacted)
            label = "+".join(impacted) or "none"
            out.append((label, replace(scene, name=f"{scene.name}-{label}", impact=boxes)))
        return tuple(out)

    def measure(self, runs: dict[str, SimulationResult]) -> dict[str, Any]:
        """``{"rows": [{label, switched: {monitor: bool}, holds}], "status"}``."""
        rows = []
        for impacted, wanted in self.rows:
            label = "+".join(impacted) or "none"
            res = runs[label]
            sw = {m: bool(res.monitors[m]["switched"]) for m in wanted}
            rows.append({"case": label, "switched": sw, "holds": sw == wanted,
                         "status": res.status})
        return {"rows": rows}

    def error(self, measured: dict[str, Any]) -> float:
        """Number of rows that do not hold."""
        return float(sum(not r["holds"] for r in measured["rows"]))

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {"kind": self.kind,
                "rows": [{"inputs": list(i), "switched": w} for i, w in self.rows],
                "margin": self.margin, "tolerance": self.tolerance, "unit": "Pa (window)"}


OBJECTIVES: dict[str, type] = {c.kind: c for c in (BendObjective, ArrivalObjective,
                                                   SpeedObjective, LogicObjective)}
