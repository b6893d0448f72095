"""Which element faces touch which neighbours, or the build plate.

Every element has six faces (as the paper's cube-like contact, eq. 4), named in the
frame of its road: ``along+`` (towards the next element of the road), ``along-``,
``left``, ``right`` (across the road, seen from above), ``up`` and ``down``.

Rule (documented in ``docs/model.md``):

1. Candidate pairs come from a spatial index (:class:`scipy.spatial.cKDTree`) of element
   centres within reach of each other.
2. Consecutive elements of one road always touch, on ``along+`` / ``along-``.
3. Two elements on one level (centres within ``tol`` layer heights in z) touch if their
   horizontal distance is at most the mean bead width times ``1 + tol``; the face is
   ``along`` if the neighbour lies ahead of or behind the road's end where that face is
   free, otherwise ``left``/``right`` by side.
4. Elements on adjacent levels (vertical distance within ``tol`` of the mean layer
   height) touch if their horizontal offset is at most half the mean bead width: ``up``
   for the lower element, ``down`` for the upper one.
5. A face holds one contact: of several candidates the road neighbour wins, then the
   nearest. A contact stands only if it wins at both its elements.
6. An element whose bottom lies on the lowest bottom of the part touches the plate with
   its ``down`` face.

For the paper's spheres (bead width = layer height) on a cubic grid this gives exactly
the six lattice neighbours.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .elements import Elements

FACES: tuple[str, ...] = ("along+", "along-", "left", "right", "up", "down")
ALONG_PLUS, ALONG_MINUS, LEFT, RIGHT, UP, DOWN = range(6)
N_FACES = len(FACES)
#: An element this many times the median size is searched around on its own.
OUTSIZED = 3.0
#: Candidate pairs filtered at a time (their temporaries: about 100 bytes a pair).
PAIR_BLOCK = 1 << 21

# Contact kinds (issue "bonds"): neighbours along one road, adjacent roads of one layer,
# across layers.
KINDS: tuple[str, ...] = ("intrafilament", "intralayer", "interlayer")


@dataclass(frozen=True, eq=False)
class Contacts:
    """Element-element contacts and plate contacts.

    Attributes
    ----------
    first, second : ndarray of int, shape (m,)
        Element indices with ``first < second`` (``second`` is deposited later, and the
        contact forms when it is).
    face_first, face_second : ndarray of int8, shape (m,)
        Face of ``first`` touching ``second`` and vice versa (index into :data:`FACES`).
    kind : ndarray of int8, shape (m,)
        Index into :data:`KINDS`.
    plate : ndarray of bool, shape (n,)
        Elements whose ``down`` face lies on the build plate.
    """

    first: np.ndarray
    second: np.ndarray
    face_first: np.ndarray
    face_second: np.ndarray
    kind: np.ndarray
    plate: np.ndarray

    def __len__(self) -> int:
        return len(self.first)


def find_contacts(
    elements: Elements, tolerance: float, width: np.ndarray | None = None
) -> Contacts:
    """Find the contacts of ``elements``.

    Parameters
    ----------
    elements : Elements
    tolerance : float
        Relative slack on distances (``Parameters.contact_tolerance``).
    width : ndarray, shape (n,), optional
        Bead width of each element, m; the sphere's diameter (layer height) by default.

    Returns
    -------
    Contacts
    """
    pos = elements.position
    height = elements.height
    n = len(pos)
    width = height if width is None else np.asarray(width, dtype=float)
    spacing = elements.spacing
    # elements far bigger than the typical (a layer laid in the air, a blob) are searched
    # around one by one: in the common search they would widen it for all, O(n^2)
    big = _outsized(width, height, spacing)
    normal = ~big
    w_max = float(width[normal].max(initial=0.0))
    h_max = float(height[normal].max(initial=0.0))
    # search in space with z stretched so that one sphere holds the neighbours on the same
    # level (out to a bead width) and on the adjacent ones (a layer up, half a width
    # across) but not two levels away: a third of the candidates of a plain sphere
    stretch = 0.85 * w_max / h_max if h_max > 0 else 1.0
    reach = (1 + tolerance) * max(
        np.hypot(w_max, stretch * tolerance * h_max),
        float(spacing[normal].max(initial=0.0)) * max(1.0, stretch),
    )
    scaled = pos * np.array([1.0, 1.0, stretch])
    tree = cKDTree(scaled) if n > 1 else None
    pairs = tree.query_pairs(reach, output_type="ndarray") if n > 1 else np.empty((0, 2), int)
    if n > 1 and big.any():
        b = np.flatnonzero(big)
        w, h = np.maximum(width[b], w_max), np.maximum(height[b], h_max)
        radius = (1 + tolerance) * (
            np.hypot(w, stretch * (1 + tolerance) * h) + spacing[b] * max(1.0, stretch)
        )
        found = tree.query_ball_point(scaled[b], radius)
        extra = [(k, m) for k, near in zip(b.tolist(), found, strict=True) for m in near if m != k]
        if extra:
            pairs = np.unique(np.sort(np.vstack([pairs, np.array(extra)]), axis=1), axis=0)
    # the candidates (some 15 an element) filtered a block at a time: their temporaries
    # would otherwise be the peak of the whole run (2.3 GB for 1.2 million elements)
    blocks = [
        _touching(elements, width, tolerance, pairs[k : k + PAIR_BLOCK])
        for k in range(0, max(len(pairs), 1), PAIR_BLOCK)  # (one block, empty, if none)
    ]
    del pairs
    i, j, d, dz, dh, consecutive, level = (np.concatenate([b[k] for b in blocks]) for k in range(7))
    del blocks
    vertical = ~consecutive & ~level

    face_i = _horizontal_face(elements, i, d)
    face_j = _horizontal_face(elements, j, -d)
    face_i[vertical] = np.where(dz[vertical] > 0, UP, DOWN)
    face_j[vertical] = np.where(dz[vertical] > 0, DOWN, UP)
    face_i[consecutive] = ALONG_PLUS
    face_j[consecutive] = ALONG_MINUS

    dist = np.hypot(dh, dz)
    keep = _one_contact_per_face(n, i, j, face_i, face_j, consecutive, dist)
    i, j, face_i, face_j, consecutive, vertical = (
        a[keep] for a in (i, j, face_i, face_j, consecutive, vertical)
    )
    kind = np.where(consecutive, 0, np.where(vertical, 2, 1)).astype(np.int8)

    bottom = pos[:, 2] - height / 2
    floor = bottom.min() if n else 0.0
    plate = bottom <= floor + tolerance * height
    # a plate element's down face is the plate's (nothing can be below it anyway)
    order = np.lexsort((j, i))
    return Contacts(
        first=i[order],
        second=j[order],
        face_first=face_i[order].astype(np.int8),
        face_second=face_j[order].astype(np.int8),
        kind=kind[order],
        plate=plate,
    )


def _touching(
    elements: Elements, width: np.ndarray, tolerance: float, pairs: np.ndarray
) -> tuple[np.ndarray, ...]:
    """Of candidate ``pairs`` those that touch (rules 2-4): ``i < j``, the displacement
    ``d`` from ``i`` to ``j``, its ``dz`` and horizontal ``dh``, whether they are road
    neighbours and whether on one level."""
    pos, height = elements.position, elements.height
    i, j = np.sort(pairs, axis=1).T.astype(np.int64)
    d = pos[j] - pos[i]
    dz = d[:, 2]
    dh = np.hypot(d[:, 0], d[:, 1])
    h_mean = 0.5 * (height[i] + height[j])
    w_mean = 0.5 * (width[i] + width[j])
    consecutive = (elements.road[i] == elements.road[j]) & (j == i + 1)
    level = np.abs(dz) <= tolerance * h_mean
    stacked = np.abs(np.abs(dz) - h_mean) <= tolerance * h_mean
    # elements further along a straight stretch of their own road are in line behind their
    # road neighbours: they would only take a side face from an adjacent road's element
    # (across a hairpin, where the road doubles back, they do touch)
    gap = (j - i).astype(float)
    in_line = np.hypot(dh, dz) >= 0.9 * gap * elements.spacing[i]
    near_in_road = (elements.road[i] == elements.road[j]) & ~consecutive & in_line
    touch = consecutive | (
        ~near_in_road
        & (
            (level & (dh <= w_mean * (1 + tolerance)))
            | (stacked & (dh <= 0.5 * w_mean * (1 + tolerance)))
        )
    )
    return tuple(a[touch] for a in (i, j, d, dz, dh, consecutive, level))


def _outsized(width: np.ndarray, height: np.ndarray, spacing: np.ndarray) -> np.ndarray:
    """Elements more than :data:`OUTSIZED` times the median in width, height or spacing."""
    if len(width) < 2:
        return np.zeros(len(width), bool)
    return (
        (width > OUTSIZED * np.median(width))
        | (height > OUTSIZED * np.median(height))
        | (spacing > OUTSIZED * np.median(spacing))
    )


def _horizontal_face(elements: Elements, e: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Face of elements ``e`` towards displacements ``d`` (shape (m, 3)), in-plane."""
    t = elements.tangent[e]
    ahead = d[:, 0] * t[:, 0] + d[:, 1] * t[:, 1]
    side = t[:, 0] * d[:, 1] - t[:, 1] * d[:, 0]
    free_ahead = elements.last_in_road[e]
    free_behind = elements.first_in_road[e]
    along = np.abs(ahead) > np.abs(side)
    face = np.where(side > 0, LEFT, RIGHT)
    face = np.where(along & (ahead > 0) & free_ahead, ALONG_PLUS, face)
    face = np.where(along & (ahead < 0) & free_behind, ALONG_MINUS, face)
    return face.astype(np.int64)


