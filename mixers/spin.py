r"""Spinning equilibria ("relaxed hover") for fault sets that cannot hover level with margin.

After a whole coaxial arm is lost the level hover needs the opposite arm at zero
thrust: the hover wrench lies on the boundary of the attainable set (ACAI 0), so one
direction of roll/pitch torque is gone. Following Mueller and D'Andrea ("Stability and
control of a quadrocopter despite the complete loss of one, two, or three propellers",
ICRA 2014; "Relaxed hover solutions for multicopters", IJRR 2016), the vehicle can
instead turn at a constant rate ``s`` about the vertical while its body is tilted:

* ``u`` is the world's "up" direction seen in the body frame (FRD; level: ``(0, 0, -1)``)
  and the body rate is ``w = s u``, constant in the body frame and in the world.
* The thrust acts along ``-z_b``; its component along ``u`` carries the weight:
  ``T_total = m g / (-u_z)``. Its horizontal part turns with the body at rate ``s``:
  the centre of mass runs on a circle of radius ``g tan(theta) / s^2`` (``theta`` the
  tilt between ``-z_b`` and ``u``), a hover on average.
* Euler's equation with ``dw/dt = 0`` asks the rotors for the moment

      tau = w x (I w) - h_r (q, -p, 0) + D w,      h_r = J_r sum_i spin_i omega_i

  (the gyroscopic term of the rotors' momentum along ``z_b``, the sign convention of
  ``sitl.physics``, and ``D`` an estimate of the rotational drag). With
  ``I_xx = I_yy < I_zz`` the first term is ``s^2 (I_zz - I_xx) (-u_z) (-u_y, u_x, 0)``
  up to sign: a steady roll/pitch moment set by the tilt's direction and size and the
  spin rate, and the thrusts must supply it.

Choosing the tilt so that this steady moment is the one the remaining rotors can give
(the opposite arm lifts: positive thrust instead of zero) moves the required wrench
into the interior of the attainable set: roll and pitch get authority both ways around
it. The yaw moment ``D_z s u_z`` (drag of the spin) is small, and the coaxial pairs'
upper/lower split supplies it, so the spin rate is chosen, not forced.

:func:`required_wrench` is the physics, :func:`spin_equilibrium` the search: over spin
rates up to ``max_spin_rad_s`` and tilts up to ``max_tilt_deg`` (all azimuths) it maximises
the ACAI of the required (thrust, roll, pitch) wrench in newtons of rotor thrust,
and among solutions within 90 % of that best margin takes the slowest spin (the
quickest to spin up). The answer is a :class:`SpinEquilibrium`; ``exists`` is whether
the margin is positive and the full 4-axis wrench (with the yaw moment) is attainable.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from pathlib import Path
from itertools import combinations
from typing import Any
from dataclasses import dataclass

import numpy as np

from mixers.airframe import Airframe
from mixers.arrays import FloatArray
from mixers.controllability import acai, distance_to_attainable
from mixers.effectiveness import effectiveness_matrix, moment_signs
from mixers.problem import wrench_scale

__all__ = ["SpinEquilibrium", "main", "body_up", "load_spin_table", "parse_spin_table", "required_wrench", "spin_equilibrium",
           "spin_table", "spin_table_json"]

#: Iterations of the rotor-momentum fixed point (the moment depends on the rotor speeds).
_FIXED_POINT_ITERATIONS = 4

_DATA = Path(__file__).resolve().parent / "data"  # the shipped tables (package data)


@dataclass(frozen=True)
class SpinEquilibrium:
    """A relaxed hover of one fault set.

    Attributes
    ----------
    failed : the failed motors.
    exists : a spinning equilibrium with authority both ways in thrust, roll and pitch.
    spin_rate_rad_s : ``s``, positive counter-clockwise seen from above (body yaw rate ``r = s u_z``).
    tilt_deg : angle between the thrust axis ``-z_b`` and the vertical.
    up_body : (3,) ``u``, the vertical (up) in the body frame.
    wrench : (4,) the required wrench [N, N m, N m, N m].
    thrusts_n : (n,) rotor thrusts meeting it (minimum norm within bounds), motor 1..n.
    acai_n : the margin (ACAI of thrust, roll, pitch; N of rotor thrust) at the equilibrium.
    static_acai_n : the same margin of the level hover (0 for a lost arm).
    """

    failed: tuple[int, ...]
    exists: bool
    spin_rate_rad_s: float
    tilt_deg: float
    up_body: FloatArray
    wrench: FloatArray
    thrusts_n: FloatArray
    acai_n: float
    static_acai_n: float


def body_up(tilt_rad: float, azimuth_rad: float) -> FloatArray:
    """``u`` for a thrust axis tilted ``tilt_rad`` from the vertical; ``azimuth_rad`` from body +x towards +y.

    ``u = (sin t cos a, sin t sin a, -cos t)``: the vertical leans towards the body
    direction ``a`` (the body leans the other way).
    """
    st = math.sin(tilt_rad)
    return np.array([st * math.cos(azimuth_rad), st * math.sin(azimuth_rad), -math.cos(tilt_rad)])


def required_wrench(airframe: Airframe, up_body: FloatArray, spin_rate_rad_s: float,
                    thrusts_n: FloatArray | None = None, drag_nm_s_rad: Iterable[float] | None = None) -> FloatArray:
    """The wrench [T_total, tau_x, tau_y, tau_z] a steady spin ``w = s u`` needs (module docstring).

    Parameters
    ----------
    airframe
        Mass, inertia, rotor inertia and thrust coefficient.
    up_body
        ``u``, unit, the vertical in the body frame.
    spin_rate_rad_s
        ``s``.
    thrusts_n
        Rotor thrusts (N, nominal ``Kf S omega^2``) for the rotors' momentum; zero if None.
    drag_nm_s_rad
        Rotational drag estimate ``D`` (N m s/rad per axis); the airframe's if None.
    """
    u = np.asarray(up_body, dtype=float)
    w = spin_rate_rad_s * u
    inertia = np.asarray(airframe.body.inertia_kg_m2, dtype=float)
    drag = np.asarray(drag_nm_s_rad if drag_nm_s_rad is not None else airframe.body.drag_angular_nm_s_rad,
                      dtype=float)
    h_r = 0.0
    if thrusts_n is not None:
        speeds = np.sqrt(np.clip(np.asarray(thrusts_n, dtype=float), 0.0, None) / airframe.thrust_coefficient)
        h_r = airframe.rotor.inertia_kg_m2 * float(moment_signs(airframe)[2] @ speeds)
    tau = np.cross(w, inertia * w) - h_r * np.array([w[1], -w[0], 0.0]) + drag * w
    return np.array([airframe.weight_n / max(1e-9, -u[2]), tau[0], tau[1], tau[2]])


def _min_norm_thrusts(B: FloatArray, hi: float, v: FloatArray, scale: FloatArray) -> FloatArray:
    """Rotor thrusts within [0, hi] meeting ``v`` (bounded least squares, minimum norm where free)."""
    from scipy.optimize import lsq_linear

    cols = np.abs(B).sum(axis=0) > 0
    Bs = B[:, cols] / scale[:, None]
    n = int(cols.sum())
    # exact wrench first (heavy weight), then the smallest thrusts
    A = np.vstack([1e4 * Bs, np.eye(n)])
    b = np.concatenate([1e4 * v / scale, np.zeros(n)])
    res = lsq_linear(A, b, bounds=(np.zeros(n), np.full(n, hi)), method="bvls", tol=1e-12)
    out = np.zeros(B.shape[1])
    out[cols] = res.x
    return out


def _margin(airframe: Airframe, B: FloatArray, up: FloatArray, s: float, scale: FloatArray) -> tuple[float, FloatArray,
                                                                                                      FloatArray]:
    hi = airframe.max_thrust_n
    lo_v, hi_v = np.zeros(airframe.n_motors), np.full(airframe.n_motors, hi)
    T = None
    v = required_wrench(airframe, up, s)
    for _ in range(_FIXED_POINT_ITERATIONS):
        T = _min_norm_thrusts(B, hi, v, scale)
        v = required_wrench(airframe, up, s, T)
    assert T is not None
    m3 = acai(B[:3] / scale[:3, None], lo_v, hi_v, v[:3] / scale[:3])
    return m3, v, T


def _facets(B: FloatArray, lo: FloatArray, hi: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Unit facet normals (F, m), half widths (F,) and centre (m,) of ``{B T : lo <= T <= hi}``.

    The facets :func:`mixers.controllability.acai` uses, so the margin of many points
    is one matrix product (the grid search); ``acai`` itself re-checks the choice.
    """
    m = B.shape[0]
    width = hi - lo
    norms = np.linalg.norm(B, axis=0)
    gen = (width > 0) & (norms > 1e-9 * max(1.0, float(norms.max(initial=0.0))))
    centre = B @ np.where(gen, (lo + hi) / 2.0, lo)
    Bg, wg = B[:, gen], width[gen]
    G = Bg / np.linalg.norm(Bg, axis=0)
    combos = np.array(list(combinations(range(Bg.shape[1]), m - 1)), dtype=int)
    if len(combos) == 0:
        return np.zeros((0, m)), np.zeros(0), centre
    _, sv, vh = np.linalg.svd(np.transpose(G[:, combos], (1, 2, 0)))
    xi = vh[sv[:, -1] > 1e-9, -1, :]
    return xi, 0.5 * np.abs(xi @ Bg) @ wg, centre


