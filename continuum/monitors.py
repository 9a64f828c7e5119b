"""Monitors: the quantities a structure reports besides the front (``[[monitors]]``).

A scene's ``[[monitors]]`` entry is a :class:`Monitor`; its ``kind`` names one of the
recorder classes in :data:`MONITORS`, which records one value (or profile) per step and
condenses it into a summary:

``bend_angle`` (:class:`BendAngle`)
    Angle [deg] between the deformed left and right end faces (the lines through the
    nodes at the structure's smallest and largest x): the bend of Fig. 3D-F. Each face's
    turn is ``atan(du_x/dy)`` of the least-squares slope of ``u_x`` along it, the rotation
    of the small-strain kinematics the continuum uses: independent of the rigid rotation
    of the frame, which the overdamped continuum does not see and holds nowhere (the
    angle between the lines through the deformed nodes ``x + u`` is not: a face at
    ``eps_s`` stretched by ``1 + eps_s`` scales the rigid rotation by ``1 / (1 + eps_s)``
    there, which on ``scenes/bending.toml`` put a mesh-dependent -0.2 to +0.45 deg into
    a bend of 0.7-0.8 deg). Summary: the largest magnitude over time, its sign and time.
``arrival`` (:class:`Arrival`)
    Time [s] at which the element at ``at = [x, y]`` switches (eps_vol below half its
    eps_s): arrival of a front at a branch end (Fig. 4H-K).
``switched`` (:class:`Switched`)
    Fraction of switched elements in a region ``where`` over time; summary: the final
    fraction and ``switched = fraction >= 0.5`` (the logic output of Fig. 4E-G).
``lateral`` (:class:`Lateral`)
    Lateral (y) displacement along the probe line with rigid motion removed, over time;
    summary: the profile of largest amplitude and its number of sign changes along the
    line, and over time the signed deflection of the line from its chord (the kink at
    the front: ``deflection``), the signs of its successive swings
    (``deflection_signs``) and their number of changes (``sign_changes_t``): the
    serpentine of Fig. 4L-N.
``profile`` (:class:`Profile`)
    eps_vol along a line ``line`` over time (e.g. the right edge of the comb of
    Fig. 4K); summary: the sample positions and the time each sample switched.

Adding a monitor is one class here: a :class:`Recorder` subclass with its ``kind``, the
TOML key it needs (``key`` and ``read``), how it is built on a mesh (``build``), what it
records and summarises, what it keeps across a remesh (``carry``) and how it is drawn
(``label``, ``plot``, ``panel``), listed in :data:`MONITORS`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from continuum.model import CSTMesh, ElementProperties
from continuum.observables import Probe, remove_rigid_motion
from continuum.scene_readers import SceneError, check_keys, points, text
from continuum.scene_shapes import Box, select

__all__ = [
    "MONITORS",
    "MONITOR_KINDS",
    "Arrival",
    "BendAngle",
    "Lateral",
    "Monitor",
    "MonitorSet",
    "Profile",
    "Recorder",
    "Switched",
]

SWITCH_LEVEL = 0.5  # an element has switched when eps_vol < SWITCH_LEVEL * its eps_s


@dataclass(frozen=True)
class Monitor:
    """A quantity to record every step (one ``[[monitors]]`` entry).

    ``kind`` names a recorder in :data:`MONITORS`: ``bend_angle``, ``arrival`` (needs
    ``at = [x, y]``), ``switched`` (needs ``where``), ``lateral`` or ``profile`` (eps_vol
    along ``line = [[x0, y0], [x1, y1]]``, e.g. a right edge); ``name`` labels it in
    ``summary.json``.
    """

    kind: str
    name: str = ""
    at: tuple[float, float] | None = None
    where: Box | None = None
    line: tuple[tuple[float, float], ...] | None = None

    @classmethod
    def from_table(cls, t: dict[str, Any], where: str) -> Monitor:
        """Read one ``[[monitors]]`` entry; the kind's recorder reads its own key."""
        keys = {"kind", "name"} | {r.key for r in MONITORS.values() if r.key is not None}
        check_keys(t, keys, where)
        kind = text(t, "kind", where, MONITOR_KINDS)
        rec = MONITORS[kind]
        own: dict[str, Any] = {}
        if rec.key is not None:
            if rec.key not in t:
                raise SceneError(f"{where}.{rec.key}: required for kind = {kind!r}")
            own[rec.key] = rec.read(t[rec.key], f"{where}.{rec.key}")
        extra = {k for k in keys - {"kind", "name", rec.key} if k in t}
        if extra:
            raise SceneError(f"{where}: key(s) {sorted(extra)} do not apply to kind = {kind!r}")
        return cls(kind=kind, name=text(t, "name", where, default=""), **own)

    def to_dict(self) -> dict[str, Any]:
        """Table form."""
        d: dict[str, Any] = {"kind": self.kind}
        if self.name:
            d["name"] = self.name
        if self.at is not None:
            d["at"] = list(self.at)
        if self.where is not None:
            d["where"] = self.where.to_dict()
        if self.line is not None:
            d["line"] = [list(p) for p in self.line]
        return d


