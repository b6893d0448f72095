"""Model and run parameters: one frozen dataclass, the paper's Table 1 as defaults.

Vary a run with :func:`dataclasses.replace`, :meth:`Parameters.with_overrides` (``--set``)
or :meth:`Parameters.from_toml` (``--config``). Every value is SI; :data:`UNITS` names the unit
of each field and travels with the results as NetCDF attributes.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from .config import coerce, read_toml
from .errors import ParameterError


@dataclass(frozen=True)
class Check:
    """What values a parameter takes: its ``kind`` (see :data:`gcode_dem.config.KINDS`),
    for numbers a range (``low``/``high``, open or closed ends), for choices the names;
    ``optional``: None is allowed."""

    kind: str = "number"
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple[str, ...] = ()
    optional: bool = False

    def __call__(self, name: str, value: Any, unit: str) -> None:
        """Raise :class:`ParameterError` unless ``value`` passes."""
        if value is None:
            if not self.optional:
                raise ParameterError(name, "must not be empty")
            return
        if self.kind == "choice":
            if value not in self.choices:
                raise ParameterError(
                    name, f"must be one of {', '.join(self.choices)}, got {value!r}"
                )
            return
        if self.kind == "name":
            if not isinstance(value, str) or not value.strip() or "\n" in value:
                raise ParameterError(name, f"must be a name on one line, got {value!r}")
            return
        if self.kind == "flag":
            if not isinstance(value, bool):
                raise ParameterError(name, f"must be true or false, got {value!r}")
            return
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ParameterError(name, f"must be a number, got {value!r}")
        if self.kind == "integer" and not float(value).is_integer():
            raise ParameterError(name, f"must be a whole number, got {value!r}")
        if not math.isfinite(value):
            raise ParameterError(name, f"must be finite, got {value!r}")
        if not self._in_range(value):
            suffix = "" if unit == "1" else f" {unit}"
            raise ParameterError(name, f"must {self._range_text()}, got {value!r}{suffix}")

    def _in_range(self, value: float) -> bool:
        low_ok = self.low is None or (value > self.low if self.low_open else value >= self.low)
        high = self.high
        high_ok = high is None or (value < high if self.high_open else value <= high)
        return low_ok and high_ok

    def _range_text(self) -> str:
        if self.high is None:
            return "be positive" if self.low_open else "not be negative"
        left, right = "(["[not self.low_open], ")]"[not self.high_open]
        return f"lie in {left}{self.low:g}, {self.high:g}{right}"


POSITIVE = Check(low=0.0, low_open=True)
NON_NEGATIVE = Check(low=0.0)


def up_to(high: float, low_open: bool = True, optional: bool = False) -> Check:
    """Positive (or from 0 with ``low_open=False``) and at most ``high``: what no material
    or printer goes beyond, so that a typo cannot run for days or overflow."""
    return Check(low=0.0, high=high, low_open=low_open, optional=optional)


#: Bounds of the temperatures (K), conductivities (W/(m K)), heat transfer coefficients
#: (W/(m^2 K)), material constants and times (s) any FDM print has.
HOT, CONDUCTIVE, TRANSFER, TIMES = 1500.0, 1000.0, 1e5, 1e7
OPTIONAL_POSITIVE = Check(low=0.0, low_open=True, optional=True)
FLAG = Check("flag")


def param(default: Any, unit: str, check: Check = POSITIVE) -> Any:
    """A parameter field: its default, unit (UDUNITS spelling, ``"1"`` for none) and check."""
    return field(default=default, metadata={"unit": unit, "check": check})


#: Frame spacings while printing and after it when left automatic (``None``), s.
FRAME_SPACING_PRINTING = 0.1
FRAME_SPACING_COOLING = 1.0


@dataclass(frozen=True)
class Parameters:
    """Everything a simulation needs besides the toolpath.

    Defaults marked *Table 1* are the paper's process parameters and PLA properties
    (Table 1 of "Discrete Element Modeling of Fused Deposition Modeling Process");
    the others are documented in ``docs/model.md``.
    """

    material: str = param("pla", "1", Check("name"))
    """The material whose properties are in force (:mod:`gcode_dem.materials`): set with
    ``for_material``, ``material = "petg"`` in TOML or ``--material``; recorded in results.
    Setting it applies the material's values; values given after it override them."""

    # --- Table 1 ---
    extruder_speed: float = param(0.05, "m s-1", up_to(10.0))
    """Nozzle speed while extruding, m/s (Table 1)."""
    layer_height: float = param(0.0004, "m", up_to(0.01))
    """Layer height of generated parts; element spacing and sphere diameter, m (Table 1)."""
    deposition_temperature: float = param(493.0, "K", up_to(HOT))
    """Temperature of an element when it is laid down (extruder temperature), K (Table 1)."""
    ambient_temperature: float = param(298.0, "K", up_to(HOT))
    """Air temperature, K (Table 1)."""
    specific_heat: float = param(1800.0, "J kg-1 K-1", up_to(1e5))
    specific_heat_table: str | None = param(None, "K:J kg-1 K-1", Check("name", optional=True))
    """Specific heat against temperature, interpolated linearly, instead of the constant
    ``specific_heat``: ``"300:1300, 333:1600, 400:1900"`` or a CSV file of two columns (K,
    J/(kg K)); the balance then counts enthalpy. Stepped explicitly to the end (Heun's, or
    Euler's with the Euler methods)."""
    """Specific heat capacity of PLA, J/(kg K) (Table 1)."""
    density: float = param(1240.0, "kg m-3", up_to(1e5))
    """Density of PLA, kg/m^3 (Table 1)."""
    plate_temperature: float = param(333.0, "K", up_to(HOT))
    """Build plate temperature while printing, K (Table 1)."""
    plate_cooling_rate: float = param(0.08334, "K s-1", up_to(1e3, low_open=False))
    """Rate at which the plate cools towards ambient once the print is done, K/s (Table 1)."""
    conductivity: float = param(0.13, "W m-1 K-1", up_to(CONDUCTIVE))
    conductivity_table: str | None = param(None, "K:W m-1 K-1", Check("name", optional=True))
    """Conductivity against temperature, interpolated linearly, instead of the constant
    ``conductivity``: ``"300:0.13, 450:0.18"`` or a CSV file of two columns (K, W/(m K));
    each element's half of a contact conducts at its own temperature. Stepped explicitly to
    the end, as with ``specific_heat_table``."""
    """Thermal conductivity of PLA, W/(m K) (Table 1)."""
    plate_conductivity: float = param(0.8, "W m-1 K-1", up_to(CONDUCTIVE))
    """Thermal conductivity of the glass build plate, W/(m K) (Table 1)."""

    # --- model choices the paper leaves open (docs/model.md) ---
    convection_coefficient: float = param(13.0, "W m-2 K-1", up_to(TRANSFER, low_open=False))
    """Free-convection coefficient on exposed faces, W/(m^2 K). Not given by the paper;
    13 lies in the usual 5-25 range for free convection in still air and, with eq. 7's
    L = R/3, keeps all three of the paper's datasets within its stated spans
    (docs/model.md)."""
    radiation: bool = param(False, "1", FLAG)
    """Add grey-body radiation from exposed faces (off in the paper)."""
    emissivity: float = param(0.92, "1", Check(low=0.0, high=1.0))
    """Emissivity of PLA when ``radiation`` is on."""
    characteristic_length_ratio: float = param(1.0 / 3.0, "1", up_to(100.0))
    """Conduction length over sphere radius, L/R (eq. 7 prints L = R/3; V/A_contact is 2R)."""
    contact_area_fraction: float = param(1.0 / 6.0, "1", Check(low=0.0, high=1.0, low_open=True))
    """Contact area of one face over the sphere's surface (eq. 4)."""
    contact_tolerance: float = param(0.25, "1", Check(low=0.0, high=0.41, high_open=True))
    """Relative slack on centre distances when deciding that two elements touch (below
    0.41: beyond sqrt(2) - 1, diagonal neighbours of a cubic packing would touch)."""

    # --- G-code (docs/gcode.md) ---
    filament_diameter: float | None = param(None, "m", up_to(0.01, optional=True))
    """Filament diameter that converts G-code E (filament length) to volume, m. ``None``:
    from the file's settings comments, else ``default_filament_diameter``."""
    default_filament_diameter: float = param(1.75e-3, "m", up_to(0.01))
    """Filament diameter when neither the parameter nor the file gives one, m."""
    element_capacity: str = param("extruded", "1", Check("choice", choices=("extruded", "sphere")))
    """Heat capacity of a G-code element: ``"extruded"`` (the plastic its share of the road
    laid, rho c_p V_extruded) or ``"sphere"`` (the paper's sphere, eq. 2). Rectangles are the
    same either way."""
    fan_convection_coefficient: float = param(50.0, "W m-2 K-1", up_to(TRANSFER, low_open=False))
    """Added to ``convection_coefficient`` with the part fan at full speed (M106 S255),
    proportionally below, W/(m^2 K)."""
    speed_factor: float = param(1.0, "1", up_to(100.0))
    """Scales every feed rate of the toolpath (a G-code file's or a generated part's) and
    so every motion's duration and deposition time, as a printer's speed override does;
    dwells (G4) keep their length. 1 = as sliced."""
    deposition_temperature_from_file: bool = param(True, "1", FLAG)
    """Use M104/M109 nozzle temperatures from the file; false: ``deposition_temperature``."""
    plate_temperature_from_file: bool = param(True, "1", FLAG)
    """Use the M140/M190 bed temperature from the file; false: ``plate_temperature``."""
    positioning_sets_extruder: bool = param(True, "1", FLAG)
    """G90/G91 also set the extruder to absolute/relative (Marlin); M82/M83 override."""
    arc_tolerance: float = param(1e-5, "m", up_to(0.01))
    """Largest distance of a chord from its G2/G3 arc, m."""
    timing: str = param("feedrate", "1", Check("choice", choices=("feedrate", "acceleration")))
    """Move times: ``"feedrate"`` (length / F) or ``"acceleration"`` (trapezoidal)."""
    acceleration: float = param(1.25, "m s-2", up_to(1e3))
    """Acceleration for ``timing = "acceleration"`` unless the file sets M204, m/s^2."""
    junction_speed: float = param(0.008, "m s-1", up_to(10.0))
    """Speed kept through a sharp corner (jerk) unless the file sets M205, m/s."""

    glass_transition_temperature: float = param(333.15, "K", up_to(HOT))
    """Glass transition temperature of PLA, K (60 C; 55-65 C in Farah, Anderson & Langer,
    Adv. Drug Deliv. Rev. 107, 2016). Elements above it can still weld."""

    # --- the material's process window (what ``gcode-dem optimize`` keeps to) ---
    nozzle_temperature_min: float = param(463.15, "K", up_to(HOT))
    """Lowest nozzle temperature the material prints at, K (PLA: 190 C)."""
    nozzle_temperature_max: float = param(503.15, "K", up_to(HOT))
    """Highest nozzle temperature the material prints at, K (PLA: 230 C)."""
    max_cover_temperature: float = param(363.15, "K", up_to(HOT))
    """Highest temperature a layer may have when the next one covers it before it sags, K
    (PLA: 90 C, the glass transition + 30 K; an estimate, docs/optimize.md)."""

    # --- bonds (docs/model.md, "Bonds") ---
    track_bonds: bool = param(True, "1", FLAG)
    """Follow every contact's interface temperature (bond time, healing; costs stepping
    time, docs/performance.md). Off: the ``contact_*`` results are NaN."""
    bond_temperature: float | None = param(None, "K", up_to(HOT, optional=True))
    """Interface temperature above which a contact can weld, K. ``None``: the glass
    transition temperature."""
    healing_model: str = param("wlf", "1", Check("choice", choices=("wlf", "arrhenius")))
    """Temperature dependence of the reptation time: ``"wlf"`` (Williams-Landel-Ferry,
    referenced to the glass transition) or ``"arrhenius"``."""
    reptation_time: float = param(0.01, "s", up_to(TIMES))
    """Reptation time of PLA at ``reptation_reference_temperature``, s (order of magnitude:
    zero-shear viscosity over plateau modulus, about 3e3 Pa s / 0.5 MPa at 200 C)."""
    reptation_reference_temperature: float = param(473.15, "K", up_to(HOT))
    """Temperature at which ``reptation_time`` holds, K (200 C)."""
    wlf_c1: float = param(17.44, "1", up_to(1e3))
    """WLF constant C1 at the glass transition ("universal" value, Williams, Landel & Ferry
    1955)."""
    wlf_c2: float = param(51.6, "K", up_to(1e3))
    """WLF constant C2 at the glass transition, K ("universal" value)."""
    healing_activation_energy: float = param(1.0e5, "J mol-1", up_to(1e7))
    """Activation energy of the reptation time with ``healing_model = "arrhenius"``, J/mol
    (PLA melt flow: 80-180 kJ/mol reported)."""

    # --- numerics and output ---
    method: str = param(
        "auto",
        "1",
        Check(
            "choice",
            choices=("auto", "euler", "euler+trbdf2", "heun+trbdf2", "rk3+trbdf2", "multirate"),
        ),
    )
    """Time integration (docs/performance.md): ``"auto"``, ``"rk3+trbdf2"`` below
    ``multirate_min_elements`` elements and ``"multirate"`` from there; ``"heun+trbdf2"``,
    Heun's second-order explicit steps while printing and 3 s more, then TR-BDF2 with
    growing steps; ``"rk3+trbdf2"``, the same with third-order Runge-Kutta steps 2.5 times
    as long (``"heun+trbdf2"`` with a property table or radiation; ``"auto"`` takes the one
    of the two with fewer flux evaluations); ``"multirate"``, Heun's steps for the newest
    elements only and TR-BDF2 steps for the rest; ``"euler+trbdf2"``, as
    ``"heun+trbdf2"`` with forward Euler at a finer step; ``"euler"``, forward Euler
    throughout (the paper's, the reference)."""
    multirate_min_elements: int = param(
        20_000, "1", Check("integer", low=0.0, high=1e12, low_open=True)
    )
    """With ``method = "auto"``: parts of this many elements or more use ``"multirate"``
    (below it the explicit method is as fast, docs/performance.md)."""
    compiled_min_elements: int = param(5_000, "1", Check("integer", low=0.0, high=1e12))
    """Parts of this many elements or more take the explicit steps (``"rk3+trbdf2"``,
    ``"heun+trbdf2"``, and ``"multirate"``'s fast set), the records' steps and the
    implicit steps' vector passes in compiled code (numba, imported only then: its import
    and cached code cost a process 0.5-2 s, which parts of 2,500 to 4,000 elements win
    back only just, 5,000 and more clearly with
    ``"heun+trbdf2"``; with ``"rk3+trbdf2"`` a wash at 5,000-10,000); the same arithmetic as
    numpy's, results equal to rounding. 0: always; a number above the part's size: never
    (docs/performance.md)."""
    multirate_step: float | None = param(None, "s", up_to(TIMES, optional=True))
    """With ``method = "multirate"``: the implicit step of the slow elements while printing,
    s. ``None``: 6 times the part's explicit stability limit, at most 0.25 s (0.245 s for
    the paper's 0.4 mm elements, 61 ms at 0.2 mm layers, 15 ms at 0.1 mm). The limit
    scales with the element size squared, and so must this step: the fast and slow sets
    exchange heat across contacts that relax in about a stability limit, and at 24 limits
    (0.25 s at 0.2 mm layers) the coupling was 15 K off, at 12 limits (0.1 mm) it diverged
    (docs/performance.md)."""
    multirate_passes: int = param(1, "1", Check("integer", low=1.0, high=2.0))
    """With ``method = "multirate"``: coupling passes of the fast and slow sets per macro
    step (1: the fast set sees the slow one along the last step's trajectory continued,
    and the slow set's solve takes the fast set's linear response to where the slow one
    departs from it; 2: the fast set held in the solve, then stepped again along the slow
    set's first solution and the slow set solved again)."""
    hot_window: float | None = param(None, "s", up_to(TIMES, optional=True))
    """With ``method = "multirate"``: elements deposited this recently take fine explicit
    steps, s. ``None``: 100 stability limits, at most 4 s (4 s for 0.4 mm elements, 1 s at
    0.2 mm layers: a fresh element relaxes towards its neighbours in a few limits)."""
    hot_rings: int = param(3, "1", Check("integer", low=0.0, high=100.0, low_open=True))
    """With ``method = "multirate"``: rings of contact neighbours added to the fast set (>= 1),
    around the elements deposited in the last ``ring_window`` seconds."""
    ring_window: float | None = param(None, "s", up_to(TIMES, optional=True))
    """With ``method = "multirate"``: the fast elements this young get ``hot_rings`` rings
    of neighbours, s (at most ``hot_window``). ``None``: 37.5 stability limits, at most
    1.5 s (1.5 s for 0.4 mm elements): the neighbours of an element a few seconds old
    change slowly enough for the slow set's steps (docs/performance.md)."""
    cooldown_max_step: float = param(16.0, "s", up_to(TIMES))
    """Longest implicit step after the print, s (frames in between are interpolated)."""
    time_step: float | None = param(None, "s", up_to(TIMES, optional=True))
    """Largest explicit step, s. ``None``: for ``euler`` the deposition interval (spacing /
    speed), at most a fifth of the stability limit; a fourth (``rk3+trbdf2``), a fifth
    (``multirate``'s fast set), a tenth (``heun+trbdf2``) or a fortieth (``euler+trbdf2``)
    of it."""
    output_interval_printing: float | None = param(None, "s", up_to(TIMES, optional=True))
    """Spacing of saved frames while printing, s. ``None``: 0.1 s, widened for big parts
    (see ``output_max_values``)."""
    output_interval_cooling: float | None = param(None, "s", up_to(TIMES, optional=True))
    """Spacing of saved frames after the last deposition, s. ``None``: 1 s, widened for
    big parts (see ``output_max_values``)."""
    output_max_values: float = param(2e8, "1", up_to(1e12))
    """Frame spacings left at ``None`` are multiplied by the smallest of 1, 2, 5, 10, 20, ...
    that keeps frames x elements under this (about 0.8 GB of float32 before compression)."""
    cooldown: float | None = param(None, "s", up_to(TIMES, low_open=False, optional=True))
    """Time simulated after the last deposition, s. ``None``: until the plate is at ambient."""
    minimum_cooldown: float = param(60.0, "s", up_to(TIMES))
    """Cooldown used by default when the plate needs no cooling (plate at ambient), s."""
    output_float32: bool = param(True, "1", FLAG)
    """Store the temperature frames as float32 in NetCDF files (0.03 mK resolution, far
    inside the model's 0.5 K bound): a third of float64's compressed size, and zlib keeps
    up with the stepping (float64's random low bytes compress at about 60 MB/s, slower
    than a mid-size part makes frames). ``False``: float64, the frames to the bit."""
    output_complevel: int = param(4, "1", Check("integer", low=0.0, high=9.0))
    """zlib compression level of NetCDF output, 0 (none) to 9."""
    checkpoint_interval: float = param(60.0, "s", up_to(TIMES, low_open=False))
    """Wall time between checkpoints of a run written to a file, s (kept beside it in
    ``OUTPUT.partial`` until it ends; docs/reliability.md). 0: none."""

    def __post_init__(self) -> None:
        self.validate()

    # ------------------------------------------------------------------ checks
    def validate(self) -> None:
        """Raise :class:`ParameterError` naming the first parameter out of range."""
        for f in fields(self):
            f.metadata["check"](f.name, getattr(self, f.name), f.metadata["unit"])
        if self.deposition_temperature <= self.ambient_temperature:
            raise ParameterError(
                "deposition_temperature",
                f"{self.deposition_temperature!r} K is not above the ambient temperature "
                f"{self.ambient_temperature!r} K",
            )
        if self.nozzle_temperature_min > self.nozzle_temperature_max:
            raise ParameterError(
                "nozzle_temperature_min",
                f"{self.nozzle_temperature_min!r} K is above nozzle_temperature_max "
                f"{self.nozzle_temperature_max!r} K",
            )
        if (
            self.plate_cooling_rate == 0
            and self.plate_temperature != self.ambient_temperature
            and self.cooldown is None
        ):
            raise ParameterError(
                "cooldown",
                "plate_cooling_rate is 0, so the plate never reaches ambient: give a cooldown",
            )

    # ------------------------------------------------------------- derived
    def plate_cooling_duration(self) -> float:
        """Seconds the plate needs after the print to reach ambient."""
        gap = abs(self.plate_temperature - self.ambient_temperature)
        if gap == 0:
            return 0.0
        return gap / self.plate_cooling_rate if self.plate_cooling_rate > 0 else math.inf

    def bond_threshold(self) -> float:
        """The bonding threshold in effect, K."""
        if self.bond_temperature is None:
            return self.glass_transition_temperature
        return float(self.bond_temperature)

    def cooldown_duration(self) -> float:
        """Seconds simulated after the last deposition."""
        if self.cooldown is not None:
            return float(self.cooldown)
        duration = self.plate_cooling_duration()
        return duration if duration > 0 else self.minimum_cooldown

    def as_attrs(self) -> dict[str, Any]:
        """NetCDF-safe attributes: each value and ``<name>_units``; ``None`` as ``"auto"``."""
        attrs: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if value is None:
                value = "auto"
            elif isinstance(value, bool):
                value = int(value)
            attrs[f.name] = value
            attrs[f"{f.name}_units"] = f.metadata["unit"]
        return attrs

    # ------------------------------------------------------------- loading
    def with_overrides(self, overrides: dict[str, Any]) -> Parameters:
        """A copy with ``overrides`` applied; values may be strings (``--set name=value``)."""
        known = {f.name: f for f in fields(self)}
        changes: dict[str, Any] = {}
        if "material" in overrides:  # first: the values given with it override its own
            overrides = dict(overrides)
            base = self.with_material(overrides.pop("material"))
            return base.with_overrides(overrides) if overrides else base
        for name, value in overrides.items():
            if name not in known:
                raise ParameterError(name, f"unknown parameter (known: {', '.join(sorted(known))})")
            changes[name] = coerce(name, value, known[name].metadata["check"].kind)
        return dataclasses.replace(self, **changes)

    @classmethod
    def for_material(cls, name: str) -> Parameters:
        """Table 1 with the properties of material ``name`` (``"petg"``, ...; or a TOML
        file of a material, see :mod:`gcode_dem.materials`)."""
        return cls().with_material(name)

    def with_material(self, name: str) -> Parameters:
        """A copy with material ``name``'s properties (others unchanged)."""
        from .materials import material_values

        label, values = material_values(name)
        return dataclasses.replace(self.with_overrides(values), material=label)

    @classmethod
    def from_toml(cls, path: str | Path, base: Parameters | None = None) -> Parameters:
        """Read parameters from a TOML file: top-level keys or a ``[parameters]`` table."""
        return (base or cls()).with_overrides(read_toml(path))


#: Unit of every parameter (UDUNITS spelling, as written into the NetCDF attributes).
UNITS: dict[str, str] = {f.name: f.metadata["unit"] for f in fields(Parameters)}
