"""Lumped-capacitance thermal network of the elements (paper, eqs. 1-7).

Each element is a sphere of radius ``R`` = layer height / 2:

* surface ``A = 4 pi R^2`` (eq. 1), volume ``V = 4/3 pi R^3`` (eq. 2),
  heat capacity ``C = rho V c_p`` (from eq. 3);
* each of its six faces has the contact area ``A_c = A / 6`` (eq. 4);
* conduction through a face has the resistance ``L / (k A_c)`` (eq. 6) with the
  characteristic length ``L = R / 3`` as printed in eq. 7 (``characteristic_length_ratio``;
  ``V / A_c`` is really ``2 R``, see ``docs/model.md``).

Between two elements the two half-resistances are averaged (equal elements give eq. 6
exactly); to the plate the plate's conductivity is used; an exposed face loses
``h A_c (T - T_amb)`` by free convection, plus optional grey-body radiation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .contacts import N_FACES, Contacts
from .elements import Elements
from .enthalpy import Enthalpy, Table, parse_table
from .parameters import Parameters

STEFAN_BOLTZMANN = 5.670374419e-8  # W m-2 K-4 (CODATA 2018, exact)


def segment_positions(indptr: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions of the entries of ``rows`` in a CSR-like layout (``indptr``), all at once.

    Returns
    -------
    positions, counts : ndarray
        ``positions`` (sum of counts,) index the entries row after row; ``counts`` (len(rows),)
        are the entries per row.
    """
    start, stop = indptr[rows], indptr[rows + 1]
    counts = stop - start
    offsets = np.cumsum(counts) - counts
    return np.arange(int(counts.sum())) - np.repeat(offsets - start, counts), counts