def spin_equilibrium(airframe: Airframe, failed: Iterable[int], *, max_spin_rad_s: float = 8.0,
                     max_tilt_deg: float = 30.0, spin_step_rad_s: float = 0.5, tilt_step_deg: float = 1.0,
                     azimuth_steps: int = 144) -> SpinEquilibrium:
    """The best spinning equilibrium of ``failed`` on a grid of (spin rate, tilt, azimuth) (module docstring)."""
    failed_t = tuple(sorted(int(m) for m in failed))
    B = effectiveness_matrix(airframe, failed_t)
    scale = wrench_scale(airframe)
    hi = airframe.max_thrust_n
    lo_v, hi_v = np.zeros(airframe.n_motors), np.full(airframe.n_motors, hi)
    B3 = B[:3] / scale[:3, None]
    level = np.array([airframe.weight_n, 0.0, 0.0])
    static = acai(B3, lo_v, hi_v, level / scale[:3])
    xi, half, centre = _facets(B3, lo_v, hi_v)
    rates = np.arange(spin_step_rad_s, max_spin_rad_s + 1e-9, spin_step_rad_s)
    tilts = np.radians(np.arange(tilt_step_deg, max_tilt_deg + 1e-9, tilt_step_deg))
    azimuths = np.linspace(0.0, 2.0 * math.pi, azimuth_steps, endpoint=False)
    grid_s, grid_t, grid_a = (g.ravel() for g in np.meshgrid(rates, tilts, azimuths, indexing="ij"))
    up = np.stack([np.sin(grid_t) * np.cos(grid_a), np.sin(grid_t) * np.sin(grid_a), -np.cos(grid_t)], axis=1)
    w = grid_s[:, None] * up
    inertia = np.asarray(airframe.body.inertia_kg_m2, dtype=float)
    drag = np.asarray(airframe.body.drag_angular_nm_s_rad, dtype=float)
    tau = np.cross(w, inertia * w) + drag * w        # the rotors' momentum is left out of the grid's score
    pts = np.column_stack([airframe.weight_n / np.cos(grid_t), tau[:, 0], tau[:, 1]]) / scale[:3]
    if len(xi):
        margins = (half[None, :] - np.abs((centre[None, :] - pts) @ xi.T)).min(axis=1)
    else:
        margins = -np.ones(len(grid_s))
    top = float(margins.max())
    if top > 0.0:
        good = np.nonzero(margins >= 0.9 * top)[0]
        k = int(good[np.lexsort((-margins[good], grid_s[good]))[0]])   # the slowest spin, then the best margin
    else:
        k = int(np.argmax(margins))
    s, t, a = float(grid_s[k]), float(grid_t[k]), float(grid_a[k])
    u = body_up(t, a)
    m3, v, thrusts = _margin(airframe, B, u, s, scale)
    reach = distance_to_attainable(B / scale[:, None], lo_v, hi_v, v / scale)
    exists = bool(m3 > 1e-6 * airframe.hover_thrust_n and reach < 1e-6 * airframe.hover_thrust_n)
    return SpinEquilibrium(failed_t, exists, s, math.degrees(t), u, v, thrusts, float(m3), float(static))


