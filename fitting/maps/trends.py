"""The paper's Fig. 2 trends, as numbers computed on a :class:`~fitting.maps.map_data.DesignMap`.

Re-exported by :mod:`fitting.maps.design_map` and :mod:`fitting.maps`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fitting.maps.map_data import STATUS_OK, DesignMap

__all__ = ["map_trends"]


def _axis_trends(
    dm: DesignMap,
    Ws: NDArray,
    es: NDArray,
    prefix: str,
    scale: float,
    spread: Callable[[NDArray], float | None],
) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for ax_k, ax in enumerate((dm.x, dm.y)):
        p = ax.array
        sp, ll, sl, r2 = [], [], [], []
        for m in range(dm.shape[1 - ax_k]):
            w = Ws[:, m] if ax_k == 0 else Ws[m, :]
            e = es[:, m] if ax_k == 0 else es[m, :]
            good = np.isfinite(w) & np.isfinite(e)
            if good.sum() < 2:
                continue
            s = spread(w[good])
            if s is not None:
                sp.append(s)
            if (w[good] > 0).all() and (p[good] > 0).all():
                ll.append(np.polyfit(np.log(p[good]), np.log(w[good]), 1)[0])
            coef = np.polyfit(p[good] / scale, e[good], 1)
            sl.append(coef[0])
            resid = e[good] - np.polyval(coef, p[good] / scale)
            tot = np.sum((e[good] - e[good].mean()) ** 2)
            if good.sum() >= 3 and tot > (1e-9 * np.abs(e[good]).mean()) ** 2 * good.sum():
                r2.append(1.0 - np.sum(resid**2) / tot)
        out[f"{prefix}W_s_rel_spread_along_{ax.name}"] = float(np.mean(sp)) if sp else None
        out[f"{prefix}W_s_loglog_slope_{ax.name}"] = float(np.mean(ll)) if ll else None
        out[f"{prefix}eps_s_slope_{ax.name}"] = float(np.mean(sl)) if sl else None
        out[f"{prefix}eps_s_linearity_{ax.name}"] = float(np.mean(r2)) if r2 else None
    return out


def map_trends(dm: DesignMap) -> dict[str, Any]:
    """The paper's Fig. 2 trends, as numbers computed on a map.

    Over the bistable points:

    - ``W_s_rel_spread``: ``(max - min) / mean`` of W(eps_s) over the whole map (the
      paper: nearly constant over (a, b) at fixed c);
    - ``W_s_rel_spread_along_<p>``: the same along each axis, averaged over the other;
    - ``W_s_loglog_slope_<p>``: d ln W_s / d ln p, averaged over the other axis (the
      paper: W_s grows with c; a c^3 hinge-bending law gives 3);
    - ``eps_s_slope_<p>``: d eps_s / d (p / L) and ``eps_s_linearity_<p>``: R^2 of a line
      (the paper: eps_s grows about linearly with a);
    - ``stiffness_past_rel_spread``: ``(max - min) / mean`` of the stiffness past the
      open state (the paper: approximately independent of the parameters);
    - ``open_*``: the same from the open branch's own minimum (``open_W_s``,
      ``open_eps_s``) of cell FEA maps, defined also where the envelope hides the well.

    Parameters
    ----------
    dm
        The map.

    Returns
    -------
    dict
        Numbers (``None`` where the map has too few bistable points).
    """
    ok = (dm.status == STATUS_OK) & dm.bistable
    L = dm.fixed.get("L")
    scale = float(L) if isinstance(L, int | float) and L > 0 else 1.0
    out: dict[str, Any] = {"n_bistable": int(ok.sum()), "n_points": int(ok.size)}

    def spread(v: NDArray) -> float | None:
        v = v[np.isfinite(v)]
        return float(np.ptp(v) / np.mean(v)) if v.size >= 2 and np.mean(v) != 0 else None

    Ws = np.where(ok, dm.fields["W_s"], np.nan)
    es = np.where(ok, dm.fields["eps_s"], np.nan)
    out["W_s_rel_spread"] = spread(Ws)
    out["stiffness_past_rel_spread"] = spread(np.where(ok, dm.fields["stiffness_past"], np.nan))
    out.update(_axis_trends(dm, Ws, es, "", scale, spread))
    if "open_W_s" in dm.fields and np.isfinite(dm.fields["open_W_s"]).any():
        # the open branch's own minimum (cell FEA): defined also where the envelope hides it
        done = dm.status == STATUS_OK
        Wo = np.where(done, dm.fields["open_W_s"], np.nan)
        eo = np.where(done, dm.fields["open_eps_s"], np.nan)
        out["open_W_s_rel_spread"] = spread(Wo)
        out.update(_axis_trends(dm, Wo, eo, "open_", scale, spread))
    return out
