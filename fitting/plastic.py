r"""Whether an elastoplastic cell is bistable: the rest state after unloading past the snap.

The curve of an elastoplastic cell is the work along its path, ``W = stored +
dissipated`` (``docs/plasticity.md``), not a potential. A dip in the loading work (a
maximum, a snap, a lower branch) is a feature of that dissipative path: it says the cell
snapped, not that it has a second stable state. A plastic cell is bistable only when,
unloaded from past the snap, it comes to rest in an open state (``tr P = 0`` at
``eps > 0``, a stable equilibrium) whose well is elastic: closing it from there stores
the work instead of dissipating it. A plastically *set* open state (closing it is
further yielding) is an open rest state, not a well.

:func:`plastic_verdict` reads that from the curve's sweeps: the snap is the first branch
switch of the loading sweep (branch 0) that lowers ``W`` (a switch that raises it is a
solver artefact, ``docs/plasticity.md``); the unloading sweep (branch 1) must start past
it; its rest state is the first sign change of ``tr P`` from positive to negative along
the sweep; the well is elastic when the samples on both sides of the rest state
dissipate at most :data:`ELASTIC_DISSIPATION` of the work between them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from cellfea.curve import EnergyCurve
    from fitting.features import CurveFeatures

__all__ = ["ELASTIC_DISSIPATION", "PlasticReason", "PlasticVerdict", "plastic_verdict"]

#: largest share of the work beside the rest state that may be dissipated for the well to
#: count as elastic (0 on the bistable thin cells measured, 0.81 on the set default cell)
ELASTIC_DISSIPATION = 0.01

_NAN = float("nan")


class PlasticReason(StrEnum):
    """Why an elastoplastic curve is not bistable (its value goes to JSON)."""

    NONE = ""  #: bistable: an elastic open well after unloading past the snap
    NO_UNLOADING = "no_unloading"  #: no unloading sweep (branch 1) to read the rest state
    NO_SNAP = "no_snap"  #: the loading sweep never snapped (no switch lowering W)
    NOT_PAST_SNAP = "not_past_snap"  #: the unloading started before the snap
    CLOSES = "closes"  #: unloading, tr P stays positive: the cell does not rest open
    UNRESOLVED = "unresolved"  #: the rest state lies at an end of the unloading sweep
    UNSTABLE = "unstable"  #: the rest state has negative pivots
    SET_OPEN = "set_open"  #: rests open, but closing it dissipates: plastically set


@dataclass(frozen=True)
class PlasticVerdict:
    """The verdict of an elastoplastic cell and the numbers it rests on.

    Attributes
    ----------
    bistable
        Unloaded from past the snap, the cell rests open in an elastic well.
    reason_code
        :class:`PlasticReason` (``NONE`` when bistable).
    reason
        The verdict in words, with the curve's numbers.
    work_dip
        The loading work has a maximum and a later minimum (the loading curve's features
        are those of a double well): reported as what it is, a dip in the work.
    eps_snap
        Strain of the loading sweep's snap (``nan``: none).
    eps_unload
        Where the unloading sweep started (``nan``: none).
    eps_rest, W_rest, stored_rest, dissipated_rest
        The unloading sweep's rest state (``tr P = 0``, linear between the two samples
        around it) and its work, stored and dissipated parts [Pa] (``nan``: none).
    closing_dissipation
        Dissipated share ``dD / (dD + |dS|)`` of the work between the samples beside the
        rest state (``nan``: none).
    """

    bistable: bool
    reason_code: PlasticReason
    reason: str
    work_dip: bool
    eps_snap: float = _NAN
    eps_unload: float = _NAN
    eps_rest: float = _NAN
    W_rest: float = _NAN
    stored_rest: float = _NAN
    dissipated_rest: float = _NAN
    closing_dissipation: float = _NAN

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable record, ``None`` for the missing (``nan``) numbers."""

        def _f(x: float) -> float | None:
            return None if math.isnan(x) else float(x)

        return {
            "bistable": self.bistable,
            "reason_code": self.reason_code.value,
            "reason": self.reason,
            "work_dip": self.work_dip,
            **{k: _f(getattr(self, k)) for k in (
                "eps_snap", "eps_unload", "eps_rest", "W_rest", "stored_rest",
                "dissipated_rest", "closing_dissipation")},
        }  # fmt: skip


def _snap(curve: EnergyCurve) -> float:
    """Strain of the loading sweep's first branch switch that lowers W (``nan``: none)."""
    W, br, sw = np.asarray(curve.W), np.asarray(curve.branch), np.asarray(curve.branch_switch)
    for i in np.flatnonzero(sw & (br == 0)):
        if i > 0 and br[i - 1] == 0 and W[i] < W[i - 1]:
            return float(curve.eps_vol[i])
    return _NAN


def _dip_text(feat: CurveFeatures | None) -> str:
    if feat is None or not feat.bistable:
        return ""
    return (f"the loading work has a dip (maximum W = {feat.W_b:.4g} Pa at eps "
            f"{feat.eps_b:.4g}, minimum {feat.W_s:.4g} Pa at {feat.eps_s:.4g}): a feature of "
            "the dissipative path, not by itself bistability; ")


