"""The FastAPI application: the ``/v1`` API, metrics, health and the dashboard."""

from __future__ import annotations

import contextlib
import io
import json
import time
from pathlib import Path
from typing import Literal
from urllib.parse import quote

import segno
from fastapi import Depends, FastAPI, File, Form, Header, Query, Request, UploadFile
from fastapi.responses import FileResponse, JSONResponse, PlainTextResponse, Response
from fastapi.staticfiles import StaticFiles

from evac.server.errors import ImageTooLarge, RequestError
from evac.server.hazards import hazard_router
from evac.server.messages import parse_frame_upload, parse_pose_report
from evac.server.poses import finite_vector
from evac.server.registry import Client
from evac.server.render import density_png, floor_png
from evac.server.schemas import CONVENTION_HELP, ClientCreate, ClientCreated, ConventionName, PoseIn, Reply, RouteReply
from evac.server.service import EvacService
from evac.server.stream import stream_endpoint

STATIC = Path(__file__).with_name("static")
MULTIPART_OVERHEAD_BYTES = 64 * 1024
"""Room for the form fields around the image when judging an upload by its Content-Length."""


def json_response(content: dict, status: int = 200, headers: dict | None = None) -> Response:
    """Compact JSON without response-model validation (the models only document the API)."""
    return Response(json.dumps(content, separators=(",", ":")), status_code=status, headers=headers,
                    media_type="application/json")


