"""The active network: what the stepping methods change as elements arrive.

Elements are activated in deposition order, so the deposited ones are always a prefix
``0 .. na-1``. An element not yet deposited has temperature 0 and weight 0, so it neither
changes nor feeds its neighbours. A face is exposed (convection, optional radiation) until
the neighbour it faces is deposited; then it conducts.
"""

from __future__ import annotations

import math

import numpy as np

from ..network import Network, grouped
from .events import EnergyBalance, convection_at
from .problem import Problem


class Deposition:
    """What a deposition changes in the network: the new elements' exposed faces and plate
    contact, and the contacts to earlier elements that form with them (grouped by their
    later element)."""

    def __init__(self, network: Network):
        self.network = network
        by_second, self.ptr = grouped(network.second, network.n)
        self.first = network.first[by_second]
        self.second = network.second[by_second]
        self.conductance = network.conductance[by_second]

    def deposit(
        self, a: int, b: int, gp: np.ndarray, n_open: np.ndarray, diag: np.ndarray, hA: np.ndarray
    ) -> np.ndarray:
        """Deposit elements ``a..b-1``: update plate conductance ``gp``, exposed faces
        ``n_open`` and total conductance ``diag`` in place; return the elements whose
        conductances changed (the new ones and their earlier neighbours)."""
        net, new = self.network, slice(a, b)
        gp[new] = net.plate_conductance[new]
        n_open[new] = net.n_faces - (gp[new] > 0)
        diag[new] = gp[new] + hA[new] * n_open[new]
        lo, hi = self.ptr[a], self.ptr[b]
        ends = [np.arange(a, b)]
        for e in (self.first[lo:hi], self.second[lo:hi]):
            # each new contact turns one exposed face of both its elements to conduction
            np.subtract.at(n_open, e, 1.0)
            np.add.at(diag, e, self.conductance[lo:hi] - hA[e])
            ends.append(e)
        return np.concatenate(ends)


def reweight_faces(
    network: Network, h: float, hA: np.ndarray, n_open: np.ndarray, diag: np.ndarray
) -> np.ndarray:
    """Exposed faces at the convection coefficient ``h``: ``diag`` updated in place from the
    faces' old ``hA``; returns the new ``hA`` of one face, W/K."""
    new_ha = network.face_area * h
    diag += (new_ha - hA) * n_open
    return new_ha


class State:
    """The arrays of the active network and the energy accounts of a run.

    Attributes
    ----------
    T : (n,) temperatures, K (0 until deposited, so that ``K @ T`` ignores the element)
    w : (n,) ``1/C`` of deposited elements, 0 before
    n_open : (n,) exposed faces
    diag : (n,) total conductance out of each element, W/K
    gp : (n,) plate conductance of deposited elements, W/K
    hA : (n,) convection of one exposed face, W/K
    na : deposited so far (the first ``na`` elements)
    deposited, lost_air, from_plate : energies so far, J
    steps : steps taken
    """

    def __init__(self, problem: Problem):
        net = self.network = problem.network
        n = net.n
        self.problem = problem
        self.inv_c = 1.0 / net.capacity
        self.T = np.zeros(n)
        self.w = np.zeros(n)
        self.n_open = np.zeros(n)
        self.diag = np.zeros(n)
        self.gp = np.zeros(n)
        self.hA = net.face_convection.copy()
        self.h_conv = math.nan  # convection coefficient in force (with a schedule)
        self.na = 0
        self.deposited = self.lost_air = self.from_plate = 0.0
        self.steps = 0
        self._deposition = Deposition(net)

    #: what changes during a run (the rest is the problem's, rebuilt on resume)
    _RUN_STATE = ("T", "w", "n_open", "diag", "gp", "hA", "h_conv", "na")
    _RUN_STATE += ("deposited", "lost_air", "from_plate", "steps")

    def snapshot(self) -> dict:
        """The state of the run (copies), for :meth:`restore`."""
        return {
            name: np.copy(v) if isinstance(v := getattr(self, name), np.ndarray) else v
            for name in self._RUN_STATE
        }

    def restore(self, snapshot: dict) -> None:
        """Continue from a :meth:`snapshot` of a run of the same problem."""
        for name in self._RUN_STATE:
            value = snapshot[name]
            setattr(self, name, np.copy(value) if isinstance(value, np.ndarray) else value)

    def deposit(self, b: int) -> np.ndarray:
        """Deposit elements ``na..b-1`` at their temperature; return the elements whose
        conductances changed (the new ones and their earlier neighbours)."""
        a, new = self.na, slice(self.na, b)
        self.T[new] = self.problem.deposition_temperature[new]
        self.w[new] = self.inv_c[new]
        t_amb = self.problem.params.ambient_temperature
        self.deposited += self._heat(new, t_amb)
        self.na = b
        return self._deposition.deposit(a, b, self.gp, self.n_open, self.diag, self.hA)

    def set_convection(self, t: float) -> bool:
        """Re-weight the exposed faces if the convection coefficient changed at ``t``;
        returns whether it did."""
        convection = self.problem.convection
        if convection is None:
            return False
        h = convection_at(convection, t)
        if h == self.h_conv:
            return False
        self.hA = reweight_faces(self.network, h, self.hA, self.n_open, self.diag)
        self.h_conv = h
        return True

    def air(self, na: int) -> np.ndarray:
        """Convective conductance of the first ``na`` elements, W/K."""
        return self.hA[:na] * self.n_open[:na]

    def shown(self) -> np.ndarray:
        """Temperatures as a frame shows them: NaN for elements not yet deposited."""
        return np.where(np.arange(len(self.T)) < self.na, self.T, np.nan)

    def energy(self) -> EnergyBalance:
        t_amb = self.problem.params.ambient_temperature
        na = self.na
        stored = self._heat(slice(0, na), t_amb)
        return EnergyBalance(self.deposited, stored, self.lost_air, self.from_plate)

    def _heat(self, rows: slice, t_amb: float) -> float:
        """Heat the elements ``rows`` hold above ambient, J (enthalpy with a cp table)."""
        net = self.network
        if net.enthalpy is None:
            return float(net.capacity[rows] @ (self.T[rows] - t_amb))
        h = net.enthalpy.enthalpy(self.T[rows]) - net.enthalpy.enthalpy(t_amb)
        return float(net.mass[rows] @ h)