def plastic_verdict(curve: EnergyCurve, feat: CurveFeatures | None = None) -> PlasticVerdict:
    """Whether the elastoplastic ``curve``'s cell is bistable (see the module docstring).

    Parameters
    ----------
    curve
        An elastoplastic cell's curve (:attr:`cellfea.curve.EnergyCurve.elastoplastic`)
        with its loading (branch 0) and unloading (branch 1) sweeps.
    feat
        The features of its loading work (:func:`fitting.features.curve_features`), for
        ``work_dip``; default: not reported.

    Returns
    -------
    PlasticVerdict

    Raises
    ------
    ValueError
        The curve is not elastoplastic (an elastic curve is a potential: its features
        are its verdict).
    """
    if not curve.elastoplastic:
        raise ValueError("plastic_verdict: the curve is elastic; its features are its verdict")
    dip = feat is not None and feat.bistable
    head = _dip_text(feat)
    eps_snap = _snap(curve)
    back = np.flatnonzero(np.asarray(curve.branch) == 1)
    if not back.size:
        return PlasticVerdict(False, PlasticReason.NO_UNLOADING, head + "no unloading sweep: "
                              "the rest state after the snap is unknown (sweep back)", dip,
                              eps_snap)
    e = np.asarray(curve.eps_vol)[back]
    if math.isnan(eps_snap):
        code, why = PlasticReason.NO_SNAP, "the loading sweep never snaps"
    elif e[0] < eps_snap:
        code, why = PlasticReason.NOT_PAST_SNAP, (
            f"the unloading starts at eps {e[0]:.4g}, before the snap at {eps_snap:.4g}")
    else:
        code, why = PlasticReason.NONE, ""
    rest = _rest_state(curve, back)
    if isinstance(rest, str):
        reason_code = code if code is not PlasticReason.NONE else (
            PlasticReason.CLOSES if rest.startswith("unloading") else PlasticReason.UNRESOLVED)
        text = "; ".join(t for t in (why, rest) if t)
        return PlasticVerdict(False, reason_code, f"{head}{text}", dip,
                              eps_snap, float(e[0]))
    eps_r, W_r, S_r, D_r, share, n_neg = rest
    where = (f"unloaded from eps {e[0]:.4g} it rests open at eps {eps_r:.5g} (tr P = 0), "
             f"W = {W_r:.4g} Pa of which {S_r:.4g} stored and {D_r:.4g} dissipated")
    nums = (eps_snap, float(e[0]), eps_r, W_r, S_r, D_r, share)
    if code is not PlasticReason.NONE:
        kind = "plastically set" if share > ELASTIC_DISSIPATION else "an elastic well"
        return PlasticVerdict(False, code, f"{head}{why}; {where} (closing it "
                              f"from there dissipates {100 * share:.3g} % of the work: {kind})",
                              dip, *nums)
    if n_neg:
        return PlasticVerdict(False, PlasticReason.UNSTABLE, f"{head}{where}, "
                              f"but unstable there ({n_neg} negative pivots)", dip, *nums)
    if share > ELASTIC_DISSIPATION:
        return PlasticVerdict(
            False, PlasticReason.SET_OPEN,
            f"{head}{where}, but plastically set: closing it from there "
            f"dissipates {100 * share:.3g} % of the work (not an elastic well)", dip, *nums)
    return PlasticVerdict(
        True, PlasticReason.NONE,
        f"past the snap at eps {eps_snap:.4g}, {where}, in an "
        f"elastic well (closing it from there dissipates {100 * share:.2g} % of the work)",
        dip, *nums)


def _rest_state(curve: EnergyCurve, back: np.ndarray):
    """``(eps, W, stored, dissipated, closing share, n_neg)`` of the unloading's rest state.

    A string saying why there is none instead.
    """
    e = np.asarray(curve.eps_vol)[back]
    g = np.trace(np.asarray(curve.P)[back], axis1=1, axis2=2)
    if g[0] <= 0:
        return f"tr P <= 0 where the unloading starts (eps {e[0]:.4g}): the rest state is not "\
               "bracketed"
    turn = np.flatnonzero((g[1:] <= 0) & (g[:-1] > 0))
    if not turn.size:
        return f"unloading to eps {e[-1]:.4g}, tr P stays positive: the cell does not rest open"
    i = int(turn[0]) + 1  # first sample at or past the rest state
    if i + 1 >= e.size:
        return f"the rest state near eps {e[i]:.4g} is the unloading's last sample"
    s = g[i - 1] / (g[i - 1] - g[i])
    W, S, D = (np.asarray(a)[back] for a in (curve.W, curve.stored, curve.dissipated))

    def at(a: np.ndarray) -> float:
        return float(a[i - 1] + s * (a[i] - a[i - 1]))

    dD = float(D[i + 1] - D[i - 1])
    dS = float(S[i + 1] - S[i - 1])
    share = max(dD, 0.0) / (max(dD, 0.0) + abs(dS) + 1e-300)
    n_neg = int(np.max(np.asarray(curve.neg_pivots)[back][i - 1:i + 1])) \
        if np.asarray(curve.neg_pivots).size else 0
    return at(e), at(W), at(S), at(D), share, n_neg
