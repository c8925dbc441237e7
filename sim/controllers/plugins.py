"""Loading user files that register controllers (``--plugin FILE.py``, ``WAVEBENCH_PLUGINS``).

A plugin is an ordinary Python file or importable module; importing it runs its
``@register_controller`` / ``@register_function_controller`` decorators. Loading the same file
twice is a no-op, so a plugin named both on the command line and in the environment is harmless.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import os
import sys
from collections.abc import Mapping
from pathlib import Path
from types import ModuleType

from wavebench.core.errors import InvalidInput

#: Environment variable listing plugins, separated like PATH (``os.pathsep``).
PLUGINS_ENV = "WAVEBENCH_PLUGINS"


class PluginError(InvalidInput):
    """A plugin that cannot be found or fails while importing."""

    code = "invalid_plugin"


def _looks_like_path(spec: str) -> bool:
    return spec.endswith(".py") or os.sep in spec or Path(spec).is_file()


def _load_file(path: Path) -> ModuleType:
    resolved = path.expanduser().resolve()
    if not resolved.is_file():
        raise PluginError(f"plugin file {str(path)!r} does not exist")
    # A name derived from the absolute path: unique per file, stable across calls.
    digest = hashlib.sha1(str(resolved).encode()).hexdigest()[:12]
    name = f"wavebench_plugin_{resolved.stem}_{digest}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, resolved)
    if spec is None or spec.loader is None:
        raise PluginError(f"plugin file {str(path)!r} is not a Python module")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        del sys.modules[name]
        raise PluginError(f"plugin file {str(path)!r} failed to load: {type(exc).__name__}: {exc}") from exc
    return module


def load_plugin(path_or_module: str) -> ModuleType:
    """Import a plugin given as a file path (``my_ctrl.py``) or a module name (``pkg.my_ctrl``).

    Returns:
        The imported module.

    Raises:
        PluginError: the file or module does not exist or raises while importing.
    """
    spec = path_or_module.strip()
    if not spec:
        raise PluginError("empty plugin name")
    if _looks_like_path(spec):
        return _load_file(Path(spec))
    try:
        return importlib.import_module(spec)
    except ModuleNotFoundError as exc:
        if exc.name and spec.startswith(exc.name):
            raise PluginError(f"plugin module {spec!r} not found (not a file either)") from exc
        raise PluginError(f"plugin module {spec!r} failed to load: {exc}") from exc
    except Exception as exc:
        raise PluginError(f"plugin module {spec!r} failed to load: {type(exc).__name__}: {exc}") from exc


def load_env_plugins(environ: Mapping[str, str] | None = None) -> list[ModuleType]:
    """Load every plugin listed in ``WAVEBENCH_PLUGINS`` (``os.pathsep``-separated), in order."""
    env = os.environ if environ is None else environ
    return [load_plugin(item) for item in env.get(PLUGINS_ENV, "").split(os.pathsep) if item.strip()]