def grouped(keys: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``keys``' stable order and where each value's run starts in it (``n + 1`` entries,
    keys in ``0 .. n-1``): the CSR layout of items grouped by key. A radix sort when the
    keys fit in 16 bits (a few times faster than the merge sort of int64 keys, the same
    order), the starts from a count of the keys."""
    small = keys.astype(np.uint16) if n <= 1 << 16 else keys
    ptr = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(keys, minlength=n), out=ptr[1:])
    return np.argsort(small, kind="stable"), ptr


def unique_sorted(values: np.ndarray) -> np.ndarray:
    """``np.unique(values)`` by a sort: numpy 2's hashing ``np.unique`` is many times slower
    on integer arrays of many distinct values (8.4 ms against 0.13 ms on 6,000 here), and
    the stepping calls it at every macro step."""
    s = np.sort(values)
    if len(s) < 2:
        return s
    keep = np.empty(len(s), bool)
    keep[0] = True
    np.not_equal(s[1:], s[:-1], out=keep[1:])
    return s[keep]


@dataclass(frozen=True, eq=False)
class Network:
    """Conductances and capacities; which of them act at a time is the stepper's business.

    Attributes
    ----------
    capacity : ndarray, shape (n,)
        Heat capacity of each element, J/K.
    first, second : ndarray of int, shape (m,)
        Contact pairs, ``first < second``.
    conductance : ndarray, shape (m,)
        Conductance of each contact, W/K.
    plate_conductance : ndarray, shape (n,)
        Conductance to the plate, W/K; 0 for elements off the plate.
    face_convection : ndarray, shape (n,)
        ``h A_c`` of one exposed face, W/K.
    face_radiation : ndarray, shape (n,)
        ``emissivity sigma A_c`` of one exposed face, W/K^4 (0 with radiation off).
    face_area : ndarray, shape (n,)
        ``A_c`` of one face, m^2 (for a convection coefficient that changes in time).
    interface_weight : ndarray, shape (m,)
        Weight of ``first`` in the temperature of the interface of each contact,
        ``T_if = w T_first + (1 - w) T_second``: with equal heat flux through both
        half-resistances, ``w = R_second / (R_first + R_second)`` (0.5 for equal elements).
    n_faces : int
        Faces per element (6).
    """

    capacity: np.ndarray
    first: np.ndarray
    second: np.ndarray
    conductance: np.ndarray
    plate_conductance: np.ndarray
    face_convection: np.ndarray
    face_radiation: np.ndarray
    face_area: np.ndarray
    interface_weight: np.ndarray | None = None
    n_faces: int = N_FACES
    enthalpy: Enthalpy | None = None  # a temperature-dependent specific heat
    mass: np.ndarray | None = None  # kg per element (with ``enthalpy``)
    #: a temperature-dependent conductivity: its table and each element's half-resistance
    #: times conductivity, K m / W * W/(m K) = K/W * W/(m K) (``length / contact_area``)
    conductivity_table: Table | None = None
    half_length_area: np.ndarray | None = None

    @property
    def nonlinear(self) -> bool:
        """Whether a property depends on temperature."""
        return self.enthalpy is not None or self.conductivity_table is not None

    @property
    def n(self) -> int:
        return len(self.capacity)

    def conductance_matrix(self, conductance: np.ndarray | None = None) -> sp.csr_array:
        """Symmetric off-diagonal conductances ``K[i, j] = G_ij``, shape (n, n), W/K (the
        network's, or those given per contact)."""
        g = self.conductance if conductance is None else conductance
        rows = np.concatenate([self.first, self.second])
        cols = np.concatenate([self.second, self.first])
        return sp.csr_array((np.concatenate([g, g]), (rows, cols)), shape=(self.n, self.n))

    def conductance_at(
        self, k: np.ndarray, first: np.ndarray | None = None, second: np.ndarray | None = None
    ) -> np.ndarray:
        """With a conductivity table: the conductance of each contact (or of the pairs
        ``first``, ``second``), each half at its element's conductivity ``k``, W/K."""
        i = self.first if first is None else first
        j = self.second if second is None else second
        la = self.half_length_area
        return 2.0 / (la[i] / k[i] + la[j] / k[j])

    def stability_limit(self, max_temperature: float) -> float:
        """Largest forward-Euler step that is stable in every activation state, s.

        Gershgorin: the eigenvalues of ``C^-1 (D - K)`` are at most ``2 D_i / C_i`` where
        ``D_i`` bounds the diagonal (all contacts and the plate conducting, all faces
        convecting, radiation linearised at ``max_temperature``); Euler is stable for
        ``dt <= 2 / lambda_max``.
        """
        degree = np.bincount(self.first, self.conductance, self.n) + np.bincount(
            self.second, self.conductance, self.n
        )
        diag = (
            degree
            + self.plate_conductance
            + self.n_faces * (self.face_convection + 4 * self.face_radiation * max_temperature**3)
        )
        with np.errstate(divide="ignore"):
            limits = np.where(diag > 0, self.capacity / diag, np.inf)
        return float(limits.min()) if self.n else math.inf


def build_network(
    elements: Elements, contacts: Contacts, params: Parameters, capacity: str = "sphere"
) -> Network:
    """Conductances and capacities of the paper's sphere elements.

    Parameters
    ----------
    elements : Elements
    contacts : Contacts
    params : Parameters
    capacity : {"sphere", "extruded"}
        Heat capacity from the sphere's volume (eq. 2) or from the extruded plastic the
        element stands for; conductances and areas are the sphere's either way.

    Returns
    -------
    Network
    """
    radius = elements.height / 2
    area = 4 * math.pi * radius**2  # eq. 1
    volume = 4.0 / 3.0 * math.pi * radius**3  # eq. 2
    if capacity == "extruded":
        volume = elements.volume
    enthalpy = parse_table(params.specific_heat_table) if params.specific_heat_table else None
    mass = params.density * volume
    # (with a cp table, the capacity is the smallest: what bounds the stable step)
    capacity_jk = mass * (enthalpy.minimum if enthalpy else params.specific_heat)  # eq. 3
    contact_area = params.contact_area_fraction * area  # eq. 4
    length = params.characteristic_length_ratio * radius  # eq. 7
    k_table = (
        parse_table(params.conductivity_table, "conductivity_table")
        if params.conductivity_table
        else None
    )
    # (with a k table, the conductances are the largest: what bounds the stable step)
    k = float(k_table.values.max()) if k_table else params.conductivity
    half_resistance = length / (k * contact_area)  # eq. 6
    i, j = contacts.first, contacts.second
    conductance = 2.0 / (half_resistance[i] + half_resistance[j])
    plate = np.where(contacts.plate, params.plate_conductivity * contact_area / length, 0.0)
    radiation = (
        params.emissivity * STEFAN_BOLTZMANN * contact_area
        if params.radiation
        else np.zeros_like(capacity_jk)
    )
    return Network(
        capacity=capacity_jk,
        first=i,
        second=j,
        conductance=conductance,
        plate_conductance=plate,
        face_convection=params.convection_coefficient * contact_area,
        face_radiation=radiation,
        face_area=contact_area,
        interface_weight=half_resistance[j] / (half_resistance[i] + half_resistance[j]),
        enthalpy=enthalpy,
        mass=mass if enthalpy else None,
        conductivity_table=k_table,
        half_length_area=length / contact_area if k_table else None,
    )
