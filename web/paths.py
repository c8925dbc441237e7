"""Where the JSON API lives: one prefix, from which every API path is built.

The routes (:mod:`wavebench.web.api`, :mod:`wavebench.web.plots`), the fast path's prefixes, the
JSON-twin links of the pages, the browser scripts (through the page's ``wavebench-api`` meta tag),
the HTTP client (:mod:`wavebench.client`) and the tests all build their paths from
:data:`API_PREFIX`, so moving the API to another version is a change of one line here.
"""

from __future__ import annotations

#: Everything under this path is the JSON API, of any version (errors there answer JSON).
API_ROOT = "/api"

#: The version served.
API_VERSION = "v1"

#: Prefix of every JSON route (``/healthz`` aside): ``/api/v1``.
API_PREFIX = f"{API_ROOT}/{API_VERSION}"
