"""The energy-model directory is a setting of the server and the worker, and it must be the one
the process loaded its families from (they are read once, at import)."""

from __future__ import annotations

import pytest

from wavebench.energy.families import REGISTRY
from wavebench.pipeline.factories import build_parts
from wavebench.pipeline.settings import load_settings


def test_a_directory_given_only_to_the_settings_is_refused(tmp_path) -> None:
    assert REGISTRY.directory is None  # the test process loaded the packaged families only
    families = tmp_path / "families"
    families.mkdir()
    settings = load_settings(data_dir=tmp_path / "data", energy_models=families)
    with pytest.raises(ValueError, match="set WAVEBENCH_ENERGY_MODELS before the process starts"):
        build_parts(settings)
    # Without the setting the parts build, with the process's energy version.
    *_, deps = build_parts(load_settings(data_dir=tmp_path / "data"))
    assert deps.energy_version == REGISTRY.version
