"""The saved-map file: exact round trip, corruption fuzzing, versions, foreign files."""
import numpy as np
import pytest

from vslam.io.mapfile import (MAGIC, MapFileError, load_map, read_map_file, unpack_map,
                              write_map_file)


@pytest.fixture(scope="module")
def mapped(tmp_path_factory):
    """A real map: 60 rendered frames mapped with loop closing's place index."""
    from vslam.io import open_sequence
    from vslam.slam import run_map
    from vslam.synth import SynthOptions, render_sequence
    root = tmp_path_factory.mktemp("mapfile")
    render_sequence(root / "seq", SynthOptions(width=320, height=240, laps=1, fps=15,
                                               max_frames=60, seed=2), progress=False)
    run_map(open_sequence(root / "seq"), root / "out", progress=False)
    return root / "out" / "saved.map"


def test_round_trip_reproduces_every_array(mapped, tmp_path):
    md = load_map(mapped)
    assert md.header["keyframes"] >= 5 and md.header["points"] > 500
    assert "voc_centres" in md.arrays and "bow_words" in md.arrays  # place index is saved
    p = tmp_path / "again.map"
    write_map_file(p, {k: v for k, v in md.header.items()
                       if k not in ("arrays", "payload_bytes")}, md.arrays)
    again = load_map(p)
    assert again.header["map_id"] == md.header["map_id"]
    assert sorted(again.arrays) == sorted(md.arrays)
    for k, a in md.arrays.items():
        b = again.arrays[k]
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b), k
    mp, place = unpack_map(again)
    assert len(mp.keyframes) == md.header["keyframes"] and place is not None
    kf = mp.keyframes[3]
    assert kf.covisible and all(mp.keyframes[o].covisible[kf.id] == w
                                for o, w in kf.covisible.items())
    s = place.score_all(kf.desc)
    assert max(s, key=s.get) == kf.id


def test_corruption_fuzz(mapped, tmp_path):
    """200 random byte flips and truncations: always MapFileError, never anything else."""
    data = mapped.read_bytes()
    rng = np.random.default_rng(0)
    p = tmp_path / "bad.map"
    for trial in range(200):
        b = bytearray(data)
        if trial % 2:
            b = b[:int(rng.integers(0, len(b)))]
        else:
            for pos in rng.integers(0, len(b), int(rng.integers(1, 4))):
                b[pos] ^= int(rng.integers(1, 256))
            if trial % 4 == 0:  # and often inside the header, where parsing happens
                pos = int(rng.integers(8, min(len(b), 4000)))
                b[pos] ^= int(rng.integers(1, 256))
        p.write_bytes(bytes(b))
        with pytest.raises(MapFileError):
            load_map(p)


def test_versions_and_foreign_files(mapped, tmp_path):
    data = bytearray(mapped.read_bytes())
    data[8:12] = (7).to_bytes(4, "little")
    p = tmp_path / "v7.map"
    p.write_bytes(bytes(data))
    with pytest.raises(MapFileError, match="version 7; this build reads version 1"):
        read_map_file(p)
    npz = tmp_path / "old.map"
    np.savez(npz.open("wb"), a=np.zeros(3))
    with pytest.raises(MapFileError, match="version 0 .* reads version 1"):
        read_map_file(npz)
    for junk in (b"", b"hello world", MAGIC, b"\x89PNG\r\n\x1a\n" + bytes(100)):
        p.write_bytes(junk)
        with pytest.raises(MapFileError):
            load_map(p)
    with pytest.raises(MapFileError, match="cannot read"):
        load_map(tmp_path / "missing.map")


def test_no_pickle_even_for_object_arrays(tmp_path):
    with pytest.raises(ValueError, match="not allowed"):
        write_map_file(tmp_path / "x.map", {}, {"evil": np.array([object()], dtype=object)})
    assert not (tmp_path / "x.map").exists()
