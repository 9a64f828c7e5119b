"""Monitors: the quantities a structure reports besides the front (``[[monitors]]``).

Each monitor records one value (or profile) per step and condenses it into a summary:

``bend_angle``
    Angle [deg] between the deformed left and right end faces (the lines through the
    nodes at the structure's smallest and largest x): the bend of Fig. 3D-F. Each face's
    turn is ``atan(du_x/dy)`` of the least-squares slope of ``u_x`` along it, the rotation
    of the small-strain kinematics the continuum uses: independent of the rigid rotation
    of the frame, which the overdamped continuum does not see and holds nowhere (the
    angle between the lines through the deformed nodes ``x + u`` is not: a face at
    ``eps_s`` stretched by ``1 + eps_s`` scales the rigid rotation by ``1 / (1 + eps_s)``
    there, which on ``scenes/bending.toml`` put a mesh-dependent -0.2 to +0.45 deg into
    a bend of 0.7-0.8 deg). Summary: the largest magnitude over time, its sign and time.
``arrival``
    Time [s] at which the element at ``at = [x, y]`` switches (eps_vol below half its
    eps_s): arrival of a front at a branch end (Fig. 4H-K).
``switched``
    Fraction of switched elements in a region ``where`` over time; summary: the final
    fraction and ``switched = fraction >= 0.5`` (the logic output of Fig. 4E-G).
``lateral``
    Lateral (y) displacement along the probe line with rigid motion removed, over time;
    summary: the profile of largest amplitude and its number of sign changes along the
    line, and over time the signed deflection of the line from its chord (the kink at
    the front: ``deflection``), the signs of its successive swings
    (``deflection_signs``) and their number of changes (``sign_changes_t``): the
    serpentine of Fig. 4L-N.
``profile``
    eps_vol along a line ``line`` over time (e.g. the right edge of the comb of
    Fig. 4K); summary: the sample positions and the time each sample switched.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from continuum.mesh import select
from continuum.model import CSTMesh, ElementProperties
from continuum.observables import Probe, remove_rigid_motion
from continuum.scene import Monitor, SceneError

__all__ = ["MonitorSet"]

SWITCH_LEVEL = 0.5


@dataclass
class _Bend:
    name: str
    left: NDArray
    right: NDArray
    values: list[float]

    def record(self, mesh: CSTMesh, u: NDArray, ev: NDArray, t: float) -> None:
        y, ux = mesh.p[1], u[0::2]
        a = _face_turn(y[self.left], ux[self.left])
        b = _face_turn(y[self.right], ux[self.right])
        self.values.append(math.degrees(a - b))  # > 0: bent toward +y

    def summary(self, times: NDArray) -> dict[str, Any]:
        v = np.asarray(self.values)
        i = int(np.argmax(np.abs(v)))
        return {"kind": "bend_angle", "max_abs_deg": float(abs(v[i])), "signed_deg": float(v[i]),
                "t_max": float(times[i]), "final_deg": float(v[-1])}


def _face_turn(y: NDArray, ux: NDArray) -> float:
    """``atan`` of the least-squares slope ``du_x/dy`` along a face (its clockwise turn)."""
    dy = y - y.mean()
    return math.atan(float(dy @ (ux - ux.mean())) / float(dy @ dy))


@dataclass
class _Arrival:
    name: str
    elem: int
    threshold: float
    values: list[float]
    arrived: float = float("nan")

    def record(self, mesh: CSTMesh, u: NDArray, ev: NDArray, t: float) -> None:
        self.values.append(float(ev[self.elem]))
        if math.isnan(self.arrived) and ev[self.elem] < self.threshold:
            self.arrived = t

    def summary(self, times: NDArray) -> dict[str, Any]:
        return {"kind": "arrival", "time": None if math.isnan(self.arrived) else self.arrived,
                "arrived": not math.isnan(self.arrived)}


@dataclass
class _Switched:
    name: str
    mask: NDArray
    threshold: NDArray
    area: NDArray
    values: list[float]

    def record(self, mesh: CSTMesh, u: NDArray, ev: NDArray, t: float) -> None:
        sw = ev[self.mask] < self.threshold
        self.values.append(float(np.dot(self.area, sw) / self.area.sum()))

    def summary(self, times: NDArray) -> dict[str, Any]:
        final = self.values[-1]
        return {"kind": "switched", "final_fraction": final, "switched": final >= 0.5,
                "max_fraction": float(max(self.values))}


@dataclass
class _Lateral:
    name: str
    probe: Probe
    values: list[NDArray]
    deflection: list[float] = field(default_factory=list)

    def record(self, mesh: CSTMesh, u: NDArray, ev: NDArray, t: float) -> None:
        ur = remove_rigid_motion(mesh, u)
        prof = self.probe.node_matrix @ ur[1::2]
        self.values.append(prof)
        self.deflection.append(_chord_deflection(self.probe.s, prof))

    def summary(self, times: NDArray) -> dict[str, Any]:
        prof = np.asarray(self.values)
        amp = np.max(np.abs(prof), axis=1)
        i = int(np.argmax(amp))
        p = prof[i]
        big = np.abs(p) > 0.05 * amp[i]
        signs = np.sign(p[big])
        changes = int(np.sum(signs[1:] != signs[:-1]))
        d = np.asarray(self.deflection)
        runs = _sign_runs(d)
        return {"kind": "lateral", "max_amplitude": float(amp[i]), "t_max": float(times[i]),
                "sign_changes": changes, "s": self.probe.s.tolist(), "profile": p.tolist(),
                "deflection": d.tolist(), "deflection_signs": runs,
                "sign_changes_t": max(len(runs) - 1, 0),
                "max_deflection": float(np.max(np.abs(d))) if d.size else 0.0}


def _chord_deflection(s: NDArray, prof: NDArray) -> float:
    """Signed largest deflection of a profile from the chord through its end points."""
    if s.size < 3 or s[-1] == s[0]:
        return 0.0
    chord = prof[0] + (prof[-1] - prof[0]) * (s - s[0]) / (s[-1] - s[0])
    d = prof - chord
    return float(d[int(np.argmax(np.abs(d)))])


def _sign_runs(d: NDArray, level: float = 0.1, min_run: int = 3) -> list[int]:
    """Signs of the successive runs of ``d`` over time (+1 / -1).

    Values within ``level`` times the largest magnitude count as zero and are skipped;
    a run shorter than ``min_run`` steps is ignored (a pinning wiggle, not a swing).
    """
    if d.size == 0 or not np.any(d):
        return []
    big = np.abs(d) > level * float(np.max(np.abs(d)))
    sg = np.sign(d[big]).astype(int)
    runs: list[list[int]] = []
    for v in sg:
        if runs and runs[-1][0] == v:
            runs[-1][1] += 1
        else:
            runs.append([int(v), 1])
    out: list[int] = []
    for v, n in runs:
        if n >= min_run and (not out or out[-1] != v):
            out.append(v)
    return out


@dataclass
class _Profile:
    name: str
    probe: Probe
    threshold: NDArray
    values: list[NDArray]

    def record(self, mesh: CSTMesh, u: NDArray, ev: NDArray, t: float) -> None:
        self.values.append(self.probe.sample(ev))

    def summary(self, times: NDArray) -> dict[str, Any]:
        prof = np.asarray(self.values)
        sw = prof < self.threshold[None, :]
        first = np.where(sw.any(axis=0), np.argmax(sw, axis=0), -1)
        t_sw = [float(times[i]) if i >= 0 else None for i in first]
        return {"kind": "profile", "s": self.probe.s.tolist(), "switch_times": t_sw,
                "switched_fraction": float(np.mean(first >= 0))}


class MonitorSet:
    """All monitors of a scene, built once per mesh and fed every step."""

    def __init__(self, monitors: tuple[Monitor, ...], mesh: CSTMesh, props: ElementProperties,
                 probe: Probe) -> None:
        self.items: list[Any] = []
        xy = mesh.selection_points
        for i, m in enumerate(monitors):
            where = f"monitors[{i}]"
            name = m.name or f"{m.kind}{i}"
            if m.kind == "bend_angle":
                x = mesh.p[0]
                tol = 1e-9 * max(1.0, float(np.ptp(x)))
                if mesh.is_lattice:  # a lattice's ends are zigzag: the end band of one cell
                    tol = math.sqrt(4.0 / math.sqrt(3.0) * float(np.median(mesh.area)))
                left = np.flatnonzero(x <= x.min() + tol)
                right = np.flatnonzero(x >= x.max() - tol)
                if left.size < 2 or right.size < 2:
                    raise SceneError(f"{where}: bend_angle needs straight end faces at min/max x")
                self.items.append(_Bend(name, left, right, []))
            elif m.kind == "arrival":
                assert m.at is not None
                d = np.sum((xy - np.asarray(m.at)[:, None]) ** 2, axis=0)
                e = int(np.argmin(d))
                if math.sqrt(d[e]) > 2.0 * math.sqrt(2.0 * float(mesh.area.max())):
                    raise SceneError(f"{where}.at: point {m.at} lies outside the structure")
                if props.eps_open[e] <= 0:
                    raise SceneError(f"{where}.at: the element there has a monostable design")
                self.items.append(_Arrival(name, e, SWITCH_LEVEL * props.eps_open[e], []))
            elif m.kind == "switched":
                assert m.where is not None
                mask = select(m.where, xy) & (props.eps_open > 0)
                if not np.any(mask):
                    raise SceneError(f"{where}.where: selects no bistable element")
                self.items.append(_Switched(name, mask, SWITCH_LEVEL * props.eps_open[mask],
                                            mesh.area[mask], []))
            elif m.kind == "profile":
                assert m.line is not None
                spacing = 0.5 * math.sqrt(2.0 * float(np.median(mesh.area)))
                try:
                    pr = Probe(mesh, m.line[0], m.line[1], spacing=spacing)
                except ValueError as exc:
                    raise SceneError(f"{where}.line: {exc}") from exc
                self.items.append(_Profile(name, pr, SWITCH_LEVEL * pr.sample(props.eps_open),
                                           []))
            else:
                self.items.append(_Lateral(name, probe, []))

    def record(self, mesh: CSTMesh, u: NDArray, ev: NDArray, t: float) -> None:
        """Feed the state after a step (and at t = 0)."""
        for m in self.items:
            m.record(mesh, u, ev, t)

    def summary(self, times: NDArray) -> dict[str, Any]:
        """Per-monitor summaries, by name."""
        return {m.name: m.summary(times) for m in self.items}

    def series(self) -> dict[str, NDArray]:
        """Time series per monitor (for history.npz and plots)."""
        return {m.name: np.asarray(m.values) for m in self.items}