def spin_table(airframe: Airframe, fault_sets: Iterable[Iterable[int]]) -> dict[tuple[int, ...], SpinEquilibrium]:
    """:func:`spin_equilibrium` of each fault set, computed once per process and airframe content."""
    sets = tuple(sorted(tuple(sorted(int(m) for m in f)) for f in fault_sets))
    return dict(_spin_table(airframe.content_hash, sets, airframe))


_CACHE: dict[tuple[str, tuple[tuple[int, ...], ...]], tuple[tuple[tuple[int, ...], SpinEquilibrium], ...]] = {}


def _spin_table(key: str, sets: tuple[tuple[int, ...], ...],
                airframe: Airframe) -> tuple[tuple[tuple[int, ...], SpinEquilibrium], ...]:
    got = _CACHE.get((key, sets))
    if got is None:
        got = tuple((f, spin_equilibrium(airframe, f)) for f in sets)
        _CACHE[(key, sets)] = got
    return got


# ----- the shipped table (mixers/data/<airframe>.spin.json) -----------------------------------
SPIN_FORMAT = "octo-ftc spin table"


def spin_table_json(airframe: Airframe, table: dict[tuple[int, ...], SpinEquilibrium]) -> str:
    """The spin table as JSON (sorted keys, 9 significant digits: building it twice gives the same bytes)."""
    def num(x: float) -> float:
        return float(f"{float(x):.9g}")

    entries = [{"failed": list(e.failed), "exists": e.exists, "spin_rate_rad_s": num(e.spin_rate_rad_s),
                "tilt_deg": num(e.tilt_deg), "up_body": [num(v) for v in e.up_body],
                "wrench": [num(v) for v in e.wrench], "thrusts_n": [num(v) for v in e.thrusts_n],
                "acai_n": num(e.acai_n), "static_acai_n": num(e.static_acai_n)}
               for _, e in sorted(table.items())]
    doc = {"format": SPIN_FORMAT, "airframe": airframe.name, "airframe_hash": airframe.content_hash,
           "entries": entries}
    return json.dumps(doc, indent=1, sort_keys=True) + "\n"