@dataclass
class Recorder:
    """One monitor on one mesh: records a value per step and condenses it into a summary.

    Subclasses set ``kind`` (the ``[[monitors]]`` kind), ``key`` (the TOML key the kind
    needs, read by :meth:`read`; ``None`` for none), ``label`` (the y axis of its panel)
    and ``panel`` (drawn in ``monitors.png``; ``False``: the series is a profile over the
    summary's ``s``, drawn as its own x-t map).
    """

    kind: ClassVar[str]
    key: ClassVar[str | None] = None
    label: ClassVar[str] = ""
    panel: ClassVar[bool] = True

    name: str
    values: list[Any]

    @classmethod
    def read(cls, value: Any, where: str) -> Any:
        """The spec's value of ``key`` from its TOML value (``where`` names it in errors)."""
        raise NotImplementedError

    @classmethod
    def build(cls, spec: Monitor, name: str, where: str, mesh: CSTMesh,
              props: ElementProperties, probe: Probe) -> Recorder:
        """The recorder of ``spec`` on ``mesh``; raises :class:`SceneError` naming ``where``."""
        raise NotImplementedError

    def record(self, mesh: CSTMesh, u: NDArray, ev: NDArray, t: float) -> None:
        """Feed the state after a step (and at t = 0)."""
        raise NotImplementedError

    def summary(self, times: NDArray) -> dict[str, Any]:
        """The monitor's entry in ``summary.json`` (with its ``kind``)."""
        raise NotImplementedError

    def carry(self, old: Recorder, mesh: CSTMesh) -> None:
        """Take over the history of ``old``, the same monitor on the mesh before a remesh."""
        self.values = old.values

    @classmethod
    def plot(cls, ax: Any, times: NDArray, values: NDArray, summary: dict[str, Any]) -> None:
        """Draw the series on a matplotlib axis (the scalar against time)."""
        ax.plot(times[: len(values)], values, lw=1.2)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(cls.label)


@dataclass
class BendAngle(Recorder):
    """Angle [deg] between the deformed end faces (> 0: bent toward +y)."""

    kind: ClassVar[str] = "bend_angle"
    label: ClassVar[str] = "bend angle [deg]"

    left: NDArray
    right: NDArray

    @classmethod
    def build(cls, spec: Monitor, name: str, where: str, mesh: CSTMesh,
              props: ElementProperties, probe: Probe) -> BendAngle:
        """The nodes of the end faces at the smallest and largest x."""
        x = mesh.p[0]
        tol = 1e-9 * max(1.0, float(np.ptp(x)))
        if mesh.is_lattice:  # a lattice's ends are zigzag: the end band of one cell
            tol = math.sqrt(4.0 / math.sqrt(3.0) * float(np.median(mesh.area)))
        left = np.flatnonzero(x <= x.min() + tol)
        right = np.flatnonzero(x >= x.max() - tol)
        if left.size < 2 or right.size < 2:
            raise SceneError(f"{where}: bend_angle needs straight end faces at min/max x")
        return cls(name, [], left, right)

    def record(self, mesh: CSTMesh, u: NDArray, ev: NDArray, t: float) -> None:
        """Append the angle between the faces' turns."""
        y, ux = mesh.p[1], u[0::2]
        a = _face_turn(y[self.left], ux[self.left])
        b = _face_turn(y[self.right], ux[self.right])
        self.values.append(math.degrees(a - b))  # > 0: bent toward +y

    def summary(self, times: NDArray) -> dict[str, Any]:
        """The largest magnitude, its sign and time, and the final angle."""
        v = np.asarray(self.values)
        i = int(np.argmax(np.abs(v)))
        return {"kind": self.kind, "max_abs_deg": float(abs(v[i])), "signed_deg": float(v[i]),
                "t_max": float(times[i]), "final_deg": float(v[-1])}


def _face_turn(y: NDArray, ux: NDArray) -> float:
    """``atan`` of the least-squares slope ``du_x/dy`` along a face (its clockwise turn)."""
    dy = y - y.mean()
    return math.atan(float(dy @ (ux - ux.mean())) / float(dy @ dy))


