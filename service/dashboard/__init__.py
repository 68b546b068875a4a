"""The live mission dashboard: a static page at ``/dashboard`` that talks to the /v1 API from the browser."""

from service.dashboard.routes import router

__all__ = ["router"]
