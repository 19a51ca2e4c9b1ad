"""The renderer: a readable native sequence, true stereo geometry, laps that differ as asked."""
import numpy as np
import pytest

from vslam.io import open_sequence
from vslam.synth import SynthOptions, available_worlds, load_world
from vslam.synth.render import Renderer
from vslam.synth.sequence import render_frames
from vslam.synth.textures import GENERATORS, make_texture
from vslam.synth.world import build_boxes, lap_lights, lap_state


def test_native_sequence_readable(tiny_render):
    seq = open_sequence(tiny_render)
    assert seq.kind == "native" and len(seq) > 30
    assert set(np.unique(seq.laps)) == {0, 1}
    f = seq[5]
    assert f.left.shape == (120, 160, 3) and f.right.shape == (120, 160, 3)
    assert f.depth.dtype == np.float32 and (f.depth > 0.05).all()  # a closed room: no holes
    assert np.allclose(seq[0].pose, np.eye(4), atol=1e-6)
    assert seq.camera.baseline == pytest.approx(0.12)
    # the KITTI copy reads back as the same sequence for peers
    k = open_sequence(tiny_render / "kitti")
    assert len(k) == len(seq) and k.camera.baseline == pytest.approx(0.12, rel=1e-6)
    assert np.allclose(k[7].pose, seq[7].pose, atol=1e-6)


def test_stereo_is_true_geometry(tiny_render):
    """Warping the right image by the disparity bf/z of the left depth reproduces the left."""
    seq = open_sequence(tiny_render)
    bf = seq.camera.bf
    errs_warp, errs_raw = [], []
    for i in (3, 17, 40):
        f = seq[i]
        L = f.left_gray.astype(np.float32)
        R = f.right_gray.astype(np.float32)
        h, w = L.shape
        u = np.arange(w)[None, :] - bf / f.depth
        v = np.repeat(np.arange(h)[:, None], w, 1)
        ok = (u >= 0) & (u <= w - 1)
        ui = np.clip(np.round(u).astype(int), 0, w - 1)
        errs_warp.append(np.abs(L - R[v, ui])[ok].mean())
        errs_raw.append(np.abs(L - R).mean())
    assert np.mean(errs_warp) < 0.5 * np.mean(errs_raw)


def test_deterministic_for_a_seed():
    def first(seed):
        o = SynthOptions(width=96, height=72, laps=1, max_frames=2, seed=seed, fps=5)
        return [fr[3] for fr in render_frames(o)]
    a, b, c = first(1), first(1), first(2)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[1], c[1])


def test_laps_are_offset_sideways(tiny_render):
    seq = open_sequence(tiny_render)
    P = seq.ground_truth().positions
    lap0, lap1 = P[seq.laps == 0], P[seq.laps == 1]
    d = np.linalg.norm(lap1[:, None, :] - lap0[None, :, :], axis=2).min(axis=1)
    # lap 1 runs 0.5 m beside lap 0 (after a 1.5 m blend), plus smooth noise
    assert 0.3 < np.median(d) < 0.7


def test_lap_changes_lighting_objects_doors():
    w = load_world("living_room")
    s0, s1 = lap_state(w, 0, 0), lap_state(w, 1, 0)
    b0, b1 = build_boxes(w, s0), build_boxes(w, s1)
    movable = [i for i, o in enumerate(w["objects"]) if o.get("movable")]
    assert movable and all(s1[i] for i in movable) and not any(s0[i].get("dx") for i in movable)
    moved = sum(not np.allclose(x.center, y.center) for x, y in zip(b0, b1))
    assert moved > 0
    doors = [i for i, o in enumerate(w["objects"]) if o.get("toggle")]
    assert s0[doors[0]]["open"] != s1[doors[0]]["open"]
    l0, a0 = lap_lights(w, 0, 0)
    l1, a1 = lap_lights(w, 1, 0)
    assert not np.allclose(l0[0]["at"], l1[0]["at"]) and l0[0]["intensity"] != l1[0]["intensity"]
    l1n, _ = lap_lights(w, 1, 0, change=False)
    assert np.allclose(l0[0]["at"], l1n[0]["at"])


