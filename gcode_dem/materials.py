"""Built-in materials and user materials from TOML: the properties a material sets.

A material is a set of :class:`~gcode_dem.parameters.Parameters` values (properties of the
plastic and its usual nozzle and bed temperatures); ``Parameters.for_material(name)`` and
``material = "petg"`` (TOML, ``--set``, ``--material``) apply them, and parameters given
explicitly afterwards override them. PLA's row is the paper's Table 1. Every value's source,
and which values are estimates, are in docs/materials.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .errors import ParameterError

#: The parameters a material sets.
MATERIAL_FIELDS = (
    "density",
    "specific_heat",
    "specific_heat_table",
    "conductivity",
    "conductivity_table",
    "glass_transition_temperature",
    "bond_temperature",
    "emissivity",
    "deposition_temperature",
    "plate_temperature",
    "healing_model",
    "reptation_time",
    "reptation_reference_temperature",
    "wlf_c1",
    "wlf_c2",
    "healing_activation_energy",
    "nozzle_temperature_min",
    "nozzle_temperature_max",
    "max_cover_temperature",
)

_WLF = {"healing_model": "wlf", "wlf_c1": 17.44, "wlf_c2": 51.6, "bond_temperature": None}
#: the built-in materials' properties are constants (a table of the user's replaces one)
_CONSTANT = {"specific_heat_table": None, "conductivity_table": None}

#: name -> values (SI); docs/materials.md gives each value's source.
MATERIALS: dict[str, dict[str, Any]] = {
    "pla": {
        "density": 1240.0,
        "specific_heat": 1800.0,
        "conductivity": 0.13,
        "glass_transition_temperature": 333.15,
        "emissivity": 0.92,
        "deposition_temperature": 493.0,
        "plate_temperature": 333.0,
        "reptation_time": 0.01,
        "reptation_reference_temperature": 473.15,
        "healing_activation_energy": 1.0e5,
        **_WLF,
        **_CONSTANT,
        "nozzle_temperature_min": 463.15,
        "nozzle_temperature_max": 503.15,
        "max_cover_temperature": 363.15,
    },
    "petg": {
        "density": 1270.0,
        "specific_heat": 1200.0,
        "conductivity": 0.21,
        "glass_transition_temperature": 354.15,
        "emissivity": 0.90,
        "deposition_temperature": 513.15,
        "plate_temperature": 358.15,
        "reptation_time": 0.01,
        "reptation_reference_temperature": 513.15,
        "healing_activation_energy": 1.0e5,
        **_WLF,
        **_CONSTANT,
        "nozzle_temperature_min": 493.15,
        "nozzle_temperature_max": 523.15,
        "max_cover_temperature": 384.15,
    },
    "abs": {
        "density": 1040.0,
        "specific_heat": 1400.0,
        "conductivity": 0.17,
        "glass_transition_temperature": 378.15,
        "emissivity": 0.90,
        "deposition_temperature": 523.15,
        "plate_temperature": 373.15,
        "reptation_time": 0.05,
        "reptation_reference_temperature": 523.15,
        "healing_activation_energy": 1.0e5,
        **_WLF,
        **_CONSTANT,
        "nozzle_temperature_min": 503.15,
        "nozzle_temperature_max": 533.15,
        "max_cover_temperature": 408.15,
    },
    "asa": {
        "density": 1070.0,
        "specific_heat": 1300.0,
        "conductivity": 0.17,
        "glass_transition_temperature": 373.15,
        "emissivity": 0.90,
        "deposition_temperature": 523.15,
        "plate_temperature": 373.15,
        "reptation_time": 0.05,
        "reptation_reference_temperature": 523.15,
        "healing_activation_energy": 1.0e5,
        **_WLF,
        **_CONSTANT,
        "nozzle_temperature_min": 508.15,
        "nozzle_temperature_max": 538.15,
        "max_cover_temperature": 403.15,
    },
    "pc": {
        "density": 1200.0,
        "specific_heat": 1200.0,
        "conductivity": 0.20,
        "glass_transition_temperature": 420.15,
        "emissivity": 0.90,
        "deposition_temperature": 543.15,
        "plate_temperature": 383.15,
        "reptation_time": 0.05,
        "reptation_reference_temperature": 543.15,
        "healing_activation_energy": 1.0e5,
        **_WLF,
        **_CONSTANT,
        "nozzle_temperature_min": 533.15,
        "nozzle_temperature_max": 573.15,
        "max_cover_temperature": 450.15,
    },
    "pa12": {
        "density": 1010.0,
        "specific_heat": 1700.0,
        "conductivity": 0.23,
        "glass_transition_temperature": 320.15,
        # semi-crystalline: chains stop diffusing once it crystallises, far above Tg
        "bond_temperature": 423.15,
        "emissivity": 0.90,
        "deposition_temperature": 523.15,
        "plate_temperature": 353.15,
        "healing_model": "arrhenius",
        "reptation_time": 0.05,
        "reptation_reference_temperature": 523.15,
        "healing_activation_energy": 6.0e4,
        "wlf_c1": 17.44,
        "wlf_c2": 51.6,
        **_CONSTANT,
        "nozzle_temperature_min": 513.15,
        "nozzle_temperature_max": 543.15,
        "max_cover_temperature": 413.15,
    },
}


def material_values(name: str) -> tuple[str, dict[str, Any]]:
    """(label, values) of a built-in material, or of a TOML file (``*.toml``: a
    ``[material]`` table, or top-level keys, of material parameters and ``name``)."""
    key = str(name).strip()
    if key.lower() in MATERIALS:
        return key.lower(), dict(MATERIALS[key.lower()])
    if key.lower().endswith(".toml"):
        return _from_toml(Path(key))
    known = ", ".join(MATERIALS)
    raise ParameterError(
        "material", f"unknown material {name!r}; built in: {known}, or a .toml file of yours"
    )


def _from_toml(path: Path) -> tuple[str, dict[str, Any]]:
    from .config import read_toml

    table = read_toml(path, "material", "material")
    table = dict(table)
    label = str(table.pop("name", path.stem))
    for key in table:
        if key not in MATERIAL_FIELDS:
            raise ParameterError(
                "material",
                f"{path}: {key!r} is not a material property (those are: "
                f"{', '.join(MATERIAL_FIELDS)})",
            )
    return label, {**_window_of(table), **table}


def _window_of(values: dict[str, Any]) -> dict[str, Any]:
    """The process window a material file leaves out, from what it gives: the nozzle 20 K
    either side of its deposition temperature, the cover limit its glass transition + 30 K
    (PLA's rules; docs/optimize.md), so that no other material's window stays in force."""
    out: dict[str, Any] = {}
    if "deposition_temperature" in values:
        out["nozzle_temperature_min"] = float(values["deposition_temperature"]) - 20.0
        out["nozzle_temperature_max"] = float(values["deposition_temperature"]) + 20.0
    if "glass_transition_temperature" in values:
        out["max_cover_temperature"] = float(values["glass_transition_temperature"]) + 30.0
    return out
