"""wavebench: simulate traffic waves, smooth them with sparse CAVs, rank the controllers.

The Python API (docs/python.md) is imported on first use, so ``import wavebench`` and
``wavebench --help`` stay cheap::

    import wavebench
    trajectory = wavebench.simulate("ring-22-v1", "follower-stopper", params={"v_des": 4})
    result = wavebench.kpis(trajectory)
"""

from wavebench.core.version import VERSION as __version__

__all__ = ["__version__", "ApiError", "Client", "Kpis", "kpis", "simulate"]

#: Names of the Python API, imported from :mod:`wavebench.api` when first read.
_API = ("ApiError", "Client", "Kpis", "kpis", "simulate")


def __getattr__(name: str):
    if name in _API:
        from wavebench import api

        return getattr(api, name)
    raise AttributeError(f"module 'wavebench' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_API})
