"""dsnvo.data: datasets on disk and in memory.

- :mod:`dsnvo.data.kitti` - KITTI Odometry reader (``KittiOdometry``, ``read_calib``,
  ``read_times``, ``DroppedFrame``)
- :mod:`dsnvo.data.kitti_depth` - KITTI Depth PNGs (``read_depth_png``,
  ``write_depth_png``, ``KittiDepthSamples``)
- :mod:`dsnvo.data.trajio` - KITTI / TUM trajectory files, ``TrajectoryAppender``,
  atomic writes
- :mod:`dsnvo.data.synthetic` - procedural street world rendered with Open3D ray
  casting (``StreetWorld``, ``render_frames``, ``synthesize_sequence``,
  ``ensure_preset``, presets ``sim00``..``sim06``)

Submodules are imported explicitly (``from dsnvo.data.kitti import KittiOdometry``)
so that reading KITTI never imports Open3D or numba.
"""
