"""One table from backend name to (module, class), imported only when chosen, so a missing
optional driver package fails only for the backend that needs it, with its name."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from hal.errors import HalUnavailableError

if TYPE_CHECKING:
    from config.schema import Robot3Config
    from hal.base import Hal

BACKENDS: dict[str, tuple[str, str]] = {
    "null": ("hal.null", "NullHal"),
    "rig": ("sim_backend.rig_hal", "RigHal"),
    "sim": ("sim_backend.sim_hal", "SimHal"),
    "plant": ("hal.plant_process", "PlantProcessHal"),  # the sim plant in its own process
    "replay": ("hal.replay", "ReplayHal"),  # a recorded run's samples (`robot3 replay --into llc`)
    "gpiod": ("hal.gpiod_backend", "GpiodOutputs"),
    "pair": ("hal.paired", "PairedHal"),
    "comedi": ("hal.comedi_backend", "ComediIO"),
    "canopen": ("hal.canopen_backend", "CanopenIO"),
    "spidev": ("hal.spidev_backend", "SpidevInputs"),
}


def backend_class(name: str) -> type[Hal]:
    from hal.base import Hal

    try:
        module_name, class_name = BACKENDS[name]
    except KeyError:
        known = ", ".join(sorted(BACKENDS))
        raise HalUnavailableError(f"unknown HAL backend {name!r} (known: {known})") from None
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        missing = exc.name or str(exc)
        raise HalUnavailableError(
            f"HAL backend {name!r} needs the package {missing!r}, which is not installed"
        ) from exc
    cls = getattr(module, class_name)
    if not (isinstance(cls, type) and issubclass(cls, Hal)):
        raise HalUnavailableError(f"{module_name}.{class_name} is not a HAL backend")
    return cls


def create_hal(name: str, cfg: Robot3Config) -> Hal:
    """The backend `name`, built from `cfg` (not yet open)."""
    return backend_class(name).from_config(cfg)
