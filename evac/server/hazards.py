"""``/v1/hazards``: the operator closes and reopens exits and areas; routes avoid them from the next re-plan.

All hazard endpoints are on one router so that a single guard covers them: pass it as
``dependencies`` to :func:`hazard_router` (an operator-key check, for instance).
"""

from __future__ import annotations

from collections.abc import Sequence

from fastapi import APIRouter, Depends
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field


class HazardIn(BaseModel):
    """A closure: one exit by name, or one area as a polygon of world (x, y) metres."""

    exit: str | None = Field(None, max_length=64, description="name of the exit to close")
    polygon: list[list[float]] | None = Field(None, max_length=64,
                                              description="[[x, y], ...] world metres, 3 to 64 vertices")


def hazard_router(service, *, dependencies: Sequence[Depends] = ()) -> APIRouter:
    """The hazard endpoints of one :class:`server.service.EvacService`, behind ``dependencies``."""
    router = APIRouter(prefix="/v1/hazards", tags=["hazards"], dependencies=list(dependencies))

    @router.get("")
    async def list_hazards() -> JSONResponse:
        """The hazards in force."""
        return JSONResponse(service.hazards_json())

    @router.post("", status_code=201)
    async def add_hazard(body: HazardIn) -> JSONResponse:
        """Close an exit (``{"exit": "C"}``) or an area (``{"polygon": [[x, y], ...]}``); returns its id.
        Routes avoid it from the next re-plan, which starts at once."""
        return JSONResponse(service.add_hazard(exit=body.exit, polygon=body.polygon), 201)

    @router.delete("/{hazard_id}")
    async def remove_hazard(hazard_id: str) -> JSONResponse:
        """Lift a hazard."""
        return JSONResponse(service.remove_hazard(hazard_id))

    return router
