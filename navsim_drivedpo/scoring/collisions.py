"""No at-fault collision (NC) and time to collision (TTC), vectorized (docs/pdms.md §9.1, §9.5).

Both metrics reduce to a *first event* per (candidate, object) (the "equivalent form" of the spec):
NC looks at the first step whose ego box touches the object box; TTC at the first (t, s) in lexicographic
order whose projected ego box touches the object box at t + s while the ego speed at t is >= 0.005.
Contacts are found with a bounding-circle broad phase and an exact separating-axis test on the closed
boxes (touching counts, as GEOS ``intersects``); pairs within 1e-7 m of touching are decided by shapely.
Classification (front bumper segment, centroids) uses shapely on the event pairs only.
"""

from __future__ import annotations

from typing import Optional, Tuple

import numpy as np
import shapely

from ..common.vehicle import HALF_LENGTH, HALF_WIDTH
from ..simulation.backend import Stage
from .scene_context import STOPPED_SPEED, ScoringContext

EGO_RADIUS = float(np.hypot(HALF_LENGTH, HALF_WIDTH))
EGO_HL, EGO_HW = HALF_LENGTH, HALF_WIDTH
AMBIGUOUS = 1e-7  # m: SAT margins smaller than this are re-checked with GEOS
TTC_OFFSETS = (0, 3, 6, 9)
TTC_SPEED = 0.005  # m/s (strict <) skips a TTC event without ignoring the token
AHEAD = np.deg2rad(30)
BEHIND = np.deg2rad(150)


def _obb_margin(ec, ecos, esin, oc, ocos, osin, ohl, ohw) -> np.ndarray:
    """Separating-axis margin of the ego box (centre ec, heading cos/sin) and object boxes (centre oc,
    heading cos/sin, half length/width), all (K, ...) arrays, in a local frame: > 0 overlap, < 0 separated."""
    tx, ty = oc[:, 0] - ec[:, 0], oc[:, 1] - ec[:, 1]
    # |cos| of the angles between the two boxes' axes
    c_uu = np.abs(ecos * ocos + esin * osin)  # ego u . obj u
    c_uv = np.abs(-ecos * osin + esin * ocos)  # ego u . obj v
    margin = (EGO_HL + ohl * c_uu + ohw * c_uv) - np.abs(tx * ecos + ty * esin)  # ego u axis
    np.minimum(margin, (EGO_HW + ohl * c_uv + ohw * c_uu) - np.abs(-tx * esin + ty * ecos), out=margin)  # ego v
    np.minimum(margin, (ohl + EGO_HL * c_uu + EGO_HW * c_uv) - np.abs(tx * ocos + ty * osin), out=margin)  # obj u
    np.minimum(margin, (ohw + EGO_HL * c_uv + EGO_HW * c_uu) - np.abs(-tx * osin + ty * ocos), out=margin)  # obj v
    return margin


def _ring(quads: np.ndarray) -> np.ndarray:
    return shapely.polygons(np.concatenate([quads, quads[:, :1]], axis=1))


def _near_pairs(objs, ecx, ecy, steps, mask):
    """Broad phase of :func:`box_contacts`: (p, t, o) index arrays, grouped by object, of the ego centres
    ecx / ecy (P, T) within EGO_RADIUS + the object's radius (+ 1e-6 m) of a present object's centre at step
    ``steps[t]``, eligible under ``mask`` (P, T) when given. None when no object passes the pruning."""
    P, T = ecx.shape
    oc = objs.centers[:, steps]  # (O, T, 2)
    present = objs.present[:, steps]  # (O, T)
    ps, ts, os_ = [], [], []
    mask_flat = mask.reshape(-1) if mask is not None else None
    # per-candidate bounding box of its (shifted) centre track, for object-level pruning
    bx0, bx1 = ecx.min(axis=1), ecx.max(axis=1)
    by0, by1 = ecy.min(axis=1), ecy.max(axis=1)
    for o in range(len(objs.tokens)):
        pres = present[o]
        if not pres.any():
            continue
        lim = EGO_RADIUS + objs.radius[o] + 1e-6
        ox, oy = oc[o, pres, 0], oc[o, pres, 1]
        cand = np.flatnonzero(
            (bx0 <= ox.max() + lim) & (bx1 >= ox.min() - lim) & (by0 <= oy.max() + lim) & (by1 >= oy.min() - lim)
        )
        if len(cand) == 0:
            continue
        full = len(cand) == P
        dx = (ecx if full else ecx[cand]) - oc[o, :, 0]
        dy = (ecy if full else ecy[cand]) - oc[o, :, 1]
        d2 = dx * dx + dy * dy  # (P', T)
        near = (d2 <= lim * lim) & pres[None, :]
        p, t = np.nonzero(near)
        p = cand[p]
        if mask is not None:  # eligibility checked on the few near pairs only
            keep = mask_flat[p * T + t]
            p, t = p[keep], t[keep]
        ps.append(p)
        ts.append(t)
        os_.append(np.full(len(p), o))
    if not ps:
        return None
    return np.concatenate(ps), np.concatenate(ts), np.concatenate(os_)


