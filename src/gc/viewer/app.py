"""The viser scene and controls of ``gcrafter-view``; the arrays come from :mod:`gcrafter.viewer.scene`.

One point cloud node (``/frame``) holds the current frame's points and is rewritten when the frame or a
control changes, so the browser holds one frame at a time. With cameras, ``/fused`` holds the fused static
cloud, ``/dynamic`` the current frame's moving points, ``/cameras/*`` the trajectory and ``/current`` the
current camera with its image. Scene axes are the OpenCV camera's (y down), so the scene's up is ``-y``.
"""

from __future__ import annotations

import threading

import numpy as np
import viser
import viser.transforms as vtf

from .scene import (
    FrameClouds,
    PoseScene,
    camera_fov,
    default_point_size,
    frame_points,
    frustum_scale,
    viewer_frustum_size,
    world_points,
)

__all__ = ["LoadingPanel", "Viewer"]

CAMERA_SPACE, WORLD_SPACE = "camera (per frame)", "world (fused)"
TRAJECTORY_COLOR, CURRENT_COLOR = (120, 120, 120), (255, 110, 20)


class LoadingPanel:
    """A progress bar (and a line of text) shown in the browser while the inputs load."""

    def __init__(self, server: viser.ViserServer, what: str):
        self._text = server.gui.add_markdown(f"Loading {what} ...")
        self._bar = server.gui.add_progress_bar(0.0, animated=True)

    def update(self, done: int, total: int) -> None:
        self._bar.value = 100.0 * done / max(total, 1)

    def close(self) -> None:
        self._text.remove()
        self._bar.remove()