@dataclass
class Arrival(Recorder):
    """Time [s] at which the element at ``at`` switches."""

    kind: ClassVar[str] = "arrival"
    key: ClassVar[str | None] = "at"
    label: ClassVar[str] = r"$\varepsilon_{vol}$ at the point"

    elem: int
    threshold: float
    arrived: float = float("nan")

    @classmethod
    def read(cls, value: Any, where: str) -> tuple[float, float]:
        """``at = [x, y]``."""
        return points([value], where, 1)[0]

    @classmethod
    def build(cls, spec: Monitor, name: str, where: str, mesh: CSTMesh,
              props: ElementProperties, probe: Probe) -> Arrival:
        """The element nearest ``at`` (selection point), which must be bistable."""
        assert spec.at is not None
        d = np.sum((mesh.selection_points - np.asarray(spec.at)[:, None]) ** 2, axis=0)
        e = int(np.argmin(d))
        if math.sqrt(d[e]) > 2.0 * math.sqrt(2.0 * float(mesh.area.max())):
            raise SceneError(f"{where}.at: point {spec.at} lies outside the structure")
        if props.eps_open[e] <= 0:
            raise SceneError(f"{where}.at: the element there has a monostable design")
        return cls(name, [], e, SWITCH_LEVEL * float(props.eps_open[e]))

    def record(self, mesh: CSTMesh, u: NDArray, ev: NDArray, t: float) -> None:
        """Append the element's eps_vol; note the first time it is below the threshold."""
        self.values.append(float(ev[self.elem]))
        if math.isnan(self.arrived) and ev[self.elem] < self.threshold:
            self.arrived = t

    def summary(self, times: NDArray) -> dict[str, Any]:
        """The arrival time (``None`` when the front never came)."""
        return {"kind": self.kind, "time": None if math.isnan(self.arrived) else self.arrived,
                "arrived": not math.isnan(self.arrived)}

    def carry(self, old: Recorder, mesh: CSTMesh) -> None:
        """The history and an arrival already seen."""
        super().carry(old, mesh)
        assert isinstance(old, Arrival)
        self.arrived = old.arrived

    @classmethod
    def plot(cls, ax: Any, times: NDArray, values: NDArray, summary: dict[str, Any]) -> None:
        """eps_vol at the point against time, the arrival as a dashed line."""
        super().plot(ax, times, values, summary)
        if summary["time"] is not None:
            ax.axvline(summary["time"], ls="--", lw=0.8, color="k")


@dataclass
class Switched(Recorder):
    """Area fraction of the switched bistable elements in ``where``."""

    kind: ClassVar[str] = "switched"
    key: ClassVar[str | None] = "where"
    label: ClassVar[str] = "switched fraction"

    mask: NDArray
    threshold: NDArray
    area: NDArray

    @classmethod
    def read(cls, value: Any, where: str) -> Box:
        """``where``: a selector table."""
        return Box.from_table(value, where)

    @classmethod
    def build(cls, spec: Monitor, name: str, where: str, mesh: CSTMesh,
              props: ElementProperties, probe: Probe) -> Switched:
        """The bistable elements the selector holds."""
        assert spec.where is not None
        mask = select(spec.where, mesh.selection_points) & (props.eps_open > 0)
        if not np.any(mask):
            raise SceneError(f"{where}.where: selects no bistable element")
        return cls(name, [], mask, SWITCH_LEVEL * props.eps_open[mask], mesh.area[mask])

    def record(self, mesh: CSTMesh, u: NDArray, ev: NDArray, t: float) -> None:
        """Append the switched area fraction."""
        sw = ev[self.mask] < self.threshold
        self.values.append(float(np.dot(self.area, sw) / self.area.sum()))

    def summary(self, times: NDArray) -> dict[str, Any]:
        """The final and largest fraction; ``switched``: the final one is at least 0.5."""
        final = self.values[-1]
        return {"kind": self.kind, "final_fraction": final, "switched": final >= 0.5,
                "max_fraction": float(max(self.values))}