def _touching(objs, p, t, o, steps, ecx, ecy, origin, ego_quads, ego_cos, ego_sin, shift) -> np.ndarray:
    """Narrow phase of :func:`box_contacts`: (K,) True where the near pair (p, t, o) touches, by the OBB
    separation margin (m, relative to ``origin``), with shapely deciding margins within AMBIGUOUS of zero."""
    T = ecx.shape[1]
    st = steps[t]
    lin = p * T + t  # flat gathers are cheaper than 2-D fancy indexing
    ec = np.stack([ecx.reshape(-1)[lin], ecy.reshape(-1)[lin]], axis=-1) - origin
    olin = o * objs.present.shape[1] + st
    oc_pairs = objs.centers.reshape(-1, 2)[olin] - origin
    margin = _obb_margin(
        ec,
        ego_cos.reshape(-1)[lin],
        ego_sin.reshape(-1)[lin],
        oc_pairs,
        objs.cos.reshape(-1)[olin],
        objs.sin.reshape(-1)[olin],
        objs.half_length[o],
        objs.half_width[o],
    )
    hit = margin > AMBIGUOUS
    amb = np.abs(margin) <= AMBIGUOUS
    if amb.any():
        quads = ego_quads[p[amb], t[amb]]
        if shift is not None:
            quads = quads + shift[p[amb], t[amb]][:, None, :]
        hit[amb] = shapely.intersects(_ring(quads), shapely.polygons(objs.corners[o[amb], st[amb]]))
    return hit