def _pose(c2w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(wxyz [4], position [3])`` of a camera-to-world ``[4, 4]``."""
    return vtf.SO3.from_matrix(np.asarray(c2w[:3, :3], np.float64)).wxyz, np.asarray(c2w[:3, 3], np.float64)


class Viewer:
    """Controls and scene for ``clouds`` (and ``poses``); ``K [T, 4]`` (or None) for the camera view's frustum."""

    def __init__(self, server: viser.ViserServer, clouds: FrameClouds, poses: PoseScene | None = None,
                 K: np.ndarray | None = None, fps: float = 24.0, title: str = "gcrafter"):
        self.server, self.clouds, self.poses = server, clouds, poses
        self.K = poses.K if poses is not None else K
        self.T = clouds.num_frames
        self.base_size = default_point_size(clouds, self.K)
        self.frustum_size = viewer_frustum_size(clouds, poses.c2w if poses is not None else None)
        self._lock = threading.Lock()
        server.gui.configure_theme(control_width="medium", show_share_button=False)
        server.scene.set_up_direction("-y")
        self._build_gui(fps, title)
        self._build_scene()
        self.redraw()

    # -- controls ----------------------------------------------------------------------------------------

    def _build_gui(self, fps: float, title: str) -> None:
        gui = self.server.gui
        T = self.T
        gui.add_markdown(f"**{title}**: {T} frames, {self.clouds.full_size[1]}x{self.clouds.full_size[0]} "
                         f"(kept every {self.clouds.stride} px)")
        with gui.add_folder("Playback"):
            self.frame = gui.add_slider("Frame", 0, max(T - 1, 1), 1, 0, disabled=T == 1)
            self.playing = gui.add_checkbox("Playing", False, disabled=T == 1)
            self.fps = gui.add_slider("FPS", 1, 60, 1, int(min(max(round(fps), 1), 60)))
        with gui.add_folder("Points"):
            self.point_size = gui.add_slider("Point size", 0.25, 4.0, 0.05, 1.0,
                                             hint="times the footprint of one kept point")
            self.stride = gui.add_slider("Stride", 1, 8, 1, 1, hint="draw every n-th kept point")
            self.edges = gui.add_slider("Edge filter", 0.0, 0.5, 0.01, 0.05,
                                        hint="hide points next to a relative depth jump above this (0: off)")
            self.far = gui.add_slider("Far clip (%)", 50.0, 100.0, 0.5, 100.0,
                                      hint="hide points beyond this percentile of the frame's depths")
        self.space = self.show_cameras = self.frame_in_world = None
        if self.poses is not None:
            with gui.add_folder("Cameras"):
                self.space = gui.add_dropdown("Frame of reference", (WORLD_SPACE, CAMERA_SPACE), initial_value=WORLD_SPACE)
                self.show_cameras = gui.add_checkbox("Trajectory", True)
                self.frame_in_world = gui.add_checkbox("Current frame's points", False,
                                                       hint="the per-frame cloud placed in the world view")
        controls = [self.frame, self.point_size, self.stride, self.edges, self.far]
        controls += [c for c in (self.space, self.show_cameras, self.frame_in_world) if c is not None]
        for c in controls:
            c.on_update(lambda _: self.redraw())

    # -- scene -------------------------------------------------------------------------------------------

    def _build_scene(self) -> None:
        scene = self.server.scene
        empty = np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8)
        self.cloud = scene.add_point_cloud("/frame", *empty, point_size=self.base_size, point_shading="flat")
        self.fused = self.dynamic = None
        self.trajectory: list = []
        H, W = self.clouds.full_size
        if self.K is not None:
            fov, aspect = camera_fov(self.K, H, W)
            self._fov, self._aspect = fov, aspect
            self.current = scene.add_camera_frustum(
                "/current", float(fov[0]), aspect, scale=frustum_scale(self.frustum_size, fov[0], aspect),
                color=CURRENT_COLOR,
                image=self.clouds.images[0], thickness=2.0, thickness_units="screen")
        else:
            self.current = None
        if self.poses is not None:
            p = self.poses
            self.fused = scene.add_point_cloud("/fused", p.static_points, p.static_colors,
                                               point_size=self.base_size, point_shading="flat")
            self.dynamic = scene.add_point_cloud("/dynamic", *empty, point_size=self.base_size, point_shading="flat")
            for t in range(self.T):
                wxyz, pos = _pose(p.c2w[t])
                self.trajectory.append(scene.add_camera_frustum(
                    f"/cameras/{t:05d}", float(self._fov[t]), self._aspect,
                    scale=frustum_scale(0.6 * self.frustum_size, self._fov[t], self._aspect),
                    color=TRAJECTORY_COLOR, thickness=1.0, thickness_units="screen", wxyz=wxyz, position=pos))
        t0 = self.clouds.reference_frame
        ok = self.clouds.valid(t0)
        z = float(np.median(self.clouds.points[t0][..., 2][ok])) if ok.any() else 1.0
        self.server.initial_camera.position = (0.0, -0.15 * z, -0.4 * z)
        self.server.initial_camera.look_at = (0.0, 0.0, z)
        self.server.initial_camera.up = (0.0, -1.0, 0.0)

    def redraw(self) -> None:
        """Draw the current frame with the current controls."""
        with self._lock, self.server.atomic():
            t = int(self.frame.value)
            stride = int(self.stride.value)
            filters = (stride, float(self.edges.value), float(self.far.value))
            size = self.base_size * float(self.point_size.value) * stride
            world = self.space is not None and self.space.value == WORLD_SPACE
            if world:  # placed as gcrafter-poses placed the fused and dynamic clouds
                wxyz, pos = _pose(self.poses.c2w[t])
                pts, cols = world_points(self.clouds, self.poses, t, *filters)
                show_frame = bool(self.frame_in_world.value)
            else:
                pts, cols = frame_points(self.clouds, t, *filters)
                wxyz, pos = np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3)
                show_frame = True
            self.cloud.points, self.cloud.colors = pts, cols
            self.cloud.point_size = size
            self.cloud.visible = show_frame and len(pts) > 0
            if self.poses is not None:
                dp, dc = self.poses.dynamic_at(t)
                self.fused.visible = world and len(self.poses.static_points) > 0
                self.fused.point_size = size
                self.dynamic.points, self.dynamic.colors = dp, dc
                self.dynamic.point_size = size
                self.dynamic.visible = world and len(dp) > 0
                for h in self.trajectory:
                    h.visible = world and bool(self.show_cameras.value)
            if self.current is not None:
                self.current.image = self.clouds.images[t]
                self.current.fov = float(self._fov[t])
                self.current.scale = frustum_scale(self.frustum_size, self._fov[t], self._aspect)
                self.current.wxyz, self.current.position = wxyz, pos

    def play(self, stop: threading.Event) -> None:
        """Advance the frame at the chosen rate while "Playing" is ticked, until ``stop`` is set."""
        while not stop.is_set():
            if self.playing.value and self.T > 1:
                self.frame.value = (int(self.frame.value) + 1) % self.T  # triggers redraw
            stop.wait(1.0 / max(float(self.fps.value), 1.0))
