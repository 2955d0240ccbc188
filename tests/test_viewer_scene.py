"""Scene building of gcrafter-view on tiny arrays: subsampling, colours, filters, cameras, bounded loading."""

from __future__ import annotations

import io
import math
import zipfile

import numpy as np
import pytest

from gcrafter.export import frustum_corners, frustum_depth, frustum_segments, iter_npz_rows
from gcrafter.poses.fusion import depth_edges, fuse_point_maps
from gcrafter.viewer import check_inputs, frame_points, grid_stride, load_frame_clouds, load_pose_scene
from gcrafter.viewer.scene import (
    FrameClouds,
    PoseScene,
    camera_fov,
    default_point_size,
    depth_colors,
    even_subset,
    frustum_scale,
    thumbnail,
    to_world,
    viewer_frustum_size,
    world_points,
)
from tests.viewer_fixtures import (
    FOCAL,
    camera_path,
    frames,
    point_maps,
    scene_depth,
    write_frames,
    write_poses,
    write_result,
)


def test_grid_stride_bounds_the_points():
    assert grid_stride(110, 576, 1024, 6_000_000) == 4  # 110 * 144 * 256 = 4.06 M; stride 3 keeps 7.2 M
    for T, H, W, budget in [(1, 5, 7, 35), (1, 5, 7, 34), (3, 10, 10, 12), (110, 576, 1024, 10**9)]:
        s = grid_stride(T, H, W, budget)
        assert T * math.ceil(H / s) * math.ceil(W / s) <= budget
        assert s == 1 or T * math.ceil(H / (s - 1)) * math.ceil(W / (s - 1)) > budget
    with pytest.raises(ValueError, match="one point per frame"):
        grid_stride(10, 4, 4, 9)


def test_load_keeps_only_the_grid_with_video_colours(tmp_path):
    T, H, W = 3, 24, 32
    inputs = check_inputs(write_result(tmp_path, T, H, W), write_frames(tmp_path, T, H, W))
    seen = []
    clouds = load_frame_clouds(inputs, stride=3, progress=lambda d, n: seen.append((d, n)), thumbnail_side=16)
    pts, mask = point_maps(T, H, W)
    assert clouds.points.shape == (T, 8, 11, 3) and clouds.stride == 3 and clouds.full_size == (H, W)
    np.testing.assert_array_equal(clouds.points, pts[:, ::3, ::3].astype(np.float16).astype(np.float32))
    np.testing.assert_array_equal(clouds.mask, mask[:, ::3, ::3])
    np.testing.assert_array_equal(clouds.colors, frames(T, H, W)[:, ::3, ::3])
    assert clouds.images.shape == (T, 12, 16, 3)
    assert seen == [(1, 3), (2, 3), (3, 3)]
    assert clouds.jump.shape == (T, 8, 11) and clouds.jump.dtype == np.float16
    assert clouds.nbytes == sum(a.nbytes for a in (clouds.points, clouds.mask, clouds.colors, clouds.images, clouds.jump))
    np.testing.assert_allclose(inputs.K[0], [FOCAL, FOCAL, (W - 1) / 2, (H - 1) / 2])


def test_depth_colours_without_video(tmp_path):
    T, H, W = 2, 24, 32
    clouds = load_frame_clouds(check_inputs(write_result(tmp_path, T, H, W)), stride=1)
    z = scene_depth(T, H, W)
    near, far = clouds.colors[0][z[0] < 3], clouds.colors[0][(z[0] > 3) & clouds.mask[0]]
    assert (near.astype(int).sum(1) > far.astype(int).sum(1).max()).all()  # inferno: near is bright
    assert (clouds.colors[:, :, -1] == 0).all()  # invalid pixels are black
    # one colour map for the whole clip (the disparity video's), not one per frame
    np.testing.assert_array_equal(depth_colors(z, np.ones_like(z, bool))[1], depth_colors(z, np.ones_like(z, bool))[1])


def _clouds(T=2, H=12, W=16) -> FrameClouds:
    pts, mask = point_maps(T, H, W)
    cols = frames(T, H, W)
    return FrameClouds(pts, mask, cols, cols, 1, (H, W))


