"""`vslam relocalize`: lap 2 in a map of lap 1 (stereo and one camera), the map file untouched,
a wrong camera refused, another world lost everywhere."""
import hashlib
import json

import numpy as np
import pytest

from vslam.errors import CalibrationError
from vslam.io import open_sequence
from vslam.relocalize import run_relocalize


def _digest(p):
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.mark.parametrize("mono", [False, True])
def test_second_lap_localizes_in_the_first_laps_map(two_laps, lap1_map, lap2_stereo, tmp_path,
                                                    mono):
    """Lap 2 runs 0.5 m to the side under other light with moved chairs. Stereo: ≥ 95 % of
    frames localized; one camera: ≥ 90 %. Errors are against ground truth in the map frame:
    on this small fast sequence (320×240, 10 cm per frame) relocalization measures a median
    of 0.112 m, stereo and mono alike, whether lap 1 was mapped with ATE 0.083 m or 0.059 m
    (local BA with or without far monocular points): the error is relocalization's own more
    than the map's. The test allows 0.15 m (stereo) and 0.18 m (mono). The accuracy targets
    proper are measured at 640×480 by tools/bench_reloc.py. The map file is byte-identical
    afterwards."""
    map_path, n1 = lap1_map
    seq = open_sequence(two_laps)
    if mono:
        before = _digest(map_path)
        out = tmp_path / "r"
        s = run_relocalize(map_path, seq, out, mono=True, start=n1, progress=False)
    else:
        out, s, before = lap2_stereo
    assert _digest(map_path) == before
    assert s["frames"] == len(seq) - n1
    assert s["localized_fraction"] >= (0.90 if mono else 0.95)
    assert s["errors"]["median_m"] <= (0.18 if mono else 0.15)
    rows = json.loads((out / "status.json").read_text())["frames"]
    tum = (out / "trajectory.tum").read_text().split("\n")
    assert len([x for x in tum if x and not x.startswith("#")]) == s["localized"]
    assert {r["state"] for r in rows} <= {"tracking", "relocalized", "lost"}


def test_other_camera_refused(two_laps, lap1_map, tmp_path):
    import shutil

    import yaml
    seq_dir = tmp_path / "seq"
    shutil.copytree(two_laps, seq_dir)
    meta = yaml.safe_load((seq_dir / "sequence.yaml").read_text())
    meta["camera"]["fx"] *= 1.1
    (seq_dir / "sequence.yaml").write_text(yaml.safe_dump(meta))
    with pytest.raises(CalibrationError, match="camera differs from the map"):
        run_relocalize(lap1_map[0], open_sequence(seq_dir), tmp_path / "r", progress=False)
    assert not (tmp_path / "r").exists()
    s = run_relocalize(lap1_map[0], open_sequence(seq_dir), tmp_path / "r2", max_frames=5,
                       allow_other_camera=True, progress=False)
    assert s["frames"] == 5


def test_another_world_is_lost_not_wrong(lap1_map, tmp_path):
    """The office is not the living room: every frame lost (no invented poses)."""
    from vslam.synth import SynthOptions, render_sequence
    seq_dir = tmp_path / "office"
    render_sequence(seq_dir, SynthOptions(world="office", width=320, height=240, laps=1, fps=10,
                                          speed=1.0, max_frames=60, seed=3), progress=False)
    s = run_relocalize(lap1_map[0], open_sequence(seq_dir), tmp_path / "r", progress=False)
    assert s["localized"] == 0 and s["lost"] == 60
    assert np.isclose(s["localized_fraction"], 0.0)


def test_stereo_reads_the_right_image_only_to_relocalize(two_laps, lap1_map):
    """Tracking against the map's 3D points needs the left image alone: the right image of a
    frame is read (and matched) only when that frame relocalizes, i.e. when tracking failed."""
    from vslam.camera import StereoCamera
    from vslam.io.mapfile import load_map, unpack_map
    from vslam.relocalize import LOST, TRACKING, Localizer
    map_path, n1 = lap1_map
    seq = open_sequence(two_laps)
    md = load_map(map_path)
    mp, place = unpack_map(md)
    loc = Localizer(StereoCamera.from_dict(md.header["camera"], str(map_path)), mp, place)
    reads, states = [], []
    for f in seq.prefetch(range(n1, n1 + 40), depth=False, right=False):
        assert f.right is None

        def right(i=f.index):
            reads.append(i)
            return seq.right_gray(i)
        states.append((f.index, loc.localize(f.left_gray, right)["state"]))
    tracked = [i for i, s in states if s == TRACKING]
    assert len(tracked) >= 30 and not set(tracked) & set(reads)
    assert set(reads) == {i for i, s in states if s != TRACKING} and states[0][1] != LOST
