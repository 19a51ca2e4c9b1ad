import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("GEN_SLAM_SHARED_DATA", ROOT.parent / "shared" / "data"))


def shared_path(*parts) -> Path:
    """A path inside ../shared/data: skipped when absent, a failure when absent in CI."""
    p = SHARED.joinpath(*parts)
    if not p.exists():
        if os.environ.get("CI") == "true":
            pytest.fail(f"shared data missing in CI: {p}")
        pytest.skip(f"shared data not available: {p}")
    return p


@pytest.fixture(scope="session")
def tiny_render(tmp_path_factory):
    """A small rendered two-lap sequence (160×120, 4 fps) shared by several tests."""
    from vslam.synth import SynthOptions, render_sequence
    out = tmp_path_factory.mktemp("synth") / "living_room"
    opts = SynthOptions(world="living_room", laps=2, fps=4, width=160, height=120, seed=3,
                        kitti=True)
    render_sequence(out, opts, progress=False)
    return out
