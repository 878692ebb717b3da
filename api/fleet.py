"""The boilers the API knows from the fleet manifest (``manifest``, ``vessel`` settings):
a path naming another is a 404 naming it, and ``GET /boilers`` lists them all, alive or
not, with their models. Without a manifest the API knows the boilers by the twins'
liveliness tokens alone (api.bus.LiveBus)."""

from __future__ import annotations

from dataclasses import dataclass

from api.errors import ApiError
from api.settings import ApiSettings
from services.bus.keys import BoilerId
from services.manifest import resolve


@dataclass(frozen=True)
class Fleet:
    """Every boiler of the manifest (of one vessel, if the settings name one), by id."""

    source: str
    models: dict[BoilerId, str]

    def require(self, boiler: BoilerId) -> None:
        """ApiError 404 for a boiler the manifest does not name."""
        if boiler not in self.models:
            raise ApiError(
                404,
                "unknown_boiler",
                f"no boiler {boiler} in the fleet manifest {self.source}",
                field="path.boiler",
            )


def fleet_of(settings: ApiSettings) -> Fleet | None:
    """The manifest's fleet (ManifestError naming the file and field), or None."""
    if settings.manifest is None:
        return None
    vessels, _ = resolve(settings.manifest, settings.vessel, boilers=1, default_vessel="", model="")
    models: dict[BoilerId, str] = {
        BoilerId(v.name, b.name): b.model for v in vessels for b in v.boilers
    }
    return Fleet(str(settings.manifest), models)