@dataclass
class Lateral(Recorder):
    """Lateral displacement along the scene's probe line, rigid motion removed."""

    kind: ClassVar[str] = "lateral"

    probe: Probe
    deflection: list[float] = field(default_factory=list)

    @classmethod
    def build(cls, spec: Monitor, name: str, where: str, mesh: CSTMesh,
              props: ElementProperties, probe: Probe) -> Lateral:
        """On the scene's probe line."""
        return cls(name, [], probe)

    def record(self, mesh: CSTMesh, u: NDArray, ev: NDArray, t: float) -> None:
        """Append the profile and its deflection from the chord."""
        ur = remove_rigid_motion(mesh, u)
        prof = self.probe.node_matrix @ ur[1::2]
        self.values.append(prof)
        self.deflection.append(_chord_deflection(self.probe.s, prof))

    def summary(self, times: NDArray) -> dict[str, Any]:
        """The profile of largest amplitude, its sign changes, the deflection's swings."""
        prof = np.asarray(self.values)
        amp = np.max(np.abs(prof), axis=1)
        i = int(np.argmax(amp))
        p = prof[i]
        big = np.abs(p) > 0.05 * amp[i]
        signs = np.sign(p[big])
        changes = int(np.sum(signs[1:] != signs[:-1]))
        d = np.asarray(self.deflection)
        runs = _sign_runs(d)
        return {"kind": self.kind, "max_amplitude": float(amp[i]), "t_max": float(times[i]),
                "sign_changes": changes, "s": self.probe.s.tolist(), "profile": p.tolist(),
                "deflection": d.tolist(), "deflection_signs": runs,
                "sign_changes_t": max(len(runs) - 1, 0),
                "max_deflection": float(np.max(np.abs(d))) if d.size else 0.0}

    def carry(self, old: Recorder, mesh: CSTMesh) -> None:
        """The history and the deflection's."""
        super().carry(old, mesh)
        assert isinstance(old, Lateral)
        self.deflection = old.deflection

    @classmethod
    def plot(cls, ax: Any, times: NDArray, values: NDArray, summary: dict[str, Any]) -> None:
        """Five profiles along the line, from the start to the largest amplitude."""
        s = np.asarray(summary["s"])
        i_max = int(np.argmax(np.max(np.abs(values), axis=1)))
        for i in np.unique(np.linspace(0, i_max, 5).astype(int)):
            ax.plot(s, values[i], lw=1, label=f"t = {times[i]:.3g} s")
        ax.set_xlabel("distance along probe line [m]")
        ax.set_ylabel("lateral displacement [m]")
        ax.legend(fontsize=7)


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
class Profile(Recorder):
    """eps_vol sampled along ``line``, and when each sample switched."""

    kind: ClassVar[str] = "profile"
    key: ClassVar[str | None] = "line"
    panel: ClassVar[bool] = False

    line: tuple[tuple[float, float], ...]
    probe: Probe
    threshold: NDArray

    @classmethod
    def read(cls, value: Any, where: str) -> tuple[tuple[float, float], ...]:
        """``line = [[x0, y0], [x1, y1]]``, two distinct points."""
        line = points(value, where, 2)
        if len(line) != 2:
            raise SceneError(f"{where}: expected exactly two points [[x0, y0], [x1, y1]]")
        if line[0] == line[1]:
            raise SceneError(f"{where}: the two points coincide; the line needs a length")
        return line

    @classmethod
    def build(cls, spec: Monitor, name: str, where: str, mesh: CSTMesh,
              props: ElementProperties, probe: Probe) -> Profile:
        """Samples half an element apart along the line."""
        assert spec.line is not None
        spacing = 0.5 * math.sqrt(2.0 * float(np.median(mesh.area)))
        try:
            pr = Probe(mesh, spec.line[0], spec.line[1], spacing=spacing)
        except ValueError as exc:
            raise SceneError(f"{where}.line: {exc}") from exc
        return cls(name, [], spec.line, pr, SWITCH_LEVEL * pr.sample(props.eps_open))

    def record(self, mesh: CSTMesh, u: NDArray, ev: NDArray, t: float) -> None:
        """Append eps_vol at the samples."""
        self.values.append(self.probe.sample(ev))

    def summary(self, times: NDArray) -> dict[str, Any]:
        """The samples' positions and switch times, and the fraction that switched."""
        prof = np.asarray(self.values)
        sw = prof < self.threshold[None, :]
        first = np.where(sw.any(axis=0), np.argmax(sw, axis=0), -1)
        t_sw = [float(times[i]) if i >= 0 else None for i in first]
        return {"kind": self.kind, "s": self.probe.s.tolist(), "switch_times": t_sw,
                "switched_fraction": float(np.mean(first >= 0))}

    def carry(self, old: Recorder, mesh: CSTMesh) -> None:
        """The history, the old sample spacing (the same points) and their thresholds."""
        super().carry(old, mesh)
        assert isinstance(old, Profile)
        spacing = float(np.min(np.diff(old.probe.s))) * (1.0 + 1e-9)
        self.probe = Probe(mesh, self.line[0], self.line[1], spacing=spacing)
        self.threshold = old.threshold


MONITORS: dict[str, type[Recorder]] = {
    r.kind: r for r in (BendAngle, Arrival, Switched, Lateral, Profile)
}
MONITOR_KINDS = tuple(MONITORS)


class MonitorSet:
    """All monitors of a scene, built once per mesh and fed every step."""

    def __init__(self, monitors: tuple[Monitor, ...], mesh: CSTMesh, props: ElementProperties,
                 probe: Probe) -> None:
        self.items: list[Recorder] = [
            MONITORS[m.kind].build(m, m.name or f"{m.kind}{i}", f"monitors[{i}]", mesh, props,
                                   probe)
            for i, m in enumerate(monitors)
        ]

    def carry(self, old: MonitorSet, mesh: CSTMesh) -> None:
        """Take over the histories of ``old``, the same monitors on the mesh before a remesh."""
        for a, b in zip(old.items, self.items, strict=True):
            b.carry(a, mesh)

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