def test_frame_points_stride_and_filters():
    clouds = _clouds()
    H, W = 12, 16
    pts, cols = frame_points(clouds, 1)
    assert len(pts) == H * (W - 1) and pts.dtype == np.float32 and cols.dtype == np.uint8
    np.testing.assert_array_equal(pts, clouds.points[1][clouds.mask[1]])
    np.testing.assert_array_equal(cols, clouds.colors[1][clouds.mask[1]])
    assert len(frame_points(clouds, 1, stride=2)[0]) == 6 * 8  # every 2nd kept row and column (0, 2, .., 14)
    # the box (depth 2 in front of 4): its border pixels and the wall's pixels beside it are flying points
    z = clouds.points[1][..., 2]
    jump = np.zeros_like(z, bool)
    jump[:, 1:] |= np.abs(np.diff(z, axis=1)) > 0
    jump[:, :-1] |= np.abs(np.diff(z, axis=1)) > 0
    jump[1:] |= np.abs(np.diff(z, axis=0)) > 0
    jump[:-1] |= np.abs(np.diff(z, axis=0)) > 0
    kept, _ = frame_points(clouds, 1, edge_threshold=0.05)
    assert len(kept) == int((clouds.mask[1] & ~jump).sum()) and len(kept) < len(pts)
    assert len(frame_points(clouds, 1, edge_threshold=1.5)[0]) == len(pts)  # a jump of 100 % stays below 150 %
    near, _ = frame_points(clouds, 1, far_percentile=50.0)  # the far wall is most of the frame
    assert (near[:, 2] <= 4.0).all() and len(near) == len(pts)
    few, _ = frame_points(clouds, 1, far_percentile=5.0)  # the box is 12 of the 180 points
    assert (few[:, 2] == 2.0).all()


@pytest.mark.parametrize("fov, aspect", [(math.radians(60), 2.0), (1.2, 16 / 9), (0.3, 0.75)])
def test_viewer_frusta_are_as_deep_as_asked(fov, aspect):
    """viser sizes a frustum to a fixed volume; frustum_scale gives the scale at which viser's own canonical
    depth (its client's formula) times the scale is the wanted depth, as the GLB export draws it."""
    import types

    import viser

    canonical = viser.CameraFrustumHandle.compute_canonical_frustum_size(types.SimpleNamespace(fov=fov, aspect=aspect))
    assert canonical[2] * frustum_scale(0.7, fov, aspect) == pytest.approx(0.7, rel=1e-9)