def test_renderer_shades_with_the_lights():
    w = load_world("office")
    cam = SynthOptions(width=80, height=60).camera()
    r = Renderer(w, cam, tex_size=64)
    T = np.eye(4)
    from vslam.synth.route import camera_rotation
    T[:3, :3] = camera_rotation(0.3, 0, 0)
    T[:3, 3] = [2.0, 1.7, 0.6]
    r.set_state(build_boxes(w, lap_state(w, 0, 0)), *lap_lights(w, 0, 0))
    t, f, d, c = r.cast(T)
    bright = np.mean(r.shade(t, f, d, c))
    lights, amb = lap_lights(w, 0, 0)
    r.set_state(build_boxes(w, lap_state(w, 0, 0)), [], amb)
    assert np.mean(r.shade(t, f, d, c)) < 0.8 * bright


@pytest.mark.parametrize("kind", sorted(GENERATORS))
def test_textures_tile_and_differ(kind):
    a = make_texture(kind, 64, 1)
    b = make_texture(kind, 64, 2)
    assert a.shape == (64, 64, 3) and 0 <= a.min() and a.max() <= 1
    assert np.abs(a - b).mean() > 1e-3 or kind in ("paint", "metal")


def test_all_worlds_load_and_render():
    for name in available_worlds():
        o = SynthOptions(world=name, width=64, height=48, laps=1, max_frames=1, tex_size=32)
        (_, _, _, left, right, depth, _), = list(render_frames(o))
        assert left.std() > 5 and (depth > 0).all()


@pytest.mark.parametrize("name", ["living_room", "office", "corridor"])
def test_route_moves_like_a_robot(name):
    """Speeds and turn rates of a robot (0.3-1.5 m/s, turns up to ~60 °/s), no jumps between laps."""
    from vslam.geometry import inv_pose, rotation_angle
    from vslam.synth.sequence import plan
    fps = 15
    _, P, laps, _, _ = plan(load_world(name), SynthOptions(world=name, laps=3, fps=fps, seed=1))
    rel = np.einsum("nij,njk->nik", inv_pose(P[:-1]), P[1:])
    turn = np.degrees(rotation_angle(rel[:, :3, :3])) * fps
    speed = np.linalg.norm(rel[:, :3, 3], axis=1) * fps
    assert np.percentile(turn, 99) < 65 and turn.max() < 110
    assert speed.max() < 1.5
    boundary = np.flatnonzero(np.diff(laps))  # steps across a lap boundary are ordinary steps
    assert (speed[boundary] < 1.2).all() and (turn[boundary] < 65).all()


def test_box_distance():
    from vslam.synth.world import Box, box_distance
    b = Box(center=np.array([1.0, 2.0, 0.5]), half=np.array([0.5, 0.25, 0.5]), yaw=np.pi / 2,
            material="m")
    # yawed 90 deg: the 0.5 m half extent lies along world y, the 0.25 m one along x
    pts = np.array([[1.0, 2.0, 0.5], [1.0, 3.5, 0.5], [2.25, 2.0, 0.5], [2.25, 3.5, 2.0]])
    np.testing.assert_allclose(box_distance([b], pts), [0.0, 1.0, 1.0, np.sqrt(3.0)])
    assert np.isinf(box_distance([], pts)).all()


@pytest.mark.parametrize("name", ["living_room", "office", "corridor"])
def test_path_keeps_clear_of_the_furniture(name):
    """A robot steers round what stands in its lane: with the default clearance the camera
    never comes within 0.25 m of an object, moved ones included. Without it, the office's
    second lap drives through a chair and the corridor's through an open door."""
    from vslam.synth.sequence import plan
    from vslam.synth.world import box_distance, build_boxes
    w = load_world(name)

    def closest(opts):
        _, P, laps, _, states = plan(w, opts)
        return min(box_distance(build_boxes(w, states[k]), P[laps == k][:, :3, 3]).min()
                   for k in range(opts.laps))

    for seed in (1, 2):
        assert closest(SynthOptions(world=name, laps=3, seed=seed)) >= 0.245
    if name != "living_room":
        assert closest(SynthOptions(world=name, laps=2, seed=1, clearance=0.0)) < 0.05
