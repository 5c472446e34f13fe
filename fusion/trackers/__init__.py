"""Multi-object trackers: one core (:mod:`fusion.trackers.core`: the track table, association
solvers, box geometry), motion models (:mod:`fusion.trackers.motion`), the trackers (SORT,
OC-SORT, ByteTrack, DeepSORT, UKF-DeepSORT, the AB3DMOT-style 3D tracker) and their pipeline
modules (:mod:`fusion.trackers.modules`), which turn detections into
:class:`replay.products.Tracks`.
"""
