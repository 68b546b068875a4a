"""Health, Prometheus metrics and the planner catalogue."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Response

from service import engines
from service.api.deps import AppContext, ctx
from service.models import Health, PlannerList

router = APIRouter(tags=["system"])


@router.get("/healthz", response_model=Health)
def healthz(c: AppContext = Depends(ctx)) -> dict:
    from importlib.metadata import PackageNotFoundError, version

    try:
        v = version("uavscan")
    except PackageNotFoundError:
        v = "dev"
    return {"status": "ok", "version": v, "missions_running": c.manager.running_count(),
            "perception": c.manager.perception.method}


@router.get("/metrics", response_class=Response, responses={200: {"content": {"text/plain": {}}}},
            summary="Prometheus metrics")
def metrics(c: AppContext = Depends(ctx)) -> Response:
    c.metrics.running.set(c.manager.running_count())
    pe = c.manager.perception  # what runs, not what was asked for: classical or T ≤ 1 samples nothing
    c.metrics.mc_samples.set(pe.mc_samples if pe.method == "network" and pe.mc_samples > 1 else 0)
    return Response(c.metrics.render(), media_type="text/plain; version=0.0.4")


@router.get("/v1/planners", response_model=PlannerList, tags=["missions"])
def planners() -> dict:
    return {"planners": engines.available_planners(), "default": engines.default_planner()}
