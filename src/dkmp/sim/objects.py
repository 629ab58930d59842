"""Names, object ids and sizes shared by the scene builder, the camera and the landmark tools.

This module depends on nothing else in :mod:`dkmp.sim`, so the camera, the builder and the
recovery code can all import it without importing each other.  The segmentation's object ids
and the tools' radii are the perception layer's (:mod:`dkmp.perception.objects`: the landmark
proposal reads them too); they are imported here for the simulator.
"""

from __future__ import annotations

from dkmp.perception.objects import (  # noqa: F401 (the simulator's names for them)
    GRASPER_COLLISION_RADIUS,
    GRASPER_TIP_RADIUS,
    INSTRUMENT_TIP_RADIUS,
    LINE_RADIUS,
    OBJECT_IDS,
    SHAFT_RADIUS,
)

#: Body of the default tool's tip (the grasp constraints tie the tissue to it).
GRASPER_TIP_BODY = "grasper_tip"
#: Site of the wrist force sensor on the default tool, and the sensor's name.
WRIST_SITE = "wrist"
WRIST_SENSOR = "wrist_force"
#: Prefix of the flex vertex bodies (``gb_0`` ...) and of their collision spheres.
VERTEX_BODY = "gb_"
VERTEX_GEOM = "gbv_"
#: Prefixes of the equality constraints: attachment of vertex j to the liver bed, and grasp of
#: vertex j by the tool tip.
ATTACH_EQ = "attach_"
GRASP_EQ = "grasp_"
#: The surgeon's instrument (a mocap body whose tip shows the next dissection point).
INSTRUMENT_BODY = "instrument"
#: The camera's name in the model.
CAMERA_NAME = "zed2"

#: Shaft length (m) drawn above each tip.
SHAFT_LENGTH = 0.14
#: Shaft directions from the tip (unit vectors are taken): the grasper is held from the +x side
#: (where a robot base can stand, see :mod:`dkmp.sim.build`), the surgeon's instrument comes from
#: the -x, caudal side; both point away from the camera's line of sight to their tips.
GRASPER_SHAFT_DIR = (0.85, -0.35, 0.40)
INSTRUMENT_SHAFT_DIR = (-0.60, -0.10, 0.79)