class LatencyMiddleware:
    """Times every HTTP request up to its response start and refuses oversized uploads early (413)."""

    KINDS = {"/v1/frames": "frame", "/v1/poses": "pose", "/v1/route": "route", "/v1/state": "state",
             "/v1/density": "density", "/v1/clients": "register"}

    def __init__(self, app, *, service: EvacService) -> None:
        self.app, self.service = app, service

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        kind = self.KINDS.get(scope["path"], "other")
        start = time.perf_counter()
        status = 500

        async def timed_send(message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
                self.service.metrics.observe_request(kind, time.perf_counter() - start, status)
            await send(message)

        if kind == "frame" and self._declared_length(scope) > self.service.config.max_image_bytes + MULTIPART_OVERHEAD_BYTES:
            error = ImageTooLarge(f"upload of {self._declared_length(scope)} bytes is above the image limit of "
                                  f"{self.service.config.max_image_bytes} bytes")
            return await error_response(error)(scope, receive, timed_send)
        await self.app(scope, receive, timed_send)

    @staticmethod
    def _declared_length(scope) -> int:
        """The request's Content-Length (0 when absent or malformed)."""
        for name, value in scope["headers"]:
            if name == b"content-length":
                with contextlib.suppress(ValueError):
                    return int(value)
        return 0


def error_response(error: RequestError) -> Response:
    """The JSON error reply of a refused request."""
    return json_response({"detail": str(error)}, error.status, error.headers)


def client_link_qr(base_url: str, key: str | None) -> bytes:
    """SVG QR code of ``<base>/client``, the enrolment key in the fragment (kept out of request logs)."""
    link = base_url.rstrip("/") + "/client" + (f"#key={quote(key, safe='')}" if key else "")
    out = io.BytesIO()
    segno.make(link, error="m").save(out, kind="svg", scale=4, border=2, dark="#000", light="#fff")
    return out.getvalue()


def create_app(service: EvacService) -> FastAPI:
    """The application serving one :class:`EvacService`."""

    @contextlib.asynccontextmanager
    async def lifespan(_: FastAPI):
        await service.start()
        yield
        await service.stop()

    app = FastAPI(title="evac server", version="1",
                  description="Localizes AR devices on the floorplan and answers each with its "
                              "congestion-aware evacuation route.", lifespan=lifespan)
    app.add_middleware(LatencyMiddleware, service=service)
    app.add_exception_handler(RequestError, lambda request, error: error_response(error))
    app.mount("/static", StaticFiles(directory=STATIC), name="static")
    app.state.service = service

    async def current_client(authorization: str | None = Header(None)) -> Client:
        return service.registry.authenticate(authorization)

    @app.post("/v1/clients", response_model=ClientCreated, tags=["clients"])
    async def register(body: ClientCreate | None = None) -> Response:
        """Register a device; later calls carry ``Authorization: Bearer <token>``."""
        client = service.registry.register(body.name if body else None)
        return json_response({"id": client.id, "token": client.token})

    @app.post("/v1/frames", response_model=Reply, tags=["devices"])
    async def post_frame(image: UploadFile = File(..., description="JPEG or PNG"),
                         fx: float = Form(...), fy: float = Form(...), cx: float = Form(...),
                         cy: float = Form(...), timestamp: float = Form(...),
                         dist: str | None = Form(None, description="comma-separated OpenCV coefficients"),
                         device_pose: str | None = Form(None, description="the device's own pose of this "
                                                        "frame: tx,ty,tz,qx,qy,qz,qw (aligns its frame)"),
                         convention: ConventionName = Form("opencv", description=CONVENTION_HELP),
                         prior_pose: str | None = Form(None, description="the pose of the device's last "
                                                       "localized reply: tx,ty,tz,qx,qy,qz,qw (any worker "
                                                       "can then track this frame)"),
                         prior_ts: float | None = Form(None, description="that reply's frame_ts"),
                         prior_device_pose: str | None = Form(None, description="the device's own pose at "
                                                              "prior_ts: tx,ty,tz,qx,qy,qz,qw"),
                         client: Client = Depends(current_client)) -> Response:
        """Localize a camera frame; the reply's pose refers to the frame's timestamp."""
        data = await image.read(service.config.max_image_bytes + 1)
        fields = {"fx": fx, "fy": fy, "cx": cx, "cy": cy, "timestamp": timestamp, "dist": dist,
                  "device_pose": device_pose, "convention": convention, "prior_pose": prior_pose,
                  "prior_ts": prior_ts, "prior_device_pose": prior_device_pose}
        return json_response(await service.handle_frame(client, parse_frame_upload(fields, data)))

    @app.post("/v1/poses", response_model=Reply, tags=["devices"])
    async def post_pose(body: PoseIn, client: Client = Depends(current_client)) -> Response:
        """A pose tracked on the device, in the floorplan frame or the device's aligned frame."""
        return json_response(service.handle_pose(client, parse_pose_report(body.model_dump())))

    app.add_api_websocket_route("/v1/stream", stream_endpoint(service))
    app.include_router(hazard_router(service))  # operator actions: an operator guard goes in its dependencies

    @app.get("/v1/route", response_model=RouteReply, tags=["routes"])
    async def get_route(x: float = Query(..., description="world x, metres"),
                  y: float = Query(..., description="world y, metres")) -> Response:
        """The best route from any position, from the latest field."""
        finite_vector([x, y], length=2, what="position")
        return json_response(service.route_for(x, y))

    @app.get("/v1/density", tags=["routes"])
    async def get_density(format: Literal["json", "png"] = "json") -> Response:
        """The live density grid (row 0 = top of the floorplan), as JSON or a PNG heatmap."""
        grid, plan = service.navigator.grid, service.navigator.density.plan
        if format == "png":
            return Response(density_png(plan, grid), media_type="image/png")
        return json_response({"density_version": service.navigator.density_version, "rows": plan.shape[0],
                              "cols": plan.shape[1], "resolution": plan.resolution,
                              "origin": list(plan.origin), "max": float(grid.max()),
                              "grid": grid.round(3).tolist()})

    @app.get("/v1/floorplan", tags=["routes"])
    async def get_floorplan() -> Response:
        """Floorplan geometry for drawing: size, origin, resolution, exits and doors as polygons."""
        plan = service.plan
        regions = lambda items: [{"name": r.name, "polygon": r.polygon.round(3).tolist()} for r in items]
        return json_response({"name": plan.name, "rows": plan.shape[0], "cols": plan.shape[1],
                              "resolution": plan.resolution, "origin": list(plan.origin),
                              "size_m": list(plan.size_m), "exits": regions(plan.exits),
                              "doors": regions(plan.doors), "image": "/v1/floorplan.png"})

    @app.get("/v1/floorplan.png", tags=["routes"])
    async def get_floorplan_png() -> Response:
        """The floor as a picture (row 0 = top)."""
        return Response(floor_png(service.plan), media_type="image/png")

    @app.get("/v1/state", tags=["monitoring"])
    async def get_state() -> Response:
        """Clients with position, heading, route and localization freshness; exits with assigned counts."""
        return json_response(service.state())

    @app.get("/healthz", tags=["monitoring"])
    async def healthz() -> Response:
        """Liveness: the tick loop runs and the workers are up."""
        return json_response({"ok": True, "workers": len(service.pool.shards) if service.pool else 0,
                              "clients": len(service.registry.clients),
                              "field_age_s": round(time.monotonic() - service.navigator.computed_at, 3)})

    @app.get("/metrics", tags=["monitoring"])
    async def metrics() -> PlainTextResponse:
        """Prometheus text: frames/s, latency histograms, queue depth, localized fraction."""
        return PlainTextResponse(service.metrics_text(), media_type="text/plain; version=0.0.4")

    @app.get("/", include_in_schema=False)
    async def dashboard() -> FileResponse:
        return FileResponse(STATIC / "index.html")

    @app.get("/client", include_in_schema=False)
    async def device_client() -> FileResponse:
        """The phone-browser client (camera -> /v1/stream -> the way out)."""
        return FileResponse(STATIC / "client.html")

    @app.get("/client/qr.svg", include_in_schema=False)
    async def device_client_qr(request: Request, key: str | None = Query(None, max_length=200)) -> Response:
        """A QR code of the client's link (with the enrolment key in its fragment), for the dashboard."""
        return Response(client_link_qr(str(request.base_url), key), media_type="image/svg+xml")

    return app
