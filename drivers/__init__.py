"""Hardware-facing drivers: frame sources (V4L2 camera, video file, image folder) and the MAVLink link.

Nothing here knows about tracking; the app wires drivers to the tracker.
"""
