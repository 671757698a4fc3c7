"""A region's vectors belong to the encoder pair that made them: another default pair is refused."""

from __future__ import annotations

from pathlib import Path

import pytest
from support import build_tiny_encoders, ingest, make_settings

from app.errors import NotReady
from app.localize.context import RegionCache
from app.runtime.encoder import Encoders
from app.store import open_stores


def test_a_region_encoded_with_other_default_models_asks_for_a_re_ingest(
    tmp_path: Path, small_geotiff: Path, model_dir: Path
) -> None:
    tiny_dir = build_tiny_encoders(tmp_path / "tiny", width=4, seed=3)
    settings = make_settings(tmp_path / "data", tiny_dir)
    stores = open_stores(settings)
    try:
        tiny = Encoders(tiny_dir)
        region, job = ingest(stores, settings, tiny, small_geotiff, cell_size_m=64, stride_m=32)
        assert job.state == "succeeded", job.error
        assert region.model_version == tiny.version and region.model_dir is None
        assert RegionCache(stores.regions, tiny, (60.0, 150.0)).get(region.id).region.id == region.id
        upgraded = Encoders(model_dir)
        with pytest.raises(NotReady, match=f"encoded with models {tiny.version} but the service runs {upgraded.version}"):
            RegionCache(stores.regions, upgraded, (60.0, 150.0)).get(region.id)
    finally:
        stores.close()
