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


@pytest.fixture(scope="session")
def two_laps(tmp_path_factory):
    """Two laps of the living room at 320×240, 10 fps, 1 m/s (the second lap 0.5 m to the
    side, other light, moved chairs): loop closing and relocalization tests."""
    from vslam.synth import SynthOptions, render_sequence
    out = tmp_path_factory.mktemp("laps") / "seq"
    render_sequence(out, SynthOptions(width=320, height=240, laps=2, fps=10, speed=1.0, seed=3),
                    progress=False)
    return out


@pytest.fixture(scope="session")
def lap1_map(two_laps, tmp_path_factory):
    """``vslam map`` of lap 1 of ``two_laps``: (saved map path, number of lap-1 frames)."""
    from vslam.io import open_sequence
    from vslam.slam import run_map
    seq = open_sequence(two_laps)
    n1 = int((seq.laps == 0).sum())
    out = tmp_path_factory.mktemp("lap1") / "map"
    run_map(seq, out, max_frames=n1, progress=False)
    return out / "saved.map", n1


@pytest.fixture(scope="session")
def lap2_stereo(two_laps, lap1_map, tmp_path_factory):
    """Lap 2 of ``two_laps`` relocalized (stereo) in ``lap1_map``: (output folder, summary,
    map digest before the run)."""
    import hashlib

    from vslam.io import open_sequence
    from vslam.relocalize import run_relocalize
    map_path, n1 = lap1_map
    before = hashlib.sha256(map_path.read_bytes()).hexdigest()
    out = tmp_path_factory.mktemp("lap2") / "reloc"
    s = run_relocalize(map_path, open_sequence(two_laps), out, start=n1, progress=False)
    return out, s, before