def box_contacts(
    ctx: ScoringContext,
    ego_quads: np.ndarray,
    ego_centers: np.ndarray,
    ego_cos: np.ndarray,
    ego_sin: np.ndarray,
    step_offset: int,
    mask: Optional[np.ndarray] = None,
    shift: Optional[np.ndarray] = None,
    first_only: bool = False,
) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Contacts (closed boxes touching counts) between ego boxes at steps t = 0..T-1 and the objects present
    at step t + step_offset. ego_quads (P, T, 4, 2) global ring corners FL, RL, RR, FR, translated by
    ``shift`` (P, T, 2) when given (TTC projection); ego_centers (P, T, 2) already translated; mask (P, T)
    optional eligibility. Returns (p, t, o) index arrays of contacts (only the first t of every (p, o) when
    ``first_only``). The compiled path (backend "numba") is :func:`compiled_contacts`."""
    objs = ctx.objects
    P, T = ego_centers.shape[:2]
    O = len(objs.tokens)
    if O == 0:
        return (np.zeros(0, int),) * 3
    origin = ego_centers[0, 0]
    steps = np.arange(T) + step_offset
    ecx, ecy = np.ascontiguousarray(ego_centers[..., 0]), np.ascontiguousarray(ego_centers[..., 1])
    pairs = _near_pairs(objs, ecx, ecy, steps, mask)
    if pairs is None:
        return (np.zeros(0, int),) * 3
    p, t, o = pairs
    if len(p) == 0:
        return p, t, o
    hit = _touching(objs, p, t, o, steps, ecx, ecy, origin, ego_quads, ego_cos, ego_sin, shift)
    p, t, o = p[hit], t[hit], o[hit]
    if first_only and len(p):  # grouped by object, then candidate, then t: keep the first t of each (o, p)
        key = o.astype(np.int64) * P + p
        keep = np.ones(len(key), dtype=bool)
        keep[1:] = key[1:] != key[:-1]
        p, t, o = p[keep], t[keep], o[keep]
    return p, t, o


def compiled_contacts(ctx, states, coords, cos, sin, offsets=(0,), ttc=False):
    """:func:`box_contacts` (``first_only``) with the compiled broad phase (:func:`.kernels.contact_pairs`), for
    every step offset s of ``offsets`` in one pass: ego boxes ``coords`` (P, T, 5, 2) of ``states`` (P, T, 11);
    with ``ttc`` their centres are translated by (cos h * speed, sin h * speed) * s * 0.1 and pairs are
    eligible where speed >= TTC_SPEED (``ttc``: a bool or one bool per offset). Margins within AMBIGUOUS of zero
    are decided by GEOS, as in the numpy path. Returns (p, t, o, offset index), the first contact t of each
    (p, offset, o)."""
    from .kernels import HIT, contact_pairs

    objs = ctx.objects
    if len(objs.tokens) == 0:
        return (np.zeros(0, int),) * 4
    obj = (objs.centers, objs.present, objs.cos, objs.sin, objs.half_length, objs.half_width)
    offs = np.asarray(offsets, dtype=np.int64)
    flags = np.broadcast_to(np.asarray(ttc, dtype=np.bool_), offs.shape).copy()
    p, t, o, kind, si = contact_pairs(
        states, coords, cos, sin, obj, objs.radius, offs, flags, flags, TTC_SPEED, EGO_RADIUS, AMBIGUOUS
    )
    hit = kind == HIT
    amb = ~hit
    if amb.any():
        pa, ta = p[amb], t[amb]
        st = ta + offs[si[amb]]
        quads = coords[pa, ta, :4]
        if flags.any():
            speed = np.hypot(states[pa, ta, 3], states[pa, ta, 4])
            dt = offs[si[amb]].astype(np.float64) * 0.1
            shift = np.stack([(cos[pa, ta] * speed) * dt, (sin[pa, ta] * speed) * dt], axis=-1)
            quads = np.where(flags[si[amb]][:, None, None], quads + shift[:, None, :], quads)
        hit[amb] = shapely.intersects(_ring(quads), shapely.polygons(objs.corners[o[amb], st]))
    p, t, o, si = p[hit], t[hit], o[hit], si[hit]
    if len(p):  # (p, offset, o, t) order: keep the first t of each (p, offset, o)
        key = (p.astype(np.int64) * len(offs) + si) * len(objs.tokens) + o
        keep = np.ones(len(key), dtype=bool)
        keep[1:] = key[1:] != key[:-1]
        p, t, o, si = p[keep], t[keep], o[keep], si[keep]
    return p, t, o, si


def compiled_nc_ttc_contacts(ctx, states, coords, cos, sin):
    """The contacts of NC and of TTC in one compiled pass over the candidates (offsets 0 unshifted, then
    TTC_OFFSETS shifted and masked): ((p, t, o) of NC, (p, t, o, TTC offset index)), as
    :func:`compiled_contacts` gives them one metric at a time."""
    offs = (0,) + tuple(TTC_OFFSETS)
    p, t, o, si = compiled_contacts(ctx, states, coords, cos, sin, offs, (False,) + (True,) * len(TTC_OFFSETS))
    nc = si == 0
    return (p[nc], t[nc], o[nc]), (p[~nc], t[~nc], o[~nc], si[~nc] - 1)


class _NumpyContacts:
    """The contact search of NC and TTC in numpy (:func:`box_contacts`)."""

    @staticmethod
    def nc_contacts(ctx, states, coords, cos, sin):
        """(p, t, o): the first contact step t of every (candidate p, object o) at offset 0."""
        return box_contacts(ctx, coords[:, :, :4], coords[:, :, 4], cos, sin, 0, first_only=True)

    @staticmethod
    def ttc_contacts(ctx, states, coords, cos, sin):
        """(p, t, o, offset index): for every TTC offset s of TTC_OFFSETS, the first contact t of every (p, o) of
        the ego box projected s x 0.1 s ahead at its speed (steps with speed >= TTC_SPEED only)."""
        speeds = np.hypot(states[..., 3], states[..., 4])
        dxy = np.stack([cos * speeds, sin * speeds], axis=-1)  # (P, T, 2)
        moving = speeds >= TTC_SPEED
        ps, ts, os_, sis = [], [], [], []
        for si, s in enumerate(TTC_OFFSETS):
            shift = dxy * (float(s) * 0.1)
            p, t, o = box_contacts(ctx, coords[:, :, :4], coords[:, :, 4] + shift, cos, sin, s, moving, shift, True)
            ps.append(p)
            ts.append(t)
            os_.append(o)
            sis.append(np.full(len(p), si))
        return np.concatenate(ps), np.concatenate(ts), np.concatenate(os_), np.concatenate(sis)

    @staticmethod
    def nc_ttc_contacts(ctx, states, coords, cos, sin):
        """None: the numpy search runs once per metric (no fused pass)."""
        return None


class _CompiledContacts:
    """The contact search with the compiled broad phase (:func:`compiled_contacts`)."""

    @staticmethod
    def nc_contacts(ctx, states, coords, cos, sin):
        return compiled_contacts(ctx, states, coords, cos, sin)[:3]

    @staticmethod
    def ttc_contacts(ctx, states, coords, cos, sin):
        return compiled_contacts(ctx, states, coords, cos, sin, TTC_OFFSETS, True)

    nc_ttc_contacts = staticmethod(compiled_nc_ttc_contacts)


#: the contact search of NC and TTC, numpy and compiled (the same contacts, listed in different orders)
COLLISIONS = Stage("NC / TTC contacts", numpy=_NumpyContacts, numba=_CompiledContacts)


#: where our vectorized angle is this close to a decision (|dot| = 1, where arccos turns NaN, or the 30 / 150 deg
#: thresholds), nuPlan's own arithmetic decides (:func:`_relative_angle`)
_DOT_EDGE = 1e-12
_ANGLE_EDGE = 1e-9


def _nuplan_relative_angle(x: float, y: float, h: float, cx: float, cy: float) -> float:
    """nuPlan ``get_agent_relative_angle`` with its own operations: ``np.dot`` of the heading vector with
    ``v / np.linalg.norm(v)`` (BLAS ``ddot``, whose rounding, e.g. fused multiply-adds, differs from a plain
    ``a*b + c*d`` by an ulp)."""
    v = np.array([cx - x, cy - y])
    with np.errstate(invalid="ignore", divide="ignore"):
        return float(np.arccos(np.dot(np.array([np.cos(h), np.sin(h)]), v / np.linalg.norm(v))))


def _relative_angle(rear: np.ndarray, centroid: np.ndarray) -> np.ndarray:
    """nuPlan get_agent_relative_angle: arccos(heading . unit(c - p)); NaN when undefined.

    Vectorized, then recomputed with nuPlan's own ``np.dot`` / ``np.linalg.norm`` where the result is within
    rounding of a decision: |dot| within 1e-12 of 1 (an object straight ahead / behind on the ego's axis, e.g. an
    IDM agent snapped onto a baseline collinear with the ego's path: ours 1 + 1 ulp -> NaN -> "not ahead", nuPlan's
    1 - 1 ulp -> ahead) or the angle within 1e-9 rad of the 30 / 150 deg thresholds. Elsewhere both are equal to
    the decision."""
    dx = centroid[:, 0] - rear[:, 0]
    dy = centroid[:, 1] - rear[:, 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        n = np.sqrt(dx * dx + dy * dy)
        dot = np.cos(rear[:, 2]) * (dx / n) + np.sin(rear[:, 2]) * (dy / n)
        ang = np.arccos(dot)
        edge = ~(np.abs(np.abs(dot) - 1.0) > _DOT_EDGE)  # NaN included
        edge |= (np.abs(ang - AHEAD) < _ANGLE_EDGE) | (np.abs(ang - BEHIND) < _ANGLE_EDGE)
    for i in np.flatnonzero(edge):
        ang[i] = _nuplan_relative_angle(rear[i, 0], rear[i, 1], rear[i, 2], centroid[i, 0], centroid[i, 1])
    return ang


def _first_events(P: int, O: int, cand: np.ndarray, obj: np.ndarray, order: np.ndarray):
    """Keep the first (lowest ``order``) event per (candidate, object)."""
    if len(cand) == 0:
        return cand, obj, order
    key = cand.astype(np.int64) * O + obj
    srt = np.lexsort((order, key))
    key_s = key[srt]
    first = np.ones(len(srt), dtype=bool)
    first[1:] = key_s[1:] != key_s[:-1]
    sel = srt[first]
    return cand[sel], obj[sel], order[sel]


def no_at_fault_collisions(
    ctx, states, coords, multiple, non_drivable, backend="numpy", trig=None, contacts=None
) -> np.ndarray:
    """(P,) NC in {0, 0.5, 1}. ctx: ScoringContext; states (P, T, 11), coords (P, T, 5, 2), multiple /
    non_drivable (P, T) bool; trig: (cos, sin) of the state headings when already computed; contacts (numba):
    the (p, t, o) contacts when already found (:func:`compiled_nc_ttc_contacts`)."""
    P, T = states.shape[:2]
    objs = ctx.objects
    O = len(objs.tokens)
    nc = np.ones(P)
    if O == 0:
        return nc
    cos, sin = trig if trig is not None else (np.cos(states[..., 2]), np.sin(states[..., 2]))
    c, t, o = contacts if contacts is not None else COLLISIONS(backend).nc_contacts(ctx, states, coords, cos, sin)
    c, o, t = _first_events(P, O, c, o, t)
    if len(c) == 0:
        return nc
    st = states[c, t]
    speed = np.hypot(st[:, 3], st[:, 4])
    ego_stopped = speed <= STOPPED_SPEED
    stopped_track = objs.stopped[o]
    # priority chain: stopped ego (never at fault), stopped track (at fault), then for the active pairs only
    # (so only they need box geometry): rear (never at fault), front (at fault), lateral (at fault when the
    # ego is in multiple lanes or off the drivable area)
    at_fault = ~ego_stopped & stopped_track
    active = np.flatnonzero(~ego_stopped & ~stopped_track)
    if len(active):
        ca, ta, oa = c[active], t[active], o[active]
        track_polys, centroid = ctx.track_geometry(oa, ta)
        behind = _relative_angle(st[active, :3], centroid) > BEHIND
        bumper = shapely.linestrings(np.stack([coords[ca, ta, 0], coords[ca, ta, 3]], axis=1))
        front = shapely.intersects(bumper, track_polys)
        at_fault[active] = ~behind & (front | (multiple[ca, ta] | non_drivable[ca, ta]))
    np.minimum.at(nc, c[at_fault], objs.penalty[o[at_fault]])
    return nc


def time_to_collision(
    ctx, states, coords, multiple, non_drivable, backend="numpy", trig=None, contacts=None
) -> np.ndarray:
    """(P,) TTC in {0, 1}; the arguments as :func:`no_at_fault_collisions` (contacts: (p, t, o, offset index))."""
    P, T = states.shape[:2]
    objs = ctx.objects
    O = len(objs.tokens)
    ttc = np.ones(P)
    if O == 0:
        return ttc
    cos, sin = trig if trig is not None else (np.cos(states[..., 2]), np.sin(states[..., 2]))
    n_off = len(TTC_OFFSETS)
    p, t, o, si = contacts if contacts is not None else COLLISIONS(backend).ttc_contacts(ctx, states, coords, cos, sin)
    c, o, ordr = _first_events(P, O, p, o, t * n_off + si)
    if len(c) == 0:
        return ttc
    t = ordr // n_off
    s = np.asarray(TTC_OFFSETS)[ordr % n_off]
    rear = states[c, t, :3]
    _, centroid = ctx.track_geometry(o, t + s)
    ang = _relative_angle(rear, centroid)
    ahead = ang < AHEAD
    behind = ang > BEHIND
    in_inter = np.zeros(len(c), dtype=bool)
    for i in ctx.intersection_idx:
        in_inter |= shapely.contains_xy(ctx.polygons[i], rear[:, 0], rear[:, 1])
    cond = ahead | ((multiple[c, t] | non_drivable[c, t] | in_inter) & ~behind)
    ttc[c[cond]] = 0.0
    return ttc
