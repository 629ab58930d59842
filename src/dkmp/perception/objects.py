"""What a segmentation and a camera see of the scene, shared by the landmark proposal and the
simulator that renders it: the object ids of a segmentation image and the sizes of the tools.

The ids are those of the simulated camera (a lab's segmenter with other ids passes its own to
the proposer); the radii are those of 5 mm laparoscopic instruments, the simulator's and the
paper's.
"""

from __future__ import annotations

#: Object ids of a segmentation image (the simulated camera writes them:
#: :func:`dkmp.sim.camera.render`).
OBJECT_IDS: dict[str, int] = {
    "background": 0,
    "tray": 1,
    "liver": 2,
    "gallbladder": 3,
    "dissection_line": 4,
    "grasper": 5,
    "grasper_tip": 6,
    "instrument": 7,
    "instrument_tip": 8,
}

#: Radii (m): visual tip of the grasper's jaws, the collision sphere at the grasp point, the
#: instrument's tip, the 5 mm laparoscopic shafts, the dissection-line band.
GRASPER_TIP_RADIUS = 0.003
GRASPER_COLLISION_RADIUS = 0.001
INSTRUMENT_TIP_RADIUS = 0.0024
SHAFT_RADIUS = 0.0025
LINE_RADIUS = 0.0012
