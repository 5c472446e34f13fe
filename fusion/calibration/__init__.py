"""Calibration of a multi-sensor rig with a four-hole board (Domhof et al., ICRA 2019): board
detection per modality, Zhang intrinsics, and joint extrinsics by MCPE, FCPE and PSE.

Modules: :mod:`~fusion.calibration.geometry` (board, rigid maths), :mod:`.detections` (data and
files), :mod:`.image` (camera detector, PnP, outline fit), :mod:`.cloud` (LiDAR / depth-camera
detector), :mod:`.modules` (the ``board_*`` pipeline modules), :mod:`.accumulate` (still board
locations), :mod:`.detect` (``calibrate detect``), :mod:`.solver` (the three methods),
:mod:`.jacobian` (PSE's analytic Jacobian), :mod:`.robust` (RANSAC over locations),
:mod:`.result` (metrics), :mod:`.output` (files), :mod:`.check` (``calibrate check``),
:mod:`.intrinsics` (Zhang), :mod:`.synthetic` (detections without rendering), :mod:`.cli`
(``fusion-replay calibrate``).
"""
