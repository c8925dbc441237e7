"""wavebench: simulate traffic waves, smooth them with sparse CAVs, rank the controllers."""

from wavebench.core.version import VERSION as __version__

__all__ = ["__version__"]
