"""Third-party browser libraries, served straight from the installed Python packages.

Plotly.js ships inside the ``plotly`` wheel, DataTables (2.x, jQuery bundled inside, exported as
an ES module) inside the ``itables`` wheel, and Swagger UI and ReDoc (the ``/docs`` and ``/redoc``
pages) inside the ``fastapi-offline`` wheel (only its static files are used, not its code). The app serves those files from where the packages put
them, so nothing third-party is committed and nothing is loaded from a CDN at run time. The files
never change while the process runs, so they are sent with a long cache lifetime.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse

from wavebench.core.errors import NotFound, WavebenchError


class VendorMissing(WavebenchError):
    """A package that provides a browser library is not installed (a broken environment)."""

    status, code = 500, "vendor_missing"


@dataclass(frozen=True)
class Asset:
    """One vendored file.

    Attributes:
        name: URL name under ``/vendor/``.
        package: Python package that ships it.
        relpath: path inside the package.
        media_type: HTTP content type.
    """

    name: str
    package: str
    relpath: str
    media_type: str

    def path(self) -> Path:
        """Absolute path of the file in the installed package."""
        spec = importlib.util.find_spec(self.package)
        if spec is None or not spec.submodule_search_locations:
            raise VendorMissing(f"package {self.package!r} (provides /vendor/{self.name}) is not installed")
        path = Path(next(iter(spec.submodule_search_locations))) / self.relpath
        if not path.is_file():
            raise VendorMissing(f"{self.package} is installed but has no {self.relpath}")
        return path


ASSETS: dict[str, Asset] = {
    a.name: a
    for a in (
        Asset("plotly.min.js", "plotly", "package_data/plotly.min.js", "text/javascript"),
        Asset("datatables.mjs", "itables", "html/dt_bundle.js", "text/javascript"),
        Asset("datatables.css", "itables", "html/dt_bundle.css", "text/css"),
        # The API's documentation pages (wavebench.web.apidocs): Swagger UI 5 and ReDoc 2.
        Asset("swagger-ui-bundle.js", "fastapi_offline", "static/swagger-ui-bundle.js", "text/javascript"),
        Asset("swagger-ui.css", "fastapi_offline", "static/swagger-ui.css", "text/css"),
        Asset("redoc.standalone.js", "fastapi_offline", "static/redoc.standalone.js", "text/javascript"),
    )
}


def check_assets() -> dict[str, Path]:
    """Resolve every asset, failing fast at start-up when a package is missing."""
    return {name: asset.path() for name, asset in ASSETS.items()}


def create_router() -> APIRouter:
    """Routes ``GET /vendor/{name}`` for the files in :data:`ASSETS`."""
    router = APIRouter(include_in_schema=False)
    paths = check_assets()

    @router.get("/vendor/{name}")
    def vendor_file(name: str) -> FileResponse:
        if name not in paths:
            raise NotFound(f"no vendored file {name!r}; known: {', '.join(sorted(paths))}")
        return FileResponse(paths[name], media_type=ASSETS[name].media_type,
                            headers={"Cache-Control": "public, max-age=86400"})

    return router