def parse_spin_table(text: str, airframe: Airframe) -> dict[tuple[int, ...], SpinEquilibrium] | None:
    """The entries of a spin table's JSON, or None if it is for another airframe (content hash) or malformed."""
    try:
        doc: dict[str, Any] = json.loads(text)
        if doc.get("format") != SPIN_FORMAT or doc.get("airframe_hash") != airframe.content_hash:
            return None
        out = {}
        for d in doc["entries"]:
            failed = tuple(int(m) for m in d["failed"])
            out[failed] = SpinEquilibrium(failed, bool(d["exists"]), float(d["spin_rate_rad_s"]),
                                          float(d["tilt_deg"]), np.array(d["up_body"], dtype=float),
                                          np.array(d["wrench"], dtype=float), np.array(d["thrusts_n"], dtype=float),
                                          float(d["acai_n"]), float(d["static_acai_n"]))
        return out
    except (ValueError, KeyError, TypeError):
        return None


def load_spin_table(airframe: Airframe, fault_sets: Iterable[Iterable[int]]) -> dict[tuple[int, ...], SpinEquilibrium]:
    """The spinning equilibria of ``fault_sets``: from the shipped table when it is this airframe's, else computed.

    The shipped file is a JSON read (no solver is imported); computing takes about
    0.2 s a set and imports scipy.
    """
    sets = [tuple(sorted(int(m) for m in f)) for f in fault_sets]
    res = _DATA / f"{airframe.name}.spin.json"
    shipped = parse_spin_table(res.read_text(encoding="utf-8"), airframe) if res.is_file() else None
    if shipped is not None and all(f in shipped for f in sets):
        return {f: shipped[f] for f in sets}
    return spin_table(airframe, sets)


def main(argv: list[str] | None = None) -> int:
    """``python -m mixers.spin AIRFRAME... ``: write mixers/data/<airframe>.spin.json for each (equilibrium_only sets)."""
    import sys
    from pathlib import Path

    from mixers.airframe import load_airframe
    from mixers.table import default_table

    names = argv if argv is not None else sys.argv[1:]
    for name in names:
        af = load_airframe(name)
        sets = [e.failed for e in default_table(af) if e.status == "equilibrium_only"]
        path = Path(__file__).parent / "data" / f"{af.name}.spin.json"
        path.write_text(spin_table_json(af, spin_table(af, sets)), encoding="utf-8")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
