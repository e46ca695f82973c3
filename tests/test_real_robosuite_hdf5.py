"""robosuite v1.0's own bundled demo (../shared/data/robosuite): a robomimic-style HDF5 with
states and actions but no images. The libero reader must say exactly that, not crash."""

from __future__ import annotations

import pytest

from tests.conftest import shared_file
from uniskill_data.build import run_build
from uniskill_data.config import load_pipeline
from uniskill_data.errors import BuildError, SourceError
from uniskill_data.sources.libero import LiberoOptions, LiberoSource


def test_image_less_demo_file_is_a_clear_source_error():
    path = shared_file("robosuite/robosuite_v1.0_lift_panda_demo.hdf5")
    src = LiberoSource(LiberoOptions(kind="libero", path=str(path), embodiment="panda"))
    (ref,) = list(src.list_episodes())
    assert ref.key.endswith("demo_1/agentview")
    with pytest.raises(SourceError) as exc:
        src.open_episode(ref)
    assert exc.value.path == str(path) and exc.value.episode == ref.key
    assert "missing `data/demo_1/obs/agentview_rgb`" in exc.value.reason


def test_a_build_of_only_that_file_fails_listing_why(tmp_path):
    path = shared_file("robosuite/robosuite_v1.0_lift_panda_demo.hdf5")
    cfg = load_pipeline(data={"sources": [{"kind": "libero", "path": str(path), "embodiment": "panda"}]})
    with pytest.raises(BuildError, match=r"(?s)every input failed.*demo_1/agentview.*missing `data/demo_1/obs/agentview_rgb`"):
        run_build(cfg, tmp_path / "out", workers=1, progress=False)