def _one_contact_per_face(
    n: int,
    i: np.ndarray,
    j: np.ndarray,
    face_i: np.ndarray,
    face_j: np.ndarray,
    priority: np.ndarray,
    dist: np.ndarray,
) -> np.ndarray:
    """Mask of pairs that win their face at both ends (road neighbours first, then nearest).

    Pairs that lose to a settled contact drop out, and the rest compete again, so a pair
    is not lost to a rival that itself failed at its other end.
    """
    m = len(i)
    alive = np.ones(m, bool)
    settled = np.zeros(m, bool)
    slot_i = i * N_FACES + face_i
    slot_j = j * N_FACES + face_j
    slots = np.concatenate([slot_i, slot_j])
    rank = np.concatenate([~priority, ~priority]).astype(np.int8)
    # one sort by (slot, road neighbour first, nearest); later rounds keep its order
    order = np.lexsort((np.concatenate([dist, dist]), rank, slots))
    pair = np.concatenate([np.arange(m), np.arange(m)])[order]
    slots = slots[order]
    for _ in range(16):
        live = (alive & ~settled) | settled
        keep = live[pair]
        p, s = pair[keep], slots[keep]
        winner = np.ones(len(s), bool)
        winner[1:] = s[1:] != s[:-1]
        wins = np.bincount(p[winner], minlength=m)
        newly = (wins == 2) & alive & ~settled
        if not newly.any():
            break
        settled |= newly
        occupied = np.zeros(n * N_FACES, bool)
        occupied[slot_i[settled]] = True
        occupied[slot_j[settled]] = True
        alive &= settled | ~(occupied[slot_i] | occupied[slot_j])
    return settled
