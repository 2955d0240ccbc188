"""``gcrafter-view``: an interactive 4D viewer (viser) for point-map videos and camera poses.

:mod:`.scene` builds what is drawn from plain arrays, :mod:`.load` reads and checks the inputs with bounded
memory, :mod:`.app` is the viser glue (imported on its own: it needs the server library).
"""

from .load import ViewInputs, check_inputs, load_frame_clouds, load_pose_scene
from .scene import FrameClouds, PoseScene, frame_points, grid_stride

__all__ = ["FrameClouds", "PoseScene", "ViewInputs", "check_inputs", "frame_points", "grid_stride",
           "load_frame_clouds", "load_pose_scene"]