def test_world_transform_and_cameras():
    c2w = camera_path(3)
    c2w[2, :3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # 90 degrees about z
    p = np.array([[1.0, 2.0, 3.0]])
    np.testing.assert_allclose(to_world(p, c2w[1], 2.0), [[2.1, 4.0, 6.0]], rtol=1e-6)
    np.testing.assert_allclose(to_world(p, c2w[2]), [[-2.0 + 0.2, 1.0, 3.0]], rtol=1e-6)
    fov, aspect = camera_fov(np.array([[10.0, 20.0, 5, 5]]), 40, 60)
    np.testing.assert_allclose(fov, [2 * math.atan(20 / 20)]) and aspect == 1.5
    K = np.array([10.0, 10.0, 1.5, 0.5])  # a 4x2 image: corners at pixel edges (-0.5 .. 3.5, -0.5 .. 1.5)
    corners = frustum_corners(c2w[:2], K, height=2, width=4, depth=2.0)
    assert corners.shape == (2, 5, 3)
    np.testing.assert_allclose(corners[0], [[0, 0, 0], [-0.4, -0.2, 2], [0.4, -0.2, 2], [0.4, 0.2, 2], [-0.4, 0.2, 2]])
    np.testing.assert_allclose(corners[1] - corners[0], np.tile([0.1, 0, 0], (5, 1)))
    seg = frustum_segments(c2w, K, 2, 4, 2.0)
    assert seg.shape == (3, 8, 2, 3)
    np.testing.assert_allclose(seg[0, :4, 0], 0)  # four edges leave the centre
    np.testing.assert_allclose(frustum_depth(np.array([[0, 0, 10.0]] * 5), np.tile(np.eye(4), (2, 1, 1))), 0.5)
    assert frustum_depth(np.zeros((0, 3)), np.tile(np.eye(4), (2, 1, 1))) == 1.0


@pytest.mark.parametrize("load_stride,draw_stride", [(1, 1), (2, 3)])
def test_world_points_sit_where_the_poses_tool_fused_them(load_stride, draw_stride):
    """With --optimize-focal the estimated K is not the point map's own focal (x / z): the world view must place
    each frame as the fusion placed the fused and dynamic clouds (depth x scale, back-projected with K, c2w), or
    the current frame's points drift off the fused cloud towards the image borders."""
    T, H, W = 3, 24, 32
    pts, mask = point_maps(T, H, W)  # focal FOCAL
    c2w = camera_path(T)
    c2w[2, :3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    K = np.tile([1.1 * FOCAL, 1.05 * FOCAL, (W - 1) / 2 + 0.7, (H - 1) / 2 - 0.4], (T, 1))  # the optimiser's
    scale = np.array([1.0, 0.9, 1.2])
    g = load_stride
    clouds = FrameClouds(pts[:, ::g, ::g], mask[:, ::g, ::g], frames(T, H, W)[:, ::g, ::g], frames(T, H, W), g, (H, W))
    poses = PoseScene(c2w, K, (H, W), scale, *(np.zeros((0, 3)),) * 4, np.zeros(T + 1, np.int64))
    z = pts[..., 2]
    fused = fuse_point_maps(z, mask, c2w, K, frames(T, H, W), dynamic=np.ones((T, H, W), bool), depth_scale=scale,
                            voxel=1e-4, edge_threshold=0.0, progress=False)  # every pixel a dynamic point
    step = g * draw_stride  # full-resolution pixels between drawn points
    for t in range(T):
        got, cols = world_points(clouds, poses, t, draw_stride)
        assert got.shape == cols.shape == (int(mask[t, ::step, ::step].sum()), 3)
        want = fused.dynamic_at(t)[0]  # [valid pixels, 3]
        assert len(want) == int(mask[t].sum())
        d = np.linalg.norm(got[:, None] - want[None], axis=-1).min(1)  # each drawn point is a fused pixel's
        assert d.max() < 1e-4, (t, d.max())
    # in the camera view the point map is drawn as it is
    np.testing.assert_array_equal(frame_points(clouds, 1)[0], pts[1, ::g, ::g][mask[1, ::g, ::g]])


def test_point_size_subsets_and_thumbnails():
    clouds = _clouds()
    np.testing.assert_allclose(default_point_size(clouds, np.array([[FOCAL, FOCAL, 0, 0]])), 4.0 / FOCAL)
    np.testing.assert_allclose(default_point_size(clouds), 4.0 / FOCAL, rtol=0.1)  # pitch from x / z
    np.testing.assert_array_equal(even_subset(5, 10), np.arange(5))
    np.testing.assert_array_equal(even_subset(11, 3), [0, 5, 10])
    assert thumbnail(np.zeros((100, 400, 3), np.uint8), 64).shape == (16, 64, 3)
    assert thumbnail(np.zeros((10, 20, 3), np.uint8), 64).shape == (10, 20, 3)


def test_pose_scene_is_bounded(tmp_path):
    T, H, W = 4, 24, 32
    folder = write_poses(tmp_path, T, H, W)
    full = load_pose_scene(folder, T, H, W, max_static=10**6, max_dynamic=10**6)
    np.testing.assert_allclose(full.c2w, camera_path(T))
    z = scene_depth(T, H, W)
    _, mask = point_maps(T, H, W)
    K = np.tile([FOCAL, FOCAL, (W - 1) / 2, (H - 1) / 2], (T, 1))
    ref = fuse_point_maps(z, mask, camera_path(T), K, frames(T, H, W), dynamic=z < 3, voxel=0.05,
                          edge_threshold=0.0, progress=False)
    np.testing.assert_allclose(full.static_points, ref.points, rtol=1e-6)
    np.testing.assert_array_equal(full.static_colors, ref.colors)
    for t in range(T):
        np.testing.assert_allclose(full.dynamic_at(t)[0], ref.dynamic_at(t)[0], rtol=1e-6)
    small = load_pose_scene(folder, T, H, W, max_static=10, max_dynamic=7)
    assert len(small.static_points) == 10 and len(small.dynamic_points) <= 7
    np.testing.assert_allclose(small.static_points, ref.points[even_subset(len(ref.points), 10)], rtol=1e-6)


def test_npz_rows_stream_stored_and_deflated(tmp_path):
    a = np.arange(5 * 3 * 2, dtype=np.float16).reshape(5, 3, 2)
    for saver in (np.savez, np.savez_compressed):
        f = tmp_path / f"{saver.__name__}.npz"
        saver(f, a=a, b=np.arange(3))
        rows = list(iter_npz_rows(f, "a", rows=2))
        assert [r.shape[0] for r in rows] == [2, 2, 1]
        np.testing.assert_array_equal(np.concatenate(rows), a)
    with pytest.raises(KeyError, match="no array 'c'"):
        next(iter_npz_rows(f, "c"))
    whole = io.BytesIO()
    np.lib.format.write_array(whole, a)
    with zipfile.ZipFile(tmp_path / "short.npz", "w") as zf:
        zf.writestr("a.npy", whole.getvalue()[:-10])  # the last row is cut
    with pytest.raises(ValueError, match="truncated"):
        list(iter_npz_rows(tmp_path / "short.npz", "a"))


def test_npz_rows_name_a_damaged_member(tmp_path):
    a = np.arange(6 * 50 * 3, dtype=np.float16).reshape(6, 50, 3)
    for saver in (np.savez, np.savez_compressed):
        f = tmp_path / f"{saver.__name__}.npz"
        saver(f, point_map=a)
        with zipfile.ZipFile(f) as zf:
            info = zf.getinfo("point_map.npy")
        data = bytearray(f.read_bytes())
        mid = info.header_offset + 30 + len(info.filename) + info.compress_size // 2
        data[mid : mid + 8] = bytes(255 - b for b in data[mid : mid + 8])  # bit rot: bad CRC or broken deflate
        f.write_bytes(bytes(data))
        with pytest.raises(ValueError, match=rf"{f.name}: array 'point_map' is damaged"):
            list(iter_npz_rows(f, "point_map"))


def _ground_result(folder, T=1, H=96, W=128, f=60.0):
    """A flat ground plane 1.5 below the camera (y down) up to a wall at depth 60 above the horizon."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float32)
    cy = (H - 1) / 2
    z = np.where(v > cy + 1, f * 1.5 / np.maximum(v - cy, 1e-3), 60.0).astype(np.float32)
    pts = np.stack([(u - (W - 1) / 2) / f * z, (v - cy) / f * z, z], -1)
    path = folder / "ground.npz"
    np.savez(path, point_map=np.repeat(pts[None], T, 0).astype(np.float16), mask=np.ones((T, H, W), bool))
    return path


def test_edge_filter_does_not_depend_on_the_load_stride(tmp_path):
    inputs = check_inputs(_ground_result(tmp_path))
    full = load_frame_clouds(inputs, stride=1)
    pts, _ = frame_points(full, 0, edge_threshold=0.05)
    assert 0 < len(pts) < full.mask[0].sum()  # some of the far ground and the wall's edge go
    for s in (2, 4):
        grid = load_frame_clouds(inputs, stride=s)
        got, _ = frame_points(grid, 0, edge_threshold=0.05)
        # the points kept on the stride-s grid are those the full-resolution filter keeps at the grid pixels
        z = np.where(full.mask[0], full.points[0][..., 2], np.nan)
        want = full.points[0][::s, ::s][(full.mask[0] & ~depth_edges(z, 0.05, dilate=0))[::s, ::s]]
        np.testing.assert_array_equal(got, want)


def test_sizes_come_from_the_first_frame_with_points():
    clouds = _clouds(T=3)
    later = FrameClouds(clouds.points[1:], clouds.mask[1:], clouds.colors[1:], clouds.images[1:], 1, (12, 16))
    ref = default_point_size(later), viewer_frustum_size(later)
    clouds.mask[0] = False  # a first frame without any valid point (a fade-in, a black frame)
    clouds.points[0] = np.nan
    assert clouds.reference_frame == 1
    assert default_point_size(clouds) == pytest.approx(ref[0], rel=1e-6)
    assert viewer_frustum_size(clouds) == pytest.approx(ref[1], rel=1e-6)
    clouds.mask[:] = False
    assert clouds.reference_frame == 0 and default_point_size(clouds) == 0.01


def test_unusable_intrinsics_of_the_result_are_reported(tmp_path, caplog):
    """A result whose stored focal is not positive (a random model's output, gcrafter-infer's tiny smoke run)
    shows no camera frustum; the viewer says why instead of dropping it silently."""
    from gcrafter.export import StreamingNpzWriter

    T, H, W = 2, 12, 16
    pts, mask = point_maps(T, H, W)
    path = tmp_path / "neg.npz"
    with StreamingNpzWriter(path, T, H, W) as w:
        w.write(0, pts, mask)
        w.add_array("intrinsics", np.tile(np.array([-FOCAL, -FOCAL, 7.5, 5.5], np.float32), (T, 1)))
    with caplog.at_level("WARNING", logger="gcrafter.viewer.load"):
        inputs = check_inputs(path)
    assert inputs.K is None
    msgs = [r.getMessage() for r in caplog.records]
    assert any("neg.npz" in m and "'intrinsics'" in m and "no frustum" in m for m in msgs), msgs
